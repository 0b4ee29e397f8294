"""End to end on loopback: a real server process, real worker processes, real (tiny) PPO training."""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from worker_jobs import TERMINAL, ppo_config, wait_for

from canary.client import CanaryClient
from rl.checkpoint import save_checkpoint
from rl.config import RunConfig
from rl.sink import MemorySink
from rl.train import train

# Keys PPO logs at every iteration or evaluation, independent of when episodes happen to end.
STEADY_KEYS = ("losses/policy_loss", "losses/entropy", "train/learning_rate", "eval/return")


# The tests that need no server settings of their own share the module's server (starting one costs seconds).
# Each waits until its own jobs have ended, so the queue is empty again when it returns and a burst worker
# started by the next test finds only that test's jobs.


def wait_jobs(client: CanaryClient, job_ids: list[int], timeout: float = 240) -> dict[int, dict[str, Any]]:
    def done() -> dict[int, dict[str, Any]] | None:
        jobs = {i: client.get_job(i) for i in job_ids}
        return jobs if all(j["status"] in TERMINAL for j in jobs.values()) else None

    return wait_for(done, timeout, f"jobs {job_ids} to end")


def series_steps(client: CanaryClient, run_id: int, key: str) -> list[int]:
    answer = client.get_series(run_id, key)
    return [int(s) for s in answer["buckets"]["step"]]


def test_two_seeds_of_a_small_ppo_job_train_to_success_and_their_series_are_readable(
    module_live_server: Any, start_worker: Callable[..., subprocess.Popen[bytes]]
) -> None:
    live_server = module_live_server  # shared by the module's tests: see above wait_jobs
    client = CanaryClient(live_server.url, live_server.token)
    answer = client.submit_jobs(ppo_config(1024), seeds=[1, 2])
    job_ids = [int(j["id"]) for j in answer["jobs"]]
    assert len(job_ids) == 2
    worker = start_worker(live_server, "--burst")
    jobs = wait_jobs(client, job_ids)
    assert worker.wait(timeout=60) == 0  # burst: the queue is empty, so it exits
    assert {j["status"] for j in jobs.values()} == {"succeeded"}, jobs
    for j in jobs.values():
        run = client.get_run(int(j["run_id"]))
        assert run["status"] == "succeeded"
        steps = series_steps(client, int(j["run_id"]), "losses/policy_loss")
        assert steps
        assert steps[-1] == 1024
        assert len(steps) == len(set(steps))
        assert series_steps(client, int(j["run_id"]), "eval/return")


def test_kill_9_of_the_worker_requeues_the_job_and_a_new_worker_resumes_it_without_gaps_or_repeats(
    live_server_factory: Callable[..., Any], start_worker: Callable[..., subprocess.Popen[bytes]]
) -> None:
    server = live_server_factory(env={"CANARY_LEASE_SECONDS": "3"})
    client = CanaryClient(server.url, server.token)
    config = ppo_config(6144, checkpoint_every=512)
    job = client.submit_jobs(config)["jobs"][0]
    job_id, run_id = int(job["id"]), int(job["run_id"])

    first = start_worker(server)
    wait_for(lambda: client.list_checkpoints(run_id), 120, "a first checkpoint")
    children = subprocess.run(["pgrep", "-P", str(first.pid)], capture_output=True, text=True).stdout.split()
    assert children, "the worker should be supervising a training child"
    first.send_signal(signal.SIGKILL)
    first.wait()

    def child_gone() -> bool:
        try:
            os.kill(int(children[0]), 0)
        except ProcessLookupError:
            return True
        return False

    wait_for(child_gone, 90, "the orphaned training child to exit")
    wait_for(lambda: client.get_job(job_id)["status"] == "queued", 60, "the expired lease to requeue the job")

    second = start_worker(server, "--burst", "--max-jobs", "1")
    final = wait_jobs(client, [job_id])[job_id]
    assert second.wait(timeout=60) == 0
    assert final["status"] == "succeeded", final
    assert int(final.get("attempts", 1)) >= 1

    clean = MemorySink()
    train(RunConfig.model_validate(config), clean)
    for key in STEADY_KEYS:
        logged = series_steps(client, run_id, key)
        assert len(logged) == len(set(logged)), f"{key}: a step was stored twice"
        expected = sorted({step for step, k, _ in clean.points if k == key})
        assert sorted(logged) == expected, f"{key}: steps differ from a clean run"


def test_training_error_fails_the_job_with_the_traceback_tail(
    module_live_server: Any, start_worker: Callable[..., subprocess.Popen[bytes]], tmp_path: Path
) -> None:
    live_server = module_live_server  # shared by the module's tests: see above wait_jobs
    client = CanaryClient(live_server.url, live_server.token)
    job = client.submit_jobs(ppo_config(512))["jobs"][0]
    # A checkpoint of another algorithm: resuming from it makes train() raise inside the child.
    run_dir = (
        live_server.data_dir / "artifacts" / "runs" / str(job["run_id"])
    )  # checkpoints stay in their run
    bogus = save_checkpoint({"step": 128, "algo": "sac"}, run_dir / "ckpt_128.pt")
    client.register_checkpoint(int(job["run_id"]), 128, str(bogus), {})
    start_worker(live_server, "--burst")
    final = wait_jobs(client, [int(job["id"])])[int(job["id"])]
    assert final["status"] == "failed"
    assert "Traceback" in final["error"]
    assert "checkpoint is of algo 'sac'" in final["error"]
    assert "checkpoint is of algo 'sac'" in (
        client.get_run(int(job["run_id"])).get("error_tail") or final["error"]
    )


@pytest.mark.skipif(__import__("torch").cuda.is_available(), reason="needs a machine without CUDA")
def test_an_env_that_cannot_be_made_fails_the_job_with_one_clear_line(
    module_live_server: Any, start_worker: Callable[..., subprocess.Popen[bytes]]
) -> None:
    live_server = module_live_server  # shared by the module's tests: see above wait_jobs
    client = CanaryClient(live_server.url, live_server.token)
    config = ppo_config(512)
    # A ManiSkill task on the GPU simulator, on a machine without CUDA: refused by the env factory.
    config["env"] = {"id": "PickCube-v1", "num_envs": 2, "sim_backend": "gpu"}
    job = client.submit_jobs(config)["jobs"][0]
    start_worker(live_server, "--burst")
    final = wait_jobs(client, [int(job["id"])])[int(job["id"])]
    assert final["status"] == "failed"
    assert final["error"].startswith("cannot start: ")
    assert "CUDA" in final["error"]
    assert "Traceback" not in final["error"]
    assert "\n" not in final["error"].strip()
