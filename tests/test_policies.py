"""Collapse policies: stop, rollback (bounded, then stop), retention around an onset, reward change on resume."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import LiveServer
from fastapi.testclient import TestClient
from worker_jobs import TERMINAL

from canary.client import CanaryClient

WORKER = "policy-test-worker"


def sac_config(on_collapse: str, *, total: int = 3000, **collapse: Any) -> dict[str, Any]:
    """SAC on Pendulum, with a config that makes it collapse for real or not (reward_scale decides)."""
    return {
        "algo": "sac",
        "env": {"id": "Pendulum-v1", "num_envs": 2},
        "total_timesteps": total,
        "seed": 1,
        "log_every_steps": 100,
        "sac": {"learning_starts": 600, "batch_size": 64, "hidden_sizes": [32, 32]},
        "eval": {"every_steps": 400, "episodes": 1},
        "collapse": {"on_collapse": on_collapse, **collapse},
    }


def post(client: TestClient, path: str, body: Any, status: int = 200) -> Any:
    response = client.post(path, json=body, headers=client.auth_headers)  # type: ignore[attr-defined]
    assert response.status_code == status, response.text
    return response.json()


def ingest(client: TestClient, run_id: int, key: str, points: list[tuple[int, Any]]) -> None:
    body = {
        "keys": [key],
        "key": [0] * len(points),
        "step": [s for s, _ in points],
        "value": [v for _, v in points],
        "wall_time": [1.7e9 + s for s, _ in points],
    }
    post(client, f"/api/runs/{run_id}/metrics", body)


def submit_and_claim(client: TestClient, config: dict[str, Any]) -> tuple[int, int]:
    job = post(client, "/api/jobs", {"config": config}, status=201)["jobs"][0]
    claimed = post(client, "/api/workers/claim", {"worker_id": WORKER})["job"]
    assert claimed["id"] == job["id"]
    return int(job["id"]), int(job["run_id"])


def beat(client: TestClient, job_id: int) -> dict[str, Any]:
    return post(client, "/api/workers/heartbeat", {"worker_id": WORKER, "job_id": job_id})


def checkpoint(client: TestClient, run_id: int, step: int, ret: float, healthy: bool = True) -> int:
    body = {
        "step": step,
        "path": f"ckpt_{step}.pt",
        "metrics": {"eval/return": ret},
        "healthy": healthy,
    }
    return int(post(client, f"/api/runs/{run_id}/checkpoints", body, status=201)["id"])


def checkpoints(client: TestClient, run_id: int) -> dict[int, dict[str, Any]]:
    return {int(c["step"]): c for c in client.get(f"/api/runs/{run_id}/checkpoints").json()}


def reasons(client: TestClient, job_id: int) -> list[str]:
    return [e["reason"] for e in client.get(f"/api/jobs/{job_id}").json()["events"]]


# -- the policies over the API (no training) ---------------------------------------------------------------


def test_stop_policy_asks_the_job_to_stop_and_the_next_eval_to_be_recorded(client: TestClient) -> None:
    job_id, run_id = submit_and_claim(client, sac_config("stop"))
    ingest(client, run_id, "losses/qf_loss", [(600, 1.0), (700, "Infinity")])
    job = client.get(f"/api/jobs/{job_id}").json()
    assert job["status"] == "stopping"
    stop_event = job["events"][-1]
    assert stop_event["detail"]["signature"] == "non_finite"
    assert stop_event["detail"]["policy"] == "stop"
    answer = beat(client, job_id)
    assert answer["action"] == "stop"
    assert answer["record_next_eval"] is True
    assert beat(client, job_id)["record_next_eval"] is False  # asked once


def test_rollback_goes_to_the_last_healthy_checkpoint_before_the_onset_at_most_max_rollbacks_times(
    client: TestClient,
) -> None:
    job_id, run_id = submit_and_claim(client, sac_config("rollback", max_rollbacks=1))
    checkpoint(client, run_id, 400, -1200.0)
    checkpoint(client, run_id, 800, -1100.0)
    ingest(client, run_id, "losses/qf_loss", [(600, 1.0), (700, "NaN")])
    ckpts = checkpoints(client, run_id)
    assert ckpts[800]["healthy"] is False
    assert ckpts[400]["healthy"] is True
    answer = beat(client, job_id)
    assert answer["action"] == "rollback"
    assert answer["rollback_to"]["step"] == 400
    # the restarted child logs the same steps again and collapses again: a new alert, and now a stop
    ingest(client, run_id, "losses/qf_loss", [(500, 1.0), (600, 1.0)])
    assert len(client.get(f"/api/runs/{run_id}/alerts").json()) == 1
    ingest(client, run_id, "losses/qf_loss", [(700, "NaN")])
    alerts = client.get(f"/api/runs/{run_id}/alerts").json()
    assert [a["onset_step"] for a in alerts] == [700, 700]
    job = client.get(f"/api/jobs/{job_id}").json()
    assert job["status"] == "stopping"
    assert job["rollbacks"] == 1
    assert any("max_rollbacks (1) reached" in r for r in reasons(client, job_id))
    assert beat(client, job_id)["action"] == "stop"


def test_notify_only_records_the_alert_as_a_job_event(client: TestClient) -> None:
    job_id, run_id = submit_and_claim(client, sac_config("notify"))
    ingest(client, run_id, "losses/alpha", [(700, "NaN")])
    assert client.get(f"/api/jobs/{job_id}").json()["status"] == "running"
    assert "collapse alert: non_finite (notify)" in reasons(client, job_id)


def test_retention_keeps_the_best_and_the_last_healthy_checkpoint_before_an_onset(client: TestClient) -> None:
    config = sac_config("notify") | {"checkpoint": {"keep_last": 1}}
    _, run_id = submit_and_claim(client, config)
    checkpoint(client, run_id, 400, -300.0)  # the best
    checkpoint(client, run_id, 800, -900.0)
    checkpoint(client, run_id, 1200, -950.0)  # last healthy before the onset
    ingest(client, run_id, "losses/qf_loss", [(1300, "NaN")])
    for step in (1600, 2000, 2400):
        checkpoint(client, run_id, step, -1500.0)
    kept = checkpoints(client, run_id)
    assert set(kept) == {400, 1200, 2400}
    assert "best" in kept[400]["kept_reason"]
    assert "before_collapse" in kept[1200]["kept_reason"]


def test_the_stop_endpoint_asks_a_running_job_to_stop_and_refuses_a_queued_one(client: TestClient) -> None:
    job_id, _run_id = submit_and_claim(client, sac_config("notify"))
    queued = post(client, "/api/jobs", {"config": sac_config("notify")}, status=201)["jobs"][0]
    assert post(client, f"/api/jobs/{job_id}/stop", None)["status"] == "stopping"
    assert beat(client, job_id)["action"] == "stop"
    response = client.post(f"/api/jobs/{queued['id']}/stop", headers=client.auth_headers)  # type: ignore[attr-defined]
    assert response.status_code == 409


def test_a_reward_change_on_resume_is_flagged_at_submission_and_the_job_resumes_from_the_checkpoint(
    client: TestClient,
) -> None:
    job_id, run_id = submit_and_claim(client, sac_config("notify"))
    ckpt_id = checkpoint(client, run_id, 800, -900.0)
    post(client, f"/api/jobs/{job_id}/complete", {"worker_id": WORKER, "status": "succeeded"})
    same = sac_config("notify") | {"resume_from": str(run_id)}
    assert post(client, "/api/jobs", {"config": same}, status=201)["warnings"] == []
    changed = sac_config("notify") | {"resume_from": f"checkpoint:{ckpt_id}"}
    changed["env"] = {**changed["env"], "reward_scale": 5.0}
    answer = post(client, "/api/jobs", {"config": changed}, status=201)
    [warning] = answer["warnings"]
    assert warning["code"] == "reward_change"
    assert warning["changed"] == {"env.reward_scale": {"checkpoint": 1.0, "config": 5.0}}
    assert "env.reward_scale" in warning["message"]
    assert "reset_critic" in warning["message"]
    new_job = answer["jobs"][0]["id"]
    assert "reward change" in reasons(client, new_job)
    missing = sac_config("notify") | {"resume_from": "999999"}
    assert client.post("/api/jobs", json={"config": missing}, headers=client.auth_headers).status_code == 422  # type: ignore[attr-defined]
    # the first job claimed resumes from the checkpoint its resume_from names
    claims = [post(client, "/api/workers/claim", {"worker_id": WORKER})["job"] for _ in range(2)]
    assert [c["resume"]["checkpoint_id"] if c["resume"] else None for c in claims] == [ckpt_id, ckpt_id]


# -- real training made to collapse on purpose -------------------------------------------------------------


def wait_job(client: CanaryClient, job_id: int, timeout: float = 240) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = client.get_job(job_id)
        if job["status"] in TERMINAL:
            return job
        time.sleep(0.3)
    raise AssertionError(f"job {job_id} did not end: {client.get_job(job_id)}")


# rewards scaled past float32's square root: the critic's loss is infinite from its first update, a
# deterministic, real divergence (the trainer keeps running; only the detectors and the policy stop it)
DIVERGING = {"reward_scale": 1e30}


def diverging_config(on_collapse: str, **collapse: Any) -> dict[str, Any]:
    config = sac_config(on_collapse, total=40_000, **collapse)
    config["env"] = {**config["env"], **DIVERGING}
    return config


@pytest.fixture(scope="module")
def fast_heartbeat_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """One server whose workers heartbeat every 0.5 s, shared by the real-training tests below.

    Each submits one job, waits for it to end and reads back only its own job and run, so the queue is empty
    again when it returns; sharing saves a server start (seconds) per test.
    """
    server = LiveServer(tmp_path_factory.mktemp("policies") / "data", env={"CANARY_HEARTBEAT_SECONDS": "0.5"})
    server.start()
    yield server
    server.kill()


def test_a_real_sac_run_whose_critic_diverges_is_stopped_with_a_final_checkpoint(
    fast_heartbeat_server: LiveServer, start_worker: Callable[..., subprocess.Popen[bytes]]
) -> None:
    server = fast_heartbeat_server
    client = CanaryClient(server.url, server.token)
    job = client.submit_jobs(diverging_config("stop"))["jobs"][0]
    worker = start_worker(server, "--burst", "--max-jobs", "1")
    final = wait_job(client, int(job["id"]))
    assert worker.wait(timeout=60) == 0
    run = client.get_run(int(job["run_id"]))
    assert (final["status"], run["status"]) == ("stopped", "stopped"), (final, run)
    assert run["summary"].get("stopped_early") is True, (final, run)
    assert str(run["summary"].get("stop_reason")).startswith("collapse policy: non_finite"), run["summary"]
    [alert] = client.list_alerts(int(job["run_id"]))
    assert alert["signature"] == "non_finite"
    assert alert["onset_step"] == 600
    steps = sorted(int(c["step"]) for c in client.list_checkpoints(int(job["run_id"])))
    assert steps[0] == 400
    assert 600 < steps[-1] < 40_000  # the final checkpoint, written on the stop
    assert any("collapse policy: non_finite; stopping" in e["reason"] for e in final["events"])


def test_a_real_sac_run_that_keeps_diverging_is_rolled_back_at_most_max_rollbacks_times_then_stopped(
    fast_heartbeat_server: LiveServer, start_worker: Callable[..., subprocess.Popen[bytes]]
) -> None:
    server = fast_heartbeat_server
    client = CanaryClient(server.url, server.token)
    config = diverging_config("rollback", max_rollbacks=1, mitigation={"lr_scale": 0.5})
    job = client.submit_jobs(config)["jobs"][0]
    job_id, run_id = int(job["id"]), int(job["run_id"])
    worker = start_worker(server, "--burst", "--max-jobs", "1")
    final = wait_job(client, job_id)
    assert worker.wait(timeout=60) == 0
    run = client.get_run(run_id)
    assert (final["status"], run["status"]) == ("stopped", "stopped"), (final, run)
    assert run["summary"].get("stopped_early") is True, (final, run)
    assert str(run["summary"].get("stop_reason")).startswith("collapse policy: non_finite"), run["summary"]
    assert final["rollbacks"] == 1
    why = [e["reason"] for e in final["events"]]
    assert sum("rolling back" in r for r in why) == 1
    assert "rollback delivered" in why
    assert any("max_rollbacks (1) reached, stopping" in r for r in why)
    delivered = next(e for e in final["events"] if e["reason"] == "rollback delivered")
    assert delivered["detail"]["checkpoint"]["step"] == 400
    # the restarted child collapsed again at the same step: a second alert, one per timeline
    alerts = client.list_alerts(run_id)
    assert [a["onset_step"] for a in alerts] == [600, 600]
    kept = {int(c["step"]): c for c in client.list_checkpoints(run_id)}
    assert kept[400]["healthy"] is True
    assert "before_collapse" in (kept[400]["kept_reason"] or "")


# -- the after-alert recording request, worker side ----------------------------------------------------------


class _Execution:
    """A child that runs for a few ticks and exposes its control files, as the local and Ray executors do."""

    def __init__(self, files: Any) -> None:
        self.files = files
        self.ticks = 0

    def poll(self) -> int | None:
        self.ticks += 1
        return 0 if self.ticks > 3 else None

    def request_stop(self, reason: str) -> None:
        raise AssertionError(f"nothing asked to stop, got {reason}")

    def kill(self) -> None:
        pass

    def last_step(self) -> int | None:
        return 100

    def collect(self) -> Any:
        from workers.loop import ChildExit

        return ChildExit(returncode=0, result={"outcome": "finished", "summary": {}}, stderr_tail="")


def test_the_worker_passes_a_recording_request_to_the_childs_sink_once(tmp_path: Path) -> None:
    from workers.control import ControlFiles
    from workers.loop import Worker
    from workers.sink import StopFlag, WorkerSink

    files = ControlFiles(tmp_path)
    execution = _Execution(files)

    class Client:
        def heartbeat(
            self, worker_id: str, job_id: int, step: int | None = None, lease_seconds: float | None = None
        ) -> dict[str, Any]:
            return {"action": "continue", "record_next_eval": True}

    class Executor:
        def start(self, job: Any) -> _Execution:
            return execution

    clock = iter(range(1000))
    worker = Worker(
        Client(),  # type: ignore[arg-type]
        Executor(),  # type: ignore[arg-type]
        heartbeat_interval=1,
        tick=1,
        clock=lambda: float(next(clock)),
        sleep=lambda _s: None,
    )
    from workers.claimed import ClaimedJob

    worker._supervise(1, ClaimedJob(id=1, run_id=1, config={}), 1.0)
    sink = WorkerSink(
        run=None,  # type: ignore[arg-type]
        registry=None,  # type: ignore[arg-type]
        run_id=1,
        checkpoint_dir=tmp_path,
        files=files,
        stop=StopFlag(files),
    )
    assert sink.take_recording_request() == "after-alert"
    assert sink.take_recording_request() is None
