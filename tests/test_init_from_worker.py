"""Warm starts through a real server and a real worker (issue 16): a run started from another run's best
checkpoint (`warm_start.init_from`) and pre-trained on a demos file (`warm_start.bc`) records both."""

from __future__ import annotations

import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from worker_jobs import TERMINAL, ppo_config, wait_for

from canary.client import CanaryClient
from rl.checkpoint import load_checkpoint
from rl.demos import Demos, save_demos


def cartpole_demos(path: Path) -> Path:
    """Three 20-step episodes whose action is the sign of the pole angle (a controller a policy can clone)."""
    rng = np.random.default_rng(0)
    observations = (rng.normal(size=(63, 4)) * 0.05).astype(np.float32)
    rows = np.concatenate([np.arange(e * 21, e * 21 + 20) for e in range(3)])
    truncations = np.zeros(60, dtype=bool)
    truncations[19::20] = True
    return save_demos(
        Demos(
            observations=observations,
            actions=(observations[rows, 2] > 0).astype(np.int64),
            rewards=np.ones(60, dtype=np.float32),
            terminations=np.zeros(60, dtype=bool),
            truncations=truncations,
            episode_lengths=np.full(3, 20),
            metadata={"env": {"id": "CartPole-v1"}},
        ),
        path,
    )


def finished(client: CanaryClient, job_id: int) -> dict[str, Any]:
    job = wait_for(lambda: (j := client.get_job(job_id))["status"] in TERMINAL and j, 240, f"job {job_id}")
    assert job["status"] == "succeeded", job
    return dict(job)


def test_a_worker_starts_a_run_from_the_best_checkpoint_of_another_and_pre_trains_it(
    live_server: Any, start_worker: Callable[..., subprocess.Popen[bytes]], tmp_path: Path
) -> None:
    client = CanaryClient(live_server.url, live_server.token)
    source_job = client.submit_jobs(ppo_config(512, checkpoint_every=128))["jobs"][0]
    worker = start_worker(live_server, "--burst")
    finished(client, int(source_job["id"]))
    assert worker.wait(timeout=60) == 0
    source = int(source_job["run_id"])
    best = [c for c in client.list_checkpoints(source) if "best" in str(c.get("kept_reason") or "")]
    assert len(best) == 1

    demos = cartpole_demos(tmp_path / "cartpole.npz")
    config = ppo_config(256)
    config["ppo"]["learning_rate"] = 1e-3  # differs from the source's: allowed
    config["warm_start"] = {"init_from": f"run:{source}", "bc": {"demos": [f"demos:{demos}"], "steps": 40}}
    warm_job = client.submit_jobs(config)["jobs"][0]
    worker = start_worker(live_server, "--burst")
    finished(client, int(warm_job["id"]))
    assert worker.wait(timeout=60) == 0
    warm = int(warm_job["run_id"])

    assert client.get_run(warm)["config"]["warm_start"]["init_from"] == f"run:{source}"
    newest = max(client.list_checkpoints(warm), key=lambda c: int(c["step"]))
    record = load_checkpoint(newest["path"])["warm_start"]
    assert record["init_from"]["checkpoint"]["id"] == best[0]["id"]
    assert record["init_from"]["step"] == best[0]["step"]
    assert record["bc"]["steps"] == 40
    assert record["bc"]["nll_after"] < record["bc"]["nll_before"]
    assert client.get_series(warm, "bc/nll")["buckets"]["step"]
