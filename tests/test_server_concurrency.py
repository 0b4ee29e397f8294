"""Concurrent claims: 8 workers racing for a queue of jobs (over REST, and on separate connections) never get one twice.

The default run races for a few hundred jobs; `make test-slow` races for 2,000.
"""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Callable
from datetime import UTC, datetime
from typing import Any

import httpx
import pytest
from sqlalchemy import func, select

from rl.config import RunConfig
from server import queue
from server.db import Database
from server.models import Job, JobEvent
from server.services import jobs as job_service

# Each database test runs on SQLite and on PostgreSQL (see tests/conftest.py).
pytestmark = pytest.mark.backends

CONFIG = RunConfig.model_validate({"algo": "ppo", "env": {"id": "CartPole-v1"}, "total_timesteps": 1000})


def fill_queue(db: Database, n: int) -> None:
    with db.write() as session:
        job_service.submit(
            session,
            config=CONFIG,
            seeds=list(range(n)),
            priority=0,
            group=None,
            max_attempts=3,
            now=datetime.now(UTC),
        )


def race(workers: int, claim_one: Callable[[str], int | None]) -> dict[str, list[int]]:
    """Run `workers` threads that each claim until the queue is empty; returns what each got."""
    got: dict[str, list[int]] = {f"w{i}": [] for i in range(workers)}
    errors: list[BaseException] = []
    start = threading.Barrier(workers)

    def work(name: str) -> None:
        try:
            start.wait()
            while (job_id := claim_one(name)) is not None:
                got[name].append(job_id)
        except BaseException as exc:  # reported after join, so one thread's failure fails the test
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(name,)) for name in got]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=300)
    assert not errors, errors
    return got


@pytest.mark.parametrize("n", [300, pytest.param(2000, marks=pytest.mark.slow)])
def test_claims_by_8_workers_on_separate_connections_never_double_claim(db_url: str, n: int) -> None:
    # SQLite's busy handler backs off by sleeping, so cross-connection contention is slow; 2,000 is the slow run.
    setup = Database(db_url)
    fill_queue(setup, n)
    # One Database per worker: separate engines, separate in-process locks, so only SQLite's
    # BEGIN IMMEDIATE stands between two claimers, as between two server processes.
    databases = {f"w{i}": Database(db_url) for i in range(8)}

    def claim_one(name: str) -> int | None:
        with databases[name].write() as session:
            claimed = queue.claim(session, worker_id=name, now=datetime.now(UTC), lease_seconds=60)
            return None if claimed is None else claimed.job.id

    try:
        got = race(8, claim_one)
    finally:
        for database in databases.values():
            database.dispose()
    claimed = [job_id for ids in got.values() for job_id in ids]
    assert len(claimed) == n
    assert len(set(claimed)) == n
    assert sum(1 for ids in got.values() if ids) > 1, "the race did not interleave at all"
    with setup.read() as session:
        owners = dict(session.execute(select(Job.id, Job.worker_id)).all())
        assert all(owners[job_id] == name for name, ids in got.items() for job_id in ids)
        claim_events = session.scalar(
            select(func.count()).select_from(JobEvent).where(JobEvent.reason == "claimed")
        )
        assert claim_events == n
        assert session.scalar(select(func.count()).select_from(Job).where(Job.status == "queued")) == 0
    setup.dispose()


# 500 claims by 8 racing clients already interleave hundreds of times; 2,000 (40 s a backend) is the slow run.
@pytest.mark.parametrize("n", [500, pytest.param(2000, marks=pytest.mark.slow)])
def test_claims_by_8_workers_over_rest_on_a_live_server_never_double_claim(
    live_server_factory: Callable[..., Any], n: int
) -> None:
    # Nobody heartbeats these claims: a lease long enough that none expires mid-race (a busy machine makes
    # 2,000 claims slow), so a job seen twice can only be a double claim, never a legitimate requeue.
    live_server = live_server_factory({"CANARY_LEASE_SECONDS": "3600"})
    config = CONFIG.model_dump(mode="json")
    for first in range(0, n, 1000):  # a submission takes at most 1,000 seeds
        response = httpx.post(
            f"{live_server.url}/api/jobs",
            json={"config": config, "seeds": list(range(first, min(first + 1000, n)))},
            headers=live_server.headers,
            timeout=60,
        )
        assert response.status_code == 201, response.text[:500]
    clients = {
        f"w{i}": httpx.Client(base_url=live_server.url, headers=live_server.headers, timeout=60)
        for i in range(8)
    }

    def claim_one(name: str) -> int | None:
        answer = clients[name].post("/api/workers/claim", json={"worker_id": name})
        if answer.status_code == 204:
            return None
        assert answer.status_code == 200, answer.text
        return int(answer.json()["job"]["id"])

    try:
        got = race(8, claim_one)
    finally:
        for client in clients.values():
            client.close()
    counts = Counter(job_id for ids in got.values() for job_id in ids)
    assert len(counts) == n
    assert max(counts.values()) == 1
    running = httpx.get(f"{live_server.url}/api/jobs", params={"status": "running", "limit": 1}).json()[
        "total"
    ]
    assert running == n
