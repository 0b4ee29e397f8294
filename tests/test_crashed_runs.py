"""A run logged from a script whose process died shows as crashed once silent past the timeout, and is
running again as soon as it logs; queued jobs' runs (their leases watch them) and finished runs never are."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx
import pytest
from alembic import command
from fastapi.testclient import TestClient
from sqlalchemy import text

import canary
from server import ingest
from server.db import Database, alembic_config
from server.models import Run
from server.services import runs as service

# Each database test runs on SQLite and on PostgreSQL (see tests/conftest.py).
pytestmark = pytest.mark.backends

T0 = datetime(2026, 1, 1, 12, 0, tzinfo=UTC)
TIMEOUT = 300.0


def _create(db: Database, *, source: str = "sdk", at: datetime = T0) -> int:
    with db.write() as session:
        if source == "job":
            run = Run(project="p", status="running", source="job", created_at=at, last_seen_at=at)
            session.add(run)
            session.flush()
            return run.id
        return service.create_run(
            session, project="p", name=None, group=None, config={}, tags=[], source="sdk", now=at
        ).id


def _status(db: Database, run_id: int, now: datetime) -> str:
    with db.read() as session:
        return str(service.run_detail(session, run_id=run_id, now=now, crashed_after=TIMEOUT)["status"])


def _listed(db: Database, status: str, now: datetime) -> list[int]:
    with db.read() as session:
        rows, total = service.list_runs(session, status=[status], now=now, crashed_after=TIMEOUT)
    assert total == len(rows)
    return [r["id"] for r in rows]


def test_a_silent_script_run_is_crashed_after_the_timeout_and_running_again_when_it_logs(
    db: Database,
) -> None:
    run_id = _create(db)
    assert _status(db, run_id, T0 + timedelta(seconds=TIMEOUT - 1)) == "running"
    later = T0 + timedelta(seconds=TIMEOUT + 1)
    assert _status(db, run_id, later) == "crashed"
    assert _listed(db, "crashed", later) == [run_id]
    assert _listed(db, "running", later) == []

    # It logs again: the batch is its sign of life.
    batch = ingest.validate_batch({"keys": ["a"], "key": [0], "step": [1], "value": [1.0]})
    back = T0 + timedelta(seconds=TIMEOUT + 60)
    with db.write() as session:
        ingest.store_batch(session, run_id=run_id, batch=batch, seen_at=back)
    assert _status(db, run_id, back + timedelta(seconds=1)) == "running"
    assert _listed(db, "running", back + timedelta(seconds=1)) == [run_id]
    assert _listed(db, "crashed", back + timedelta(seconds=1)) == []
    # An empty batch (the SDK's keep-alive) counts as much as points do.
    with db.write() as session:
        ingest.store_batch(
            session,
            run_id=run_id,
            batch=ingest.validate_batch({"keys": [], "key": [], "step": [], "value": []}),
            seen_at=back + timedelta(seconds=TIMEOUT),
        )
    assert _status(db, run_id, back + timedelta(seconds=TIMEOUT + 10)) == "running"


def test_job_runs_and_finished_runs_are_never_shown_crashed(db: Database) -> None:
    job_run = _create(db, source="job")
    finished = _create(db)
    with db.write() as session:
        service.finish_run(session, run_id=finished, status="succeeded", summary=None, error=None, now=T0)
    much_later = T0 + timedelta(days=3)
    assert _status(db, job_run, much_later) == "running"
    assert _status(db, finished, much_later) == "succeeded"
    assert _listed(db, "crashed", much_later) == []


def test_the_api_and_the_runs_filter_show_crashed_and_the_next_batch_brings_it_back(
    client: TestClient,
) -> None:
    headers = client.auth_headers  # type: ignore[attr-defined]
    run_id = client.post("/api/runs", json={"project": "p"}, headers=headers).json()["id"]
    run = client.get(f"/api/runs/{run_id}").json()
    assert run["status"] == "running"
    assert run["last_seen_at"] is not None
    # Its process died an hour ago: nothing has been heard since.
    db: Database = client.app.state.db  # type: ignore[attr-defined]
    with db.write() as session:
        session.get(Run, run_id).last_seen_at = datetime.now(UTC) - timedelta(hours=1)  # type: ignore[union-attr]
    assert client.get(f"/api/runs/{run_id}").json()["status"] == "crashed"
    assert [r["id"] for r in client.get("/api/runs", params={"status": "crashed"}).json()["runs"]] == [run_id]
    assert client.get("/api/runs", params={"status": "running"}).json()["runs"] == []

    body = {"keys": ["a"], "key": [0], "step": [1], "value": [1.0]}
    assert client.post(f"/api/runs/{run_id}/metrics", json=body, headers=headers).status_code == 200
    assert client.get(f"/api/runs/{run_id}").json()["status"] == "running"
    assert client.get("/api/runs", params={"status": "crashed"}).json()["runs"] == []


def test_the_crashed_timeout_is_a_setting(client: TestClient) -> None:
    headers = client.auth_headers  # type: ignore[attr-defined]
    run_id = client.post("/api/runs", json={"project": "p"}, headers=headers).json()["id"]
    db: Database = client.app.state.db  # type: ignore[attr-defined]
    with db.write() as session:
        session.get(Run, run_id).last_seen_at = datetime.now(UTC) - timedelta(minutes=10)  # type: ignore[union-attr]
    assert client.get(f"/api/runs/{run_id}").json()["status"] == "crashed"
    client.app.state.settings.crashed_after_s = 3600  # type: ignore[attr-defined]
    assert client.get(f"/api/runs/{run_id}").json()["status"] == "running"


def test_the_migration_gives_existing_runs_their_newest_sign_of_life(
    tmp_path: Path, fresh_database: Any
) -> None:
    url = fresh_database() or f"sqlite:///{tmp_path / 'old.db'}"
    command.upgrade(alembic_config(url), "0004_collapse_actions")
    db = Database(url)
    try:
        with db.engine.begin() as conn:
            for i, (started, finished) in enumerate(
                [("2026-01-01 10:00:00", None), ("2026-01-01 10:00:00", "2026-01-01 11:00:00")], start=1
            ):
                conn.execute(
                    text(
                        "INSERT INTO runs (id, project, tags, config, status, source, summary, created_at, "
                        "started_at, finished_at) VALUES (:id, 'p', '[]', '{}', 'running', 'sdk', '{}', "
                        ":created, :started, :finished)"
                    ),
                    {"id": i, "created": "2026-01-01 09:00:00", "started": started, "finished": finished},
                )
        command.upgrade(alembic_config(url), "head")
        with db.read() as session:
            seen = {r.id: r.last_seen_at for r in session.query(Run).order_by(Run.id)}
        assert seen == {
            1: datetime(2026, 1, 1, 10, 0, tzinfo=UTC),
            2: datetime(2026, 1, 1, 11, 0, tzinfo=UTC),
        }
    finally:
        db.dispose()


SCRIPT = textwrap.dedent(
    """
    import sys, time
    import canary
    run = canary.init("crash-test", server=sys.argv[1], token=sys.argv[2], spool_dir=sys.argv[3])
    for step in range(5):
        run.log({"train/return": float(step)}, step=step)
    assert run.flush(timeout=30)
    print(run.id, flush=True)
    time.sleep(600)
    """
)


def test_a_script_killed_with_sigkill_shows_crashed_and_a_process_that_attaches_brings_it_back(
    live_server_factory: Any, tmp_path: Path
) -> None:
    server = live_server_factory(env={"CANARY_CRASHED_AFTER_S": "3"})
    spool = tmp_path / "spool"
    proc = subprocess.Popen(
        [sys.executable, "-c", SCRIPT, server.url, server.token, str(spool)],
        stdout=subprocess.PIPE,
        env={**os.environ, "CANARY_SPOOL_DIR": str(spool)},
    )
    try:
        assert proc.stdout is not None
        run_id = int(proc.stdout.readline())
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(30)
    with httpx.Client(base_url=server.url, timeout=30) as http:
        for _ in range(300):  # a readiness wait, polled a bounded number of times (no timing is asserted)
            if http.get(f"/api/runs/{run_id}").json()["status"] == "crashed":
                break
            time.sleep(0.2)
        else:
            pytest.fail("the killed script's run never showed as crashed")
        again = canary.init(
            "crash-test", server=server.url, token=server.token, run_id=run_id, spool_dir=spool
        )
        again.log({"train/return": 5.0}, step=5)
        assert again.flush(timeout=30)
        assert http.get(f"/api/runs/{run_id}").json()["status"] == "running"
        again.finish()
        run = http.get(f"/api/runs/{run_id}").json()
        assert run["status"] == "succeeded"
        series = http.get(f"/api/runs/{run_id}/metrics", params={"key": "train/return"}).json()
        assert series["points"] == 6
