"""The queue's state machine, claim, leases and reaper, driven with an injected clock (no sleeping)."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import pytest
from sqlalchemy import select

from rl.config import RunConfig
from server import job_states, queue
from server.db import Database
from server.models import Checkpoint, Job, JobEvent, Run, Worker
from server.queue import TRANSITIONS, IllegalTransition, JobStatus, LeaseLost
from server.services import jobs as job_service
from server.services.errors import ConflictError

# Each database test runs on SQLite and on PostgreSQL (see tests/conftest.py).
pytestmark = pytest.mark.backends

T0 = datetime(2025, 1, 1, 12, 0, tzinfo=UTC)
CONFIG = RunConfig.model_validate({"algo": "ppo", "env": {"id": "CartPole-v1"}, "total_timesteps": 1000})


def submit(
    db: Database, *, seeds: list[int] | None = None, priority: int = 0, max_attempts: int = 3
) -> list[int]:
    with db.write() as session:
        jobs = job_service.submit(
            session,
            config=CONFIG,
            seeds=seeds,
            priority=priority,
            group=None,
            max_attempts=max_attempts,
            now=T0,
        )
        return [j.id for j in jobs]


def claim(db: Database, worker: str, now: datetime = T0, lease: float = 30) -> int | None:
    with db.write() as session:
        got = queue.claim(session, worker_id=worker, now=now, lease_seconds=lease)
        return None if got is None else got.job.id


def job_state(db: Database, job_id: int) -> Job:
    with db.read() as session:
        job = session.get(Job, job_id)
        assert job is not None
        return job


def events(db: Database, job_id: int) -> list[tuple[str | None, str, str]]:
    with db.read() as session:
        rows = session.scalars(select(JobEvent).where(JobEvent.job_id == job_id).order_by(JobEvent.id)).all()
        return [(e.from_status, e.to_status, e.reason) for e in rows]


def test_transition_table_matches_the_documented_machine() -> None:
    assert queue.can_transition("queued", "running")
    assert queue.can_transition("running", "stopping")
    assert queue.can_transition("stopping", "cancelled")
    assert queue.can_transition("failed", "queued")
    assert not queue.can_transition("succeeded", "queued")
    assert not queue.can_transition("queued", "succeeded")
    assert not queue.can_transition("cancelled", "running")
    # Every state is in the table and the docstring names every allowed transition.
    assert set(TRANSITIONS) == set(JobStatus)
    doc = job_states.__doc__ or ""
    for source, targets in TRANSITIONS.items():
        for target in targets:
            assert any(line.split()[:3] == [source.value, "->", target.value] for line in doc.splitlines()), (
                f"{source.value} -> {target.value} is allowed but undocumented"
            )


def test_illegal_transition_raises_and_records_nothing(db: Database) -> None:
    (job_id,) = submit(db)

    def attempt() -> None:
        with db.write() as session:
            job = session.get(Job, job_id)
            assert job is not None
            queue.transition(session, job, JobStatus.SUCCEEDED, reason="test", now=T0)

    with pytest.raises(IllegalTransition, match="cannot go from queued to succeeded"):
        attempt()
    assert job_state(db, job_id).status == "queued"
    assert events(db, job_id) == [(None, "queued", "submitted")]


def test_claim_order_is_priority_then_age(db: Database) -> None:
    low = submit(db, priority=0)[0]
    high = submit(db, priority=5)[0]
    low2 = submit(db, priority=0)[0]
    assert [claim(db, "w"), claim(db, "w"), claim(db, "w"), claim(db, "w")] == [high, low, low2, None]


def test_claim_sets_lease_run_and_worker_and_resumes_from_latest_checkpoint(db: Database) -> None:
    (job_id,) = submit(db)
    with db.write() as session:
        run_id = session.get(Job, job_id).run_id  # type: ignore[union-attr]
        session.add_all(
            [
                Checkpoint(run_id=run_id, step=100, path="a.pt", metrics={}, created_at=T0),
                Checkpoint(run_id=run_id, step=300, path="c.pt", metrics={}, created_at=T0, deleted_at=T0),
                Checkpoint(run_id=run_id, step=200, path="b.pt", metrics={}, created_at=T0),
            ]
        )
    with db.write() as session:
        got = queue.claim(session, worker_id="w1", now=T0, lease_seconds=30, name="box")
        assert got is not None
        assert got.resume is not None
        assert (got.resume.path, got.resume.step) == ("b.pt", 200)
        assert got.job.lease_expires_at == T0 + timedelta(seconds=30)
        assert got.run.status == "running"
        assert got.run.started_at == T0
    with db.read() as session:
        worker = session.get(Worker, "w1")
        assert worker is not None
        assert worker.current_job_id == job_id
        assert worker.name == "box"
    assert events(db, job_id)[-1] == ("queued", "running", "claimed")


def test_heartbeat_renews_and_rejects_other_workers(db: Database) -> None:
    (job_id,) = submit(db)
    claim(db, "w1")
    with db.write() as session:
        answer = queue.heartbeat(
            session, worker_id="w1", job_id=job_id, now=T0 + timedelta(seconds=20), lease_seconds=30, step=42
        )
        assert answer.action == "continue"
        assert answer.lease_expires_at == T0 + timedelta(seconds=50)
    with pytest.raises(LeaseLost, match="worker w2 lost its lease"), db.write() as session:
        queue.heartbeat(session, worker_id="w2", job_id=job_id, now=T0, lease_seconds=30)
    with db.read() as session:
        run = session.get(Run, job_state(db, job_id).run_id)
        assert run is not None
        assert run.last_step == 42


def test_reaper_requeues_expired_lease_then_fails_after_max_attempts(db: Database) -> None:
    (job_id,) = submit(db, max_attempts=2)
    now = T0
    assert claim(db, "w1", now=now, lease=10) == job_id
    with db.write() as session:
        assert queue.reap_expired(session, now=now + timedelta(seconds=9)) == []
    with db.write() as session:
        reaped = queue.reap_expired(session, now=now + timedelta(seconds=11))
        assert [j.id for j in reaped] == [job_id]
    job = job_state(db, job_id)
    assert (job.status, job.attempts, job.worker_id) == ("queued", 1, None)
    # The lost worker cannot report on a job it no longer holds.
    with pytest.raises(LeaseLost), db.write() as session:
        queue.complete(session, job_id=job_id, worker_id="w1", status="succeeded", now=now)

    now = T0 + timedelta(seconds=20)
    assert claim(db, "w2", now=now, lease=10) == job_id
    with db.write() as session:
        queue.reap_expired(session, now=now + timedelta(seconds=11))
    job = job_state(db, job_id)
    assert (job.status, job.attempts) == ("failed", 2)
    assert job.error is not None
    assert "max_attempts=2" in job.error
    assert "w2" in job.error
    with db.read() as session:
        run = session.get(Run, job.run_id)
        assert run is not None
        assert run.status == "failed"
        assert run.error_tail == job.error
    assert [e[:2] for e in events(db, job_id)] == [
        (None, "queued"),
        ("queued", "running"),
        ("running", "queued"),
        ("queued", "running"),
        ("running", "failed"),
    ]


def test_complete_failed_stores_error_tail_on_job_and_run(db: Database) -> None:
    (job_id,) = submit(db)
    claim(db, "w1")
    error = "Traceback (most recent call last):\n" + "  frame\n" * 5000 + "RuntimeError: NaN in actor loss"
    with db.write() as session:
        queue.complete(
            session,
            job_id=job_id,
            worker_id="w1",
            status="failed",
            error=error,
            now=T0,
            summary={"steps": 10},
        )
    job = job_state(db, job_id)
    assert job.status == "failed"
    assert job.error is not None
    assert job.error.endswith("RuntimeError: NaN in actor loss")
    assert len(job.error) <= queue.ERROR_TAIL_CHARS + 1
    with db.read() as session:
        run = session.get(Run, job.run_id)
        assert run is not None
        assert run.status == "failed"
        assert run.error_tail == job.error
        assert run.summary == {"steps": 10}
        worker = session.get(Worker, "w1")
        assert worker is not None
        assert worker.current_job_id is None


def test_cancel_queued_is_immediate_and_running_is_cooperative(db: Database) -> None:
    queued_id, running_id = submit(db, seeds=[1, 2])
    assert claim(db, "w1") == queued_id  # the first job is taken; cancel the second while queued
    with db.write() as session:
        queue.cancel(session, job_id=running_id, now=T0)
    assert job_state(db, running_id).status == "cancelled"

    with db.write() as session:
        queue.cancel(session, job_id=queued_id, now=T0)
    job = job_state(db, queued_id)
    assert (job.status, job.requested_action) == ("stopping", "cancel")
    with db.write() as session:
        answer = queue.heartbeat(session, worker_id="w1", job_id=queued_id, now=T0, lease_seconds=30)
        assert answer.action == "cancel"
    with db.write() as session:
        queue.complete(session, job_id=queued_id, worker_id="w1", status="cancelled", now=T0)
    assert job_state(db, queued_id).status == "cancelled"
    with pytest.raises(ConflictError, match="already cancelled"), db.write() as session:
        queue.cancel(session, job_id=queued_id, now=T0)


def test_release_requeues_without_counting_an_attempt(db: Database) -> None:
    (job_id,) = submit(db)
    claim(db, "w1")
    with db.write() as session:
        queue.release(session, job_id=job_id, worker_id="w1", reason="SIGTERM", now=T0)
    job = job_state(db, job_id)
    assert (job.status, job.attempts, job.worker_id) == ("queued", 0, None)
    assert events(db, job_id)[-1] == ("running", "queued", "released: SIGTERM")


def test_release_while_cancelling_cancels(db: Database) -> None:
    (job_id,) = submit(db)
    claim(db, "w1")
    with db.write() as session:
        queue.cancel(session, job_id=job_id, now=T0)
    with db.write() as session:
        queue.release(session, job_id=job_id, worker_id="w1", reason="shutdown", now=T0)
    assert job_state(db, job_id).status == "cancelled"


def test_requeue_failed_job_gives_a_fresh_attempt(db: Database) -> None:
    (job_id,) = submit(db, max_attempts=1)
    claim(db, "w1", lease=1)
    with db.write() as session:
        queue.reap_expired(session, now=T0 + timedelta(seconds=5))
    assert job_state(db, job_id).status == "failed"
    with db.write() as session:
        queue.requeue(session, job_id=job_id, now=T0)
    job = job_state(db, job_id)
    assert (job.status, job.attempts, job.error) == ("queued", 0, None)
    with pytest.raises(ConflictError, match="only failed or cancelled"), db.write() as session:
        queue.requeue(session, job_id=job_id, now=T0)


def test_rollback_is_delivered_once_with_the_last_healthy_checkpoint(db: Database) -> None:
    (job_id,) = submit(db)
    claim(db, "w1")
    with db.write() as session:
        run_id = job_state(db, job_id).run_id
        session.add_all(
            [
                Checkpoint(run_id=run_id, step=100, path="a.pt", metrics={}, healthy=True, created_at=T0),
                Checkpoint(run_id=run_id, step=200, path="b.pt", metrics={}, healthy=False, created_at=T0),
            ]
        )
        queue.request_action(session, job_id=job_id, action="rollback", now=T0, reason="collapse: entropy")
    with db.write() as session:
        first = queue.heartbeat(session, worker_id="w1", job_id=job_id, now=T0, lease_seconds=30)
    with db.write() as session:
        second = queue.heartbeat(session, worker_id="w1", job_id=job_id, now=T0, lease_seconds=30)
    assert first.action == "rollback"
    assert first.rollback_to is not None
    assert first.rollback_to.path == "a.pt"
    assert second.action == "continue"
    job = job_state(db, job_id)
    assert (job.status, job.rollbacks) == ("running", 1)


def test_stop_request_moves_running_to_stopping(db: Database) -> None:
    (job_id,) = submit(db)
    claim(db, "w1")
    with db.write() as session:
        queue.request_action(session, job_id=job_id, action="stop", now=T0, reason="collapse policy: stop")
    with db.write() as session:
        assert (
            queue.heartbeat(session, worker_id="w1", job_id=job_id, now=T0, lease_seconds=30).action == "stop"
        )
        queue.complete(session, job_id=job_id, worker_id="w1", status="succeeded", now=T0)
    assert [e[:2] for e in events(db, job_id)][-2:] == [("running", "stopping"), ("stopping", "succeeded")]


def test_timestamps_are_timezone_aware_utc(db: Database) -> None:
    (job_id,) = submit(db)
    claim(db, "w1", now=datetime(2025, 1, 1, 14, 0, tzinfo=UTC).astimezone())
    job = job_state(db, job_id)
    assert job.started_at is not None
    assert job.started_at.tzinfo is not None
    assert job.started_at == datetime(2025, 1, 1, 14, 0, tzinfo=UTC)
