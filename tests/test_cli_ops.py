"""The operational commands' input checks and output, without a server where none is needed."""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

import workers.__main__ as worker_program
from canary.cli import build_parser, main
from canary.commands.runs import format_table
from canary.commands.submit import parse_seeds, read_config
from canary.commands.worker import worker_argv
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
    assert f"cannot reach the Canary server at {server}" in err
    assert err.count("\n") == 1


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


def test_up_starts_a_worker_again_after_it_dies(tmp_path: Path) -> None:
    """`canary up` with one worker: kill -9 the worker, and a new one (another pid) registers."""
    import os
    import signal
    import subprocess
    import sys
    import time

    import httpx

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    url = f"http://127.0.0.1:{port}"
    # Its own user config dir: `canary up` records there where it runs.
    env = {
        **os.environ,
        "CANARY_TOKEN": "up-restart-token",
        "CANARY_CONFIG_DIR": str(tmp_path / "user-config"),
    }
    up = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "canary.cli",
            "up",
            "--port",
            str(port),
            "--data",
            str(tmp_path),
            "--workers",
            "1",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )

    def worker_pids() -> set[int]:
        try:
            rows = httpx.get(f"{url}/api/workers", timeout=2).json()
        except (httpx.HTTPError, ValueError):
            return set()
        rows = rows["workers"] if isinstance(rows, dict) else rows
        return {int(w["pid"]) for w in rows if w.get("pid") and w.get("alive")}

    def wait_for(pred: object, what: str, limit: float = 90.0) -> set[int]:
        deadline = time.monotonic() + limit  # a bound on waiting, not a measurement
        while time.monotonic() < deadline:
            assert up.poll() is None, up.stderr.read().decode() if up.stderr else ""
            pids = worker_pids()
            if pred(pids):  # type: ignore[operator]
                return pids
            time.sleep(0.5)
        raise AssertionError(f"timed out waiting for {what}")

    try:
        first = wait_for(lambda pids: len(pids) == 1, "the first worker")
        os.kill(next(iter(first)), signal.SIGKILL)
        wait_for(lambda pids: bool(pids - first), "a worker with another pid")
    finally:
        up.send_signal(signal.SIGTERM)
        _, err = up.communicate(timeout=60)
    text = err.decode()
    assert "worker local-1 exited with code -9; starting it again in 1 s" in text, text
    assert "worker local-1 started again" in text
    assert up.returncode == 0


def _worker_subparser() -> argparse.ArgumentParser:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices["worker"]


def _flags(parser: argparse.ArgumentParser) -> dict[str, tuple[object, ...]]:
    return {
        action.dest: (tuple(action.option_strings), action.default, action.choices, action.type, action.nargs)
        for action in parser._actions
        if action.dest != "help"
    }


def test_canary_worker_and_the_worker_program_take_the_same_flags() -> None:
    """`canary worker` becomes `python -m workers`; both must accept exactly the same flags."""
    assert _flags(_worker_subparser()) == _flags(worker_program.build_parser())


def test_canary_worker_hands_every_flag_but_the_token_to_the_worker_program() -> None:
    args = _worker_subparser().parse_args(
        [
            "--server",
            "http://127.0.0.1:9",
            "--token",
            "t",
            "--max-jobs",
            "3",
            "--burst",
            "--name",
            "n",
            "--executor",
            "ray",
            "--ray-address",
            "auto",
            "--artifact-dir",
            "/mnt/shared",
            "--poll",
            "0.25",
        ]
    )
    argv = worker_argv(args)
    assert argv[1:3] == ["-m", "workers"]
    assert "t" not in argv
    handed = worker_program.build_parser().parse_args(argv[3:])
    assert {**vars(handed), "token": "t"} == vars(args)
    plain = _worker_subparser().parse_args(["--server", "http://127.0.0.1:9"])
    assert vars(worker_program.build_parser().parse_args(worker_argv(plain)[3:])) == {
        **vars(plain),
        "token": os.environ.get("CANARY_TOKEN"),
    }


def test_the_worker_program_says_in_one_line_why_it_cannot_start(tmp_path: Path) -> None:
    with socket.socket() as sock:  # a port nobody listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if k != "CANARY_TOKEN"}
    for extra, message in (
        ([], "canary worker: no API token"),
        (["--token", "t"], f"canary worker: cannot reach the Canary server at http://127.0.0.1:{port}"),
        (["--token", "t", "--max-jobs", "0"], "canary worker: --max-jobs must be at least 1, got 0"),
    ):
        done = subprocess.run(
            [sys.executable, "-m", "workers", "--server", f"http://127.0.0.1:{port}", *extra],
            env=env,
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert done.returncode == 2, done.stderr
        assert done.stderr.startswith(message), done.stderr
        assert done.stderr.count("\n") == 1
