"""The order in which the queue locks a job and its run, on PostgreSQL where several server processes write at once.

Ingest locks a run's row and then, when a collapse policy acts, its job's. A heartbeat (or a report, a cancel, a
stop) that locked the job first and then waited for the run could deadlock with a batch of the same run stored by
another process. These tests hold a run's row locked from another connection and check that a queue call waiting
for it holds no lock on the job meanwhile.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.exc import OperationalError

from rl.config import RunConfig
from server import queue
from server.db import Database, is_sqlite
from server.services import jobs as job_service

pytestmark = pytest.mark.backends

CONFIG = RunConfig.model_validate({"algo": "ppo", "env": {"id": "CartPole-v1"}, "total_timesteps": 1000})


def _running_job(db: Database) -> tuple[int, int]:
    """A job claimed by worker w1: (job id, run id)."""
    now = datetime.now(UTC)
    with db.write() as session:
        job_service.submit(session, config=CONFIG, seeds=[0], priority=0, group=None, max_attempts=3, now=now)
    with db.write() as session:
        claim = queue.claim(session, worker_id="w1", now=now, lease_seconds=60)
        assert claim is not None
        return claim.job.id, claim.run.id


def _waits_without_holding_the_job(db_url: str, call: Callable[[Database, int], Any]) -> None:
    """Lock the run's row elsewhere, start `call` (which must wait for it), and check the job is not locked."""
    db = Database(db_url)
    job_id, run_id = _running_job(db)
    engine = create_engine(db_url)
    holder = engine.connect()
    holder_tx = holder.begin()
    holder.execute(text("SELECT id FROM runs WHERE id = :id FOR UPDATE"), {"id": run_id})
    errors: list[BaseException] = []

    def work() -> None:
        try:
            call(db, job_id)
        except BaseException as exc:  # reported after join
            errors.append(exc)

    thread = threading.Thread(target=work)
    thread.start()
    try:
        with engine.connect() as probe:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:  # until the call is waiting on a lock
                waiting = probe.execute(
                    text(
                        "SELECT count(*) FROM pg_locks WHERE NOT granted AND locktype IN ('transactionid', 'tuple')"
                    )
                ).scalar_one()
                if waiting:
                    break
                time.sleep(0.05)
            else:
                pytest.fail("the queue call never waited for the run's row")
            probe.rollback()  # end the polling's implicit transaction
            tx = probe.begin()
            try:
                probe.execute(text("SELECT id FROM jobs WHERE id = :id FOR UPDATE NOWAIT"), {"id": job_id})
            except OperationalError as exc:
                pytest.fail(f"the job's row was locked while its run's was awaited: {exc.orig}")
            finally:
                tx.rollback()
    finally:
        holder_tx.commit()
        holder.close()
        thread.join(timeout=60)
        engine.dispose()
        db.dispose()
    assert not errors, errors


def _postgres_only(db_url: str) -> None:
    if is_sqlite(db_url):
        pytest.skip("SQLite takes one writer at a time: there is no lock order to get wrong")


def test_a_heartbeat_locks_the_run_before_the_job(db_url: str) -> None:
    _postgres_only(db_url)

    def beat(db: Database, job_id: int) -> None:
        with db.write() as session:
            queue.heartbeat(
                session, worker_id="w1", job_id=job_id, now=datetime.now(UTC), lease_seconds=60, step=100
            )

    _waits_without_holding_the_job(db_url, beat)


def test_a_stop_request_locks_the_run_before_the_job(db_url: str) -> None:
    _postgres_only(db_url)

    def stop(db: Database, job_id: int) -> None:
        with db.write() as session:
            queue.request_action(session, job_id=job_id, action="stop", now=datetime.now(UTC), reason="asked")

    _waits_without_holding_the_job(db_url, stop)


def test_the_reaper_skips_a_job_whose_run_is_held_and_never_holds_the_job_waiting(db_url: str) -> None:
    """The reaper took expired jobs first and their runs after: a heartbeat or batch arriving as the lease ran out
    (run, then job) and the reaper (job, then run) could deadlock. Now it takes the run first, skips what is held,
    and reaps the job on its next pass."""
    _postgres_only(db_url)
    db = Database(db_url)
    job_id, run_id = _running_job(db)
    after_the_lease = datetime.now(UTC) + timedelta(seconds=120)  # the claim's lease is 60 s
    engine = create_engine(db_url)
    holder = engine.connect()
    holder_tx = holder.begin()
    holder.execute(text("SELECT id FROM runs WHERE id = :id FOR UPDATE"), {"id": run_id})
    reaped: list[list[int]] = []
    errors: list[BaseException] = []

    def reap() -> None:
        try:
            with db.write() as session:
                reaped.append([job.id for job in queue.reap_expired(session, now=after_the_lease)])
        except BaseException as exc:  # reported after join
            errors.append(exc)

    thread = threading.Thread(target=reap)
    thread.start()
    try:
        thread.join(timeout=10)
        if thread.is_alive():
            with engine.connect() as probe, probe.begin():
                try:
                    probe.execute(
                        text("SELECT id FROM jobs WHERE id = :id FOR UPDATE NOWAIT"), {"id": job_id}
                    )
                except OperationalError as exc:
                    pytest.fail(f"the reaper held the job while it waited for the run: {exc.orig}")
            pytest.fail("the reaper waited for a run held by another transaction")
    finally:
        holder_tx.commit()
        holder.close()
        thread.join(timeout=60)
        engine.dispose()
    assert not errors, errors
    assert reaped == [[]]
    with db.write() as session:
        assert [job.id for job in queue.reap_expired(session, now=after_the_lease)] == [job_id]
    db.dispose()
