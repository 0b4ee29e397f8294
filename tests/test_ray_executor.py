"""The Ray executor on a local Ray instance: a job finishes with its metrics, a cancel stops it, a lost task resumes."""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import worker_jobs
from worker_jobs import TERMINAL, wait_for

from canary.client import CanaryClient
from workers.loop import Worker

ray = pytest.importorskip("ray", reason="the Ray executor tests need the ray package")

from workers.executors.ray import RayExecutor, task_options  # noqa: E402


@pytest.fixture(scope="module", autouse=True)
def ray_instance(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """One local Ray instance for the module (starting one takes seconds and most of a GiB)."""
    spool = tmp_path_factory.mktemp("spool")
    old = os.environ.get("CANARY_SPOOL_DIR")
    # Ray's workers inherit the environment of the instance, so set it before ray.init.
    os.environ["CANARY_SPOOL_DIR"] = str(spool)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()
    if old is None:
        os.environ.pop("CANARY_SPOOL_DIR", None)
    else:
        os.environ["CANARY_SPOOL_DIR"] = old


def ppo_config(total: int, checkpoint_every: int | None = None) -> dict[str, Any]:
    """The tiny PPO job, asking Ray for one CPU."""
    return worker_jobs.ppo_config(total, checkpoint_every, resources={"cpus": 1})


class WorkerThread:
    """A Worker with the Ray executor, run in a thread of the test process (which holds the Ray driver)."""

    def __init__(self, server: Any, **options: Any) -> None:
        self.client = CanaryClient(server.url, server.token)
        self.executor = RayExecutor(server=server.url, token=server.token)
        self.worker = Worker(self.client, self.executor, poll_interval=0.2, tick=0.1, **options)
        self.thread = threading.Thread(target=self.worker.run, daemon=True)
        self.executions: list[Any] = []
        start = self.executor.start

        def recording_start(job: Any) -> Any:
            execution = start(job)
            self.executions.append(execution)
            return execution

        self.executor.start = recording_start  # type: ignore[method-assign]
        self.thread.start()

    def stop(self) -> None:
        self.worker.request_shutdown()
        self.worker.request_shutdown()  # twice: do not wait for a final checkpoint
        self.thread.join(timeout=60)
        self.client.close()


@pytest.fixture
def ray_worker() -> Iterator[Callable[..., WorkerThread]]:
    """Start Ray-executor workers; all stopped at teardown."""
    started: list[WorkerThread] = []

    def start(server: Any, **options: Any) -> WorkerThread:
        worker = WorkerThread(server, **options)
        started.append(worker)
        return worker

    yield start
    for worker in started:
        worker.stop()


def test_task_options_follow_the_run_configs_resources() -> None:
    config = {**ppo_config(1000), "resources": {"cpus": 2, "gpus": 0.5, "memory_mb": 512}}
    assert task_options(config) == {"num_cpus": 2, "num_gpus": 0.5, "memory": 512 * 1024 * 1024}
    assert task_options({"algo": "nope"}) == {"num_cpus": 1}


def test_a_job_run_on_ray_finishes_and_its_metrics_arrive(
    live_server_factory: Callable[..., Any], ray_worker: Callable[..., WorkerThread]
) -> None:
    server = live_server_factory(env={"CANARY_HEARTBEAT_SECONDS": "1"})
    client = CanaryClient(server.url, server.token)
    job = client.submit_jobs(ppo_config(1024))["jobs"][0]
    ray_worker(server, max_jobs=1)
    final = wait_for(lambda: (j := client.get_job(job["id"]))["status"] in TERMINAL and j, 180, "the job")
    assert final["status"] == "succeeded", final
    steps = client.get_series(int(job["run_id"]), "losses/policy_loss")["buckets"]["step"]
    assert steps
    assert steps[-1] == 1024
    assert len(steps) == len(set(steps))
    assert client.get_series(int(job["run_id"]), "eval/return")["points"] > 0
    client.close()


def test_cancelling_a_ray_run_job_stops_it(
    live_server_factory: Callable[..., Any], ray_worker: Callable[..., WorkerThread]
) -> None:
    server = live_server_factory(env={"CANARY_HEARTBEAT_SECONDS": "1"})
    client = CanaryClient(server.url, server.token)
    job = client.submit_jobs(ppo_config(2_000_000))["jobs"][0]
    worker = ray_worker(server, max_jobs=1)
    wait_for(lambda: (client.get_run(int(job["run_id"])).get("last_step") or 0) > 0, 120, "training to start")
    client.cancel_job(int(job["id"]))
    final = wait_for(lambda: (j := client.get_job(job["id"]))["status"] in TERMINAL and j, 120, "the cancel")
    assert final["status"] == "cancelled", final
    execution = worker.executions[0]
    assert execution.poll() is not None, "the Ray task should have ended"
    assert (execution.collect().result or {}).get("outcome") == "cancel"
    client.close()


def test_killing_the_ray_tasks_process_requeues_the_job_and_it_resumes_from_its_checkpoint(
    live_server_factory: Callable[..., Any], ray_worker: Callable[..., WorkerThread], tmp_path: Path
) -> None:
    server = live_server_factory(env={"CANARY_LEASE_SECONDS": "3", "CANARY_HEARTBEAT_SECONDS": "1"})
    client = CanaryClient(server.url, server.token)
    job = client.submit_jobs(ppo_config(6144, checkpoint_every=512))["jobs"][0]
    job_id, run_id = int(job["id"]), int(job["run_id"])
    shared = tmp_path / "shared-artifacts"
    worker = ray_worker(server, max_jobs=2, artifact_root=shared)
    wait_for(lambda: client.list_checkpoints(run_id), 120, "a first checkpoint")
    pid = wait_for(lambda: worker.executions[0].pid, 30, "the Ray task's pid")
    os.kill(pid, signal.SIGKILL)

    final = wait_for(
        lambda: (j := client.get_job(job_id))["status"] in TERMINAL and j, 240, "the resumed job"
    )
    assert final["status"] == "succeeded", final
    reasons = [e["reason"] for e in final.get("events", [])]
    assert "lease expired" in reasons, reasons
    assert len(worker.executions) == 2, "the job should have been claimed and started a second time"
    checkpoints = client.list_checkpoints(run_id)
    assert all(Path(c["path"]).is_relative_to(shared.resolve()) for c in checkpoints), checkpoints
    steps = client.get_series(run_id, "losses/policy_loss")["buckets"]["step"]
    assert steps[-1] == 6144
    assert len(steps) == len(set(steps))
    client.close()
