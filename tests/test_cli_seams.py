"""The CLI's seams: seeds and names of what `submit` queued, attempts counted from 1, `--wait` on a stopped job,
YAML errors with their line and column, and the other commands finding the server `canary up` started."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest
from conftest import free_port

from canary.cli import main
from canary.client import CanaryClient
from canary.commands.submit import exit_code, follow, read_config, with_demos_paths_from
from canary.commands.up_state import (
    STATE_FILE,
    USER_STATE_FILE,
    UpState,
    clear_state,
    resolve_server,
    write_state,
)
from canary.errors import CanaryError

CONFIG = "algo: ppo\nenv: {id: CartPole-v1}\ntotal_timesteps: 1000\n"


@pytest.fixture
def no_canary_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """No CANARY_* settings from outside, and a user config dir of the test's own; returns that dir."""
    for name in ("CANARY_TOKEN", "CANARY_SERVER", "CANARY_DATA_DIR"):
        monkeypatch.delenv(name, raising=False)
    config_dir = tmp_path / "user-config"
    monkeypatch.setenv("CANARY_CONFIG_DIR", str(config_dir))
    return config_dir


def config_file(tmp_path: Path, text: str = CONFIG) -> str:
    path = tmp_path / "run.yaml"
    path.write_text(text)
    return str(path)


def test_submit_prints_the_seed_and_name_of_each_run_it_queued(
    live_server: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["submit", config_file(tmp_path), "--seeds", "11,12,13"]
    assert main([*argv, "--server", live_server.url, "--token", live_server.token]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].split() == ["JOB", "RUN", "NAME", "SEED", "STATUS"]
    rows = [line.split() for line in lines[1:]]
    assert [row[3] for row in rows] == ["11", "12", "13"]
    assert [row[2] for row in rows] == ["ppo-CartPole-v1-s11", "ppo-CartPole-v1-s12", "ppo-CartPole-v1-s13"]


def test_submit_with_a_group_prints_where_to_compare_it(
    live_server: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["submit", config_file(tmp_path), "--seeds", "1,2", "--group", "demo & co"]
    assert main([*argv, "--server", live_server.url, "--token", live_server.token]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out[-1] == f"compare: {live_server.url}/compare?group=demo%20%26%20co"
    assert httpx.get(f"{live_server.url}/compare?group=demo%20%26%20co").status_code == 200


def test_submit_sends_demos_paths_relative_to_the_config_file_as_absolute_ones(tmp_path: Path) -> None:
    body = {
        "algo": "sac",
        "warm_start": {
            "replay_from": ["demos:data/pendulum.npz", "run:7", "demos:/abs/d.npz"],
            "replay_mix": "preload",
        },
    }
    sent = with_demos_paths_from(body, tmp_path / "configs")
    assert sent["warm_start"] == {
        "replay_from": [
            f"demos:{(tmp_path / 'configs' / 'data' / 'pendulum.npz').resolve()}",
            "run:7",
            "demos:/abs/d.npz",
        ],
        "replay_mix": "preload",
    }
    assert (
        body["warm_start"]["replay_from"][0] == "demos:data/pendulum.npz"
    )  # the loaded config is left as it was
    assert with_demos_paths_from({"algo": "ppo"}, tmp_path) == {"algo": "ppo"}


def test_submit_says_what_the_server_warned_of(
    live_server: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = (
        "algo: sac\nenv: {id: Pendulum-v1, num_envs: 4, max_episode_steps: 200}\ntotal_timesteps: 1000\n"
        "sac: {buffer_size: 2000, learning_starts: 500}\n"
    )
    argv = ["submit", config_file(tmp_path, text), "--server", live_server.url, "--token", live_server.token]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert (
        "warning (small_replay): sac.buffer_size 2,000 over env.num_envs 4 is a ring of 500 steps per env"
        in err
    )


def test_runs_and_status_name_runs_and_count_attempts_as_the_worker_does(
    live_server: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    client = CanaryClient(live_server.url, live_server.token)
    client.submit_jobs({"algo": "ppo", "env": {"id": "CartPole-v1"}, "total_timesteps": 1000})
    claimed = client.claim("cli-seams-worker")
    assert claimed is not None
    assert claimed["attempt"] == 1
    assert main(["status", "--server", live_server.url]) == 0
    out = capsys.readouterr().out
    assert "1 of 3" in out, out
    assert "0 of" not in out
    assert main(["runs", "--server", live_server.url]) == 0
    assert "ppo-CartPole-v1-s1" in capsys.readouterr().out


class _Ends:
    """A client whose one job is already over, as `status`; get_run carries the stop reason."""

    def __init__(self, status: str) -> None:
        self.status = status

    def get_job(self, job_id: int) -> dict[str, Any]:
        return {"id": job_id, "run_id": 7, "status": self.status}

    def get_run(self, run_id: int) -> dict[str, Any]:
        return {
            "id": run_id,
            "seed": 1,
            "last_step": 4096,
            "total_timesteps": 16384,
            "summary": {"stop_reason": "collapse policy: non_finite; stopping with a final checkpoint"},
        }


def test_wait_ends_on_a_stopped_job_says_why_and_does_not_count_it_a_failure() -> None:
    def no_second_poll(_: float) -> None:
        raise AssertionError("follow() kept polling a job that had ended")

    out = io.StringIO()
    final = follow(_Ends("stopped"), [{"id": 3, "run_id": 7}], out=out, sleep=no_second_poll)  # type: ignore[arg-type]
    assert final == {3: "stopped"}
    err = out.getvalue()
    assert "job 3 stopped: collapse policy: non_finite" in err
    assert "25%" in err  # where it stopped, not a full bar
    assert exit_code({3: "stopped", 4: "succeeded"}) == 0
    assert exit_code({3: "stopped", 4: "cancelled"}) == 1
    assert exit_code({3: "failed"}) == 1


def test_canary_train_counts_ppo_progress_to_the_steps_its_whole_rollouts_take(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = (
        "algo: ppo\nenv: {id: CartPole-v1, num_envs: 2}\ntotal_timesteps: 100\ndevice: cpu\n"
        "ppo: {num_steps: 32, num_minibatches: 1, update_epochs: 1, hidden_sizes: [8]}\n"
        "eval: {every_steps: 100000, episodes: 1}\n"
    )
    assert main(["train", config_file(tmp_path, text)]) == 0
    err = capsys.readouterr().err
    assert "128/128 steps" in err  # two rollouts of 2 x 32, as the trainer runs them
    assert "/100 steps" not in err


@pytest.mark.parametrize("command", ["submit", "train"])
def test_a_yaml_syntax_error_names_its_line_and_column(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = config_file(tmp_path, "algo: ppo\nenv: {id: CartPole-v1\ntotal_timesteps: 1000\n")
    if command == "submit":
        with pytest.raises(CanaryError, match=r"not valid YAML at line 3, column 16: did not find expected"):
            read_config(path)
    assert (
        main(
            [
                command,
                path,
                *(["--server", "http://127.0.0.1:9", "--token", "t"] if command == "submit" else []),
            ]
        )
        == 2
    )
    assert "line 3, column 16" in capsys.readouterr().err


def test_commands_find_the_server_and_token_canary_up_recorded(
    no_canary_env: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "elsewhere" / "data"
    data.mkdir(parents=True)
    (data / "token").write_text("up-token\n")
    state = UpState(url="http://127.0.0.1:8765", data_dir=data, pid=os.getpid())
    assert write_state(state) == []
    assert (data / STATE_FILE).is_file()
    assert (no_canary_env / USER_STATE_FILE).is_file()
    monkeypatch.chdir(tmp_path)  # no ./canary-data here: only the user's record can say where it runs

    assert main(["token"]) == 0
    assert capsys.readouterr().out.strip() == "up-token"
    assert resolve_server(None) == "http://127.0.0.1:8765"
    # Flags and environment variables still win.
    assert resolve_server("http://127.0.0.1:9") == "http://127.0.0.1:9"
    monkeypatch.setenv("CANARY_SERVER", "http://127.0.0.1:7")
    assert resolve_server(None) == "http://127.0.0.1:7"
    monkeypatch.setenv("CANARY_TOKEN", "from-env")
    assert main(["token"]) == 0
    assert capsys.readouterr().out.strip() == "from-env"

    clear_state(state)
    assert not (data / STATE_FILE).exists()
    assert not (no_canary_env / USER_STATE_FILE).exists()


def test_a_record_left_by_a_dead_canary_up_is_ignored(
    no_canary_env: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    done = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    dead_pid = int(done.stdout)
    data = tmp_path / "data"
    data.mkdir()
    (data / "token").write_text("old-token\n")
    write_state(UpState(url="http://127.0.0.1:8765", data_dir=data, pid=dead_pid))
    monkeypatch.chdir(tmp_path)
    assert resolve_server(None) == "http://127.0.0.1:8000"
    assert main(["token"]) == 2
    assert "no `canary up` is running" in capsys.readouterr().err


def test_token_submit_and_status_find_a_real_canary_up_started_with_data(tmp_path: Path) -> None:
    """The README's flow: `canary up --data DIR` in one shell; `export CANARY_TOKEN=$(canary token)`, `submit`
    and `status` in another directory, without flags."""
    port = free_port()
    data = tmp_path / "my-data"
    env = {
        k: v for k, v in os.environ.items() if k not in ("CANARY_TOKEN", "CANARY_SERVER", "CANARY_DATA_DIR")
    }
    env["CANARY_CONFIG_DIR"] = str(tmp_path / "user-config")
    up = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "canary.cli",
            "up",
            "--port",
            str(port),
            "--data",
            str(data),
            "--workers",
            "0",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    elsewhere = tmp_path / "another-dir"
    elsewhere.mkdir()

    def canary(*argv: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "canary.cli", *argv],
            env=env,
            cwd=elsewhere,
            capture_output=True,
            text=True,
            timeout=60,
        )

    def recorded() -> bool:
        assert up.poll() is None, up.stderr.read().decode() if up.stderr else ""
        return (data / STATE_FILE).is_file()

    try:
        wait_until(recorded, "canary up to record where it runs")
        token = canary("token")
        assert token.returncode == 0, token.stderr
        assert token.stdout.strip() == (data / "token").read_text().strip()
        submitted = canary("submit", config_file(tmp_path))
        assert submitted.returncode == 0, submitted.stderr
        status = canary("status")
        assert status.returncode == 0, status.stderr
        assert "1 queued" in status.stdout
        listed = httpx.get(f"http://127.0.0.1:{port}/api/jobs", timeout=5).json()
        assert listed["total"] == 1
    finally:
        up.send_signal(signal.SIGTERM)
        up.communicate(timeout=60)
    assert up.returncode == 0
    assert not (data / STATE_FILE).exists()  # a stopped `canary up` is not found any more
    assert not (tmp_path / "user-config" / USER_STATE_FILE).exists()


def wait_until(condition: Callable[[], bool], what: str, limit: float = 90.0) -> None:
    deadline = time.monotonic() + limit  # a bound on waiting, not a measurement
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")
