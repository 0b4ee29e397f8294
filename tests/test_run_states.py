"""A run stopped early is `stopped` (not `succeeded`) with its reason as text; cancelled, failed and crashed stay
apart; the filters take every state and name them on a bad one; jobs count attempts from 1; a submitted run
gets a name and a total it will really reach."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any, get_args

import httpx
import pytest
import sqlalchemy as sa
from alembic import command
from fastapi.testclient import TestClient

from canary.client import JOB_ENDS
from rl.config import RunConfig
from rl.sink import MemorySink
from rl.train import train
from server.db import alembic_config
from server.job_states import RUN_FINISH_STATUSES, TERMINAL, JobStatus
from server.schemas import CompleteRequest, RunFinish

WORKER = "states-test-worker"


def config(**extra: Any) -> dict[str, Any]:
    return {"algo": "ppo", "env": {"id": "CartPole-v1"}, "total_timesteps": 1000, **extra}


def post(client: TestClient, path: str, body: Any, status: int = 200) -> Any:
    response = client.post(path, json=body, headers=client.auth_headers)  # type: ignore[attr-defined]
    assert response.status_code == status, response.text
    return response.json()


def submit_and_claim(client: TestClient, body: dict[str, Any] | None = None) -> tuple[int, int]:
    job = post(client, "/api/jobs", body or {"config": config()}, status=201)["jobs"][0]
    claimed = post(client, "/api/workers/claim", {"worker_id": WORKER})["job"]
    assert claimed["id"] == job["id"]
    return int(job["id"]), int(job["run_id"])


def complete(client: TestClient, job_id: int, status: str, **extra: Any) -> dict[str, Any]:
    return post(client, f"/api/jobs/{job_id}/complete", {"worker_id": WORKER, "status": status, **extra})


def run_of(client: TestClient, run_id: int) -> dict[str, Any]:
    return client.get(f"/api/runs/{run_id}").json()


def test_a_job_stopped_on_request_ends_stopped_with_the_reason_as_text(client: TestClient) -> None:
    job_id, run_id = submit_and_claim(client)
    assert post(client, f"/api/jobs/{job_id}/stop", None)["status"] == "stopping"
    trainer_summary = {"stop_reason": "stop", "final_step": 250}
    job = complete(client, job_id, "stopped", summary=trainer_summary)
    run = run_of(client, run_id)
    assert (job["status"], run["status"]) == ("stopped", "stopped")
    assert run["summary"]["stop_reason"] == "stop asked by user"
    assert run["summary"]["stopped_early"] is True
    assert run["summary"]["final_step"] == 250
    assert [e["to_status"] for e in job["events"]][-2:] == ["stopping", "stopped"]


def test_a_collapse_policy_stop_names_the_signature_in_the_stop_reason(client: TestClient) -> None:
    sac = {"algo": "sac", "env": {"id": "Pendulum-v1"}, "total_timesteps": 3000}
    body = {"config": {**sac, "collapse": {"on_collapse": "stop"}}}
    job_id, run_id = submit_and_claim(client, body)
    batch = {"keys": ["losses/qf_loss"], "key": [0, 0], "step": [600, 700], "value": [1.0, "NaN"]}
    post(client, f"/api/runs/{run_id}/metrics", {**batch, "wall_time": [1.7e9, 1.7e9 + 1]})
    assert client.get(f"/api/jobs/{job_id}").json()["status"] == "stopping"
    complete(client, job_id, "stopped", summary={"stopped_early": True})
    reason = run_of(client, run_id)["summary"]["stop_reason"]
    assert reason.startswith("collapse policy: non_finite"), reason


def test_a_worker_that_reports_a_stop_as_succeeded_with_stopped_early_is_recorded_stopped(
    client: TestClient,
) -> None:
    """Workers from before `stopped` existed said succeeded + stopped_early; the server records the truth."""
    job_id, run_id = submit_and_claim(client)
    post(client, f"/api/jobs/{job_id}/stop", None)
    job = complete(client, job_id, "succeeded", summary={"stopped_early": True, "killed_after_grace": True})
    assert job["status"] == "stopped"
    assert run_of(client, run_id)["summary"]["stop_reason"] == "stop asked by user"


def test_a_job_that_finishes_before_obeying_a_stop_has_succeeded(client: TestClient) -> None:
    job_id, run_id = submit_and_claim(client)
    post(client, f"/api/jobs/{job_id}/stop", None)
    assert complete(client, job_id, "succeeded", summary={"final_step": 1000})["status"] == "succeeded"
    assert "stop_reason" not in run_of(client, run_id)["summary"]


def test_cancelled_runs_say_why_and_queued_ones_too(client: TestClient) -> None:
    job_id, run_id = submit_and_claim(client)
    post(client, f"/api/jobs/{job_id}/cancel", None)
    assert complete(client, job_id, "cancelled")["status"] == "cancelled"
    assert run_of(client, run_id)["summary"]["stop_reason"] == "cancelled by user"
    queued = post(client, "/api/jobs", {"config": config()}, status=201)["jobs"][0]
    post(client, f"/api/jobs/{queued['id']}/cancel", None)
    run = run_of(client, int(queued["run_id"]))
    assert (run["status"], run["summary"]["stop_reason"]) == ("cancelled", "cancelled by user")


def test_a_stopped_job_is_final_and_cannot_be_requeued(client: TestClient) -> None:
    job_id, _ = submit_and_claim(client)
    post(client, f"/api/jobs/{job_id}/stop", None)
    complete(client, job_id, "stopped")
    response = client.post(f"/api/jobs/{job_id}/requeue", headers=client.auth_headers)  # type: ignore[attr-defined]
    assert response.status_code == 409
    assert JobStatus.STOPPED in TERMINAL


def test_a_script_can_finish_its_run_stopped(client: TestClient) -> None:
    run_id = post(client, "/api/runs", {"project": "p"}, status=201)["id"]
    post(
        client, f"/api/runs/{run_id}/finish", {"status": "stopped", "summary": {"stop_reason": "early stop"}}
    )
    run = run_of(client, run_id)
    assert (run["status"], run["summary"]["stop_reason"]) == ("stopped", "early stop")
    bad = client.post(f"/api/runs/{run_id}/finish", json={"status": "done"}, headers=client.auth_headers)  # type: ignore[attr-defined]
    assert bad.status_code == 422
    assert "stopped" in bad.text


@pytest.mark.parametrize("path", ["/api/runs", "/api/jobs"])
def test_the_status_filters_take_stopped_and_a_bad_status_names_the_allowed_ones(
    client: TestClient, path: str
) -> None:
    job_id, _ = submit_and_claim(client)
    post(client, f"/api/jobs/{job_id}/stop", None)
    complete(client, job_id, "stopped")
    post(client, "/api/jobs", {"config": config()}, status=201)
    response = client.get(path, params={"status": "stopped"})
    assert response.status_code == 200, response.text
    assert response.json()["total"] == 1
    assert client.get(path, params={"status": "succeeded"}).json()["total"] == 0
    bad = client.get(path, params={"status": "finished"})
    assert bad.status_code == 422
    for allowed in ("succeeded", "stopped", "failed", "cancelled"):
        assert allowed in bad.text
    if path == "/api/runs":
        assert "crashed" in bad.text


def test_jobs_say_their_attempt_counted_from_one_as_the_worker_logs_it(client: TestClient) -> None:
    job = post(client, "/api/jobs", {"config": config()}, status=201)["jobs"][0]
    assert client.get(f"/api/jobs/{job['id']}").json()["attempt"] == 1
    claimed = post(client, "/api/workers/claim", {"worker_id": WORKER})["job"]
    detail = client.get(f"/api/jobs/{job['id']}").json()
    assert detail["attempt"] == claimed["attempt"] == 1
    assert client.get("/api/jobs").json()["jobs"][0]["attempt"] == 1


def test_submitted_runs_carry_their_seed_and_a_default_name_the_cli_and_the_pages_share(
    client: TestClient,
) -> None:
    answer = post(client, "/api/jobs", {"config": config(), "seeds": [11, 12, 13]}, status=201)
    assert [j["seed"] for j in answer["jobs"]] == [11, 12, 13]
    assert [j["run_name"] for j in answer["jobs"]] == [f"ppo-CartPole-v1-s{s}" for s in (11, 12, 13)]
    for job in answer["jobs"]:
        assert run_of(client, int(job["run_id"]))["name"] == job["run_name"]
    named = post(client, "/api/jobs", {"config": config(name="mine")}, status=201)["jobs"][0]
    assert named["run_name"] == "mine"


def test_a_ppo_run_counts_the_steps_its_whole_rollouts_really_take(client: TestClient) -> None:
    body = config(env={"id": "Pendulum-v1", "num_envs": 4}, total_timesteps=100_000, ppo={"num_steps": 1024})
    job = post(client, "/api/jobs", {"config": body}, status=201)["jobs"][0]
    run = run_of(client, int(job["run_id"]))
    assert run["total_timesteps"] == 102_400
    assert run["config"]["total_timesteps"] == 100_000  # what was asked stays in the config


@pytest.mark.parametrize(
    "body",
    [
        {
            "algo": "ppo",
            "env": {"id": "CartPole-v1", "num_envs": 2},
            "total_timesteps": 100,
            "ppo": {"num_steps": 32, "num_minibatches": 1, "update_epochs": 1, "hidden_sizes": [8]},
        },
        {
            "algo": "sac",
            "env": {"id": "Pendulum-v1", "num_envs": 3},
            "total_timesteps": 50,
            "sac": {"learning_starts": 1000, "batch_size": 8, "hidden_sizes": [8]},
        },
    ],
    ids=["ppo", "sac"],
)
def test_steps_to_run_is_where_the_trainer_really_ends(body: dict[str, Any]) -> None:
    cfg = RunConfig.model_validate({**body, "eval": {"every_steps": 100_000, "episodes": 1}, "device": "cpu"})
    result = train(cfg, MemorySink())
    assert result.final_step == cfg.steps_to_run()
    assert cfg.steps_to_run() >= cfg.total_timesteps


def _rows(url: str, query: str) -> list[tuple[Any, ...]]:
    engine = sa.create_engine(url)
    try:
        with engine.connect() as conn:
            return [tuple(row) for row in conn.execute(sa.text(query)).all()]
    finally:
        engine.dispose()


def test_runs_stored_as_succeeded_but_stopped_early_are_migrated_to_stopped_keeping_their_summary(
    tmp_path: Path,
) -> None:
    url = f"sqlite:///{tmp_path / 'canary.db'}"
    cfg = alembic_config(url)
    command.upgrade(cfg, "0003_no_schema_change")
    stopped = {"stopped_early": True, "stop_reason": "stop", "final_step": 4000}
    finished = {"stop_reason": None, "final_step": 16000}
    engine = sa.create_engine(url)
    with engine.begin() as conn:
        for run_id, source, summary in (
            (1, "job", stopped),  # stopped before 0007: moves to stopped
            (2, "job", finished),  # ran to the end: stays succeeded
            (3, "sdk", stopped),  # a script's own summary key, no job: stays as the script said
        ):
            conn.execute(
                sa.text(
                    "INSERT INTO runs (id, project, tags, config, status, source, summary, created_at) "
                    "VALUES (:id, 'p', '[]', '{}', 'succeeded', :source, :summary, '2026-01-01 09:00:00')"
                ),
                {"id": run_id, "source": source, "summary": json.dumps(summary)},
            )
        for job_id in (1, 2):
            conn.execute(
                sa.text(
                    "INSERT INTO jobs (id, run_id, status, priority, attempts, max_attempts, rollbacks, "
                    "created_at) VALUES (:id, :id, 'succeeded', 0, 0, 3, 0, '2026-01-01 09:00:00')"
                ),
                {"id": job_id},
            )
            conn.execute(
                sa.text(
                    "INSERT INTO job_events (job_id, from_status, to_status, reason, at, detail) "
                    "VALUES (:id, 'stopping', 'succeeded', 'worker reported succeeded', '2026-01-01 10:00:00', '{}')"
                ),
                {"id": job_id},
            )
    engine.dispose()

    command.upgrade(cfg, "head")
    statuses = _rows(url, "SELECT r.id, r.status, j.status FROM runs r LEFT JOIN jobs j ON j.run_id = r.id")
    assert sorted(statuses) == [
        (1, "stopped", "stopped"),
        (2, "succeeded", "succeeded"),
        (3, "succeeded", None),
    ]
    summaries = dict(_rows(url, "SELECT id, summary FROM runs"))
    assert json.loads(summaries[1]) == stopped  # nothing in the summary is lost or changed
    assert json.loads(summaries[2]) == finished
    events = _rows(url, "SELECT job_id, from_status, to_status FROM job_events ORDER BY id")
    assert events == [(1, "stopping", "succeeded"), (2, "stopping", "succeeded"), (1, "succeeded", "stopped")]

    command.downgrade(cfg, "0006_run_notes")
    assert sorted(_rows(url, "SELECT id, status FROM runs")) == [
        (1, "succeeded"),
        (2, "succeeded"),
        (3, "succeeded"),
    ]
    assert json.loads(dict(_rows(url, "SELECT id, summary FROM runs"))[1]) == stopped


def test_an_upgrade_from_0003_keeps_every_job_event(tmp_path: Path) -> None:
    """0004 rebuilds the jobs table on SQLite; with foreign keys on, that used to cascade-delete job_events."""
    url = f"sqlite:///{tmp_path / 'canary.db'}"
    cfg = alembic_config(url)
    command.upgrade(cfg, "0003_no_schema_change")
    engine = sa.create_engine(url)
    with engine.begin() as conn:
        conn.execute(
            sa.text(
                "INSERT INTO runs (id, project, tags, config, status, source, summary, created_at) "
                "VALUES (1, 'p', '[]', '{}', 'failed', 'job', '{}', '2026-01-01 09:00:00')"
            )
        )
        conn.execute(
            sa.text(
                "INSERT INTO jobs (id, run_id, status, priority, attempts, max_attempts, rollbacks, created_at) "
                "VALUES (1, 1, 'failed', 0, 0, 3, 0, '2026-01-01 09:00:00')"
            )
        )
        for to_status in ("queued", "running", "failed"):
            conn.execute(
                sa.text(
                    "INSERT INTO job_events (job_id, to_status, reason, at, detail) "
                    "VALUES (1, :to, 'r', '2026-01-01 10:00:00', '{}')"
                ),
                {"to": to_status},
            )
    engine.dispose()
    command.upgrade(cfg, "head")
    assert _rows(url, "SELECT to_status FROM job_events ORDER BY id") == [
        ("queued",),
        ("running",),
        ("failed",),
    ]
    assert _rows(url, "SELECT id, status FROM jobs") == [(1, "failed")]


def test_the_finish_and_complete_bodies_take_exactly_the_ends_of_the_state_machine() -> None:
    ends = {s.value for s in TERMINAL}
    assert set(RUN_FINISH_STATUSES) == ends
    for model in (RunFinish, CompleteRequest):
        assert set(get_args(model.model_fields["status"].annotation)) == ends, model
    assert set(JOB_ENDS) == ends


SCRIPT = """
import sys
import canary
run = canary.init("exit-test", server=sys.argv[1], token=sys.argv[2])
print(run.id, flush=True)
run.log({"train/return": 1.0}, step=1)
if sys.argv[3] == "raise":
    raise RuntimeError("the training loop blew up")
"""


@pytest.mark.parametrize(("ending", "status"), [("raise", "failed"), ("return", "succeeded")])
def test_a_script_that_dies_of_an_uncaught_exception_leaves_its_run_failed_not_succeeded(
    live_server: Any, tmp_path: Path, ending: str, status: str
) -> None:
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT, live_server.url, live_server.token, ending],
        env={**os.environ, "CANARY_SPOOL_DIR": str(tmp_path / "spool"), "CANARY_QUIET": "1"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == (1 if ending == "raise" else 0), done.stderr
    run_id = int(done.stdout.split()[0])
    run = httpx.get(f"{live_server.url}/api/runs/{run_id}", timeout=10).json()
    assert run["status"] == status
    assert run["last_step"] == 1
