"""A sweep end to end (issue 15): `canary sweep SPEC --wait` on a real server, a real worker, real (tiny) training.

Two points of a CartPole PPO grid, one seed each, trained for a few hundred steps: the CLI submits the spec,
follows it until the server's driver has told Optuna both scores, and prints the points; the API then shows
the sweep finished with both points scored and the best one named. The slow variant kills the server in the
middle and starts it again: the sweep resumes where it stood.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from worker_jobs import wait_for

from canary.client import CanaryClient

REPO = Path(__file__).resolve().parent.parent


def tiny_spec(values: list[int], **fields: Any) -> dict[str, Any]:
    base = {
        "algo": "ppo",
        "env": {"id": "CartPole-v1", "num_envs": 2},
        "total_timesteps": 512,
        "ppo": {"num_steps": 64, "update_epochs": 1, "num_minibatches": 2, "hidden_sizes": [16, 16]},
        "eval": {"every_steps": 256, "episodes": 1},
    }
    return {
        "base": base,
        "parameters": {"ppo.num_steps": {"values": values}},
        "seeds": 1,
        "metric": {"name": "eval/return", "goal": "maximize", "score": "best"},
        **fields,
    }


def sweep_cli(server: Any, *args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    argv = [
        sys.executable,
        "-m",
        "canary.cli",
        "sweep",
        *args,
        "--server",
        server.url,
        "--token",
        server.token,
    ]
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout, cwd=REPO)


def test_canary_sweep_wait_runs_a_small_grid_on_a_real_worker_to_its_best_point(
    live_server: Any, start_worker: Callable[..., subprocess.Popen[bytes]], tmp_path: Path
) -> None:
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump(tiny_spec([32, 64], max_parallel=2)))
    start_worker(live_server)
    done = sweep_cli(live_server, str(path), "--wait")
    assert done.returncode == 0, done.stdout + done.stderr
    assert "2/2 points" in done.stderr
    assert "ppo.num_steps" in done.stdout
    client = CanaryClient(live_server.url, live_server.token)
    sweep = client.request("GET", "/api/sweeps/1").json()
    assert sweep["state"] == "finished"
    assert sorted(p["params"]["ppo.num_steps"] for p in sweep["points"]) == [32, 64]
    assert {p["state"] for p in sweep["points"]} == {"done"}
    assert {t["status"] for p in sweep["points"] for t in p["trials"]} == {"succeeded"}
    assert all(p["score"] is not None and p["score"] > 0 for p in sweep["points"])  # CartPole's return
    assert sweep["best"]["score"] == max(p["score"] for p in sweep["points"])
    status = sweep_cli(live_server, "status", "1")
    assert status.returncode == 0, status.stderr
    assert "finished" in status.stderr


@pytest.mark.slow
def test_a_sweep_resumes_after_the_server_is_killed_mid_sweep(
    live_server: Any, start_worker: Callable[..., subprocess.Popen[bytes]]
) -> None:
    client = CanaryClient(live_server.url, live_server.token)
    client.request("POST", "/api/sweeps", body=tiny_spec([32, 64, 128], max_parallel=1))
    start_worker(live_server)

    def first_point_done() -> bool:
        sweep = client.request("GET", "/api/sweeps/1").json()
        return any(p["state"] == "done" for p in sweep["points"])

    wait_for(first_point_done, 240, "the sweep's first point to be scored")
    live_server.kill()
    live_server.start()

    def finished() -> dict[str, Any] | None:
        sweep: dict[str, Any] = client.request("GET", "/api/sweeps/1").json()
        return sweep if sweep["state"] == "finished" else None

    sweep = wait_for(finished, 400, "the sweep to finish after the restart")
    assert sorted(p["params"]["ppo.num_steps"] for p in sweep["points"]) == [32, 64, 128]
    assert {p["state"] for p in sweep["points"]} == {"done"}
