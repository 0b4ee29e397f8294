"""The operational commands' input checks and output, without a server where none is needed."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from canary.cli import main
from canary.commands.runs import format_table
from canary.commands.submit import parse_seeds, read_config
from canary.errors import CanaryError


def test_seeds_parse_and_bad_ones_are_named() -> None:
    assert parse_seeds("1, 2,3") == [1, 2, 3]
    assert parse_seeds(None) is None
    for text, message in (
        ("1,x", "'x' is not an integer"),
        ("-1", "negative"),
        ("2,2", "twice"),
        (",", "no seed"),
    ):
        with pytest.raises(CanaryError, match=message):
            parse_seeds(text)


def test_config_errors_name_the_file_and_the_field(tmp_path: Path) -> None:
    with pytest.raises(CanaryError, match="no such file"):
        read_config(str(tmp_path / "missing.yaml"))
    bad = tmp_path / "bad.yaml"
    bad.write_text("algo: ppo\nenv: {id: CartPole-v1}\ntotal_timesteps: -5\nppo: {batch_sise: 3}\n")
    with pytest.raises(
        CanaryError, match=r"total_timesteps.*ppo\.batch_sise|ppo\.batch_sise.*total_timesteps"
    ):
        read_config(str(bad))


def test_table_aligns_columns_and_marks_missing_values() -> None:
    text = format_table([{"id": 1, "status": "running"}, {"id": 12}], [("id", "id"), ("status", "status")])
    assert text.splitlines() == ["ID  STATUS", "1   running", "12  -"]


def test_token_reads_the_data_dir_and_explains_when_there_is_none(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("CANARY_TOKEN", raising=False)
    (tmp_path / "token").write_text("s3cret\n")
    assert main(["token", "--data", str(tmp_path)]) == 0
    assert capsys.readouterr().out.strip() == "s3cret"
    assert main(["token", "--data", str(tmp_path / "nowhere")]) == 2
    assert "no data directory" in capsys.readouterr().err


def test_worker_with_no_server_says_so_in_one_line_before_starting_any_executor(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with socket.socket() as sock:  # a port nobody listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    server = f"http://127.0.0.1:{port}"
    assert main(["worker", "--executor", "ray", "--server", server, "--token", "t"]) == 2
    err = capsys.readouterr().err
    assert f"cannot reach the Canary server at {server}" in err and err.count("\n") == 1


def test_up_says_clearly_when_the_port_is_taken(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        port = sock.getsockname()[1]
        assert main(["up", "--port", str(port), "--data", str(tmp_path), "--workers", "0"]) == 2
    assert f"port {port} on 127.0.0.1 is already in use" in capsys.readouterr().err


def test_worker_without_a_token_says_where_to_get_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("CANARY_TOKEN", raising=False)
    monkeypatch.chdir(tmp_path)
    assert main(["worker", "--server", "http://127.0.0.1:9"]) == 2
    assert "no API token" in capsys.readouterr().err
