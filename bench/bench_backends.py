"""SQLite beside PostgreSQL: metric ingest throughput and job-claim latency through a real server's REST API.

    scripts/test-postgres.sh .venv/bin/python bench/bench_backends.py --points 200000 --jobs 500

PostgreSQL is used when CANARY_BENCH_POSTGRES_URL or CANARY_TEST_POSTGRES_URL names a server (a database is
created for the run and dropped after); otherwise only SQLite is measured. Prints figures; asserts nothing.
Ingest: columnar batches of 10,000 points over 10 series, posted by 1 and by 4 client threads. Claims: one
worker claiming queued jobs one after another (each an HTTP round trip and one write transaction).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import threading
import time
import uuid
from pathlib import Path

import httpx
from servers import start_server, stop
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url
from sqlalchemy.pool import NullPool

ROOT = Path(__file__).resolve().parent.parent
TOKEN = "bench-token-0123456789"
HEADERS = {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"}
KEYS = [f"losses/k{i}" for i in range(10)]
BATCH = 10_000
CONFIG = {"algo": "ppo", "env": {"id": "CartPole-v1"}, "total_timesteps": 1000}


def bodies(points: int, offset: int) -> list[bytes]:
    """Ready-to-send columnar batches of `points` points over KEYS, steps from `offset`."""
    out = []
    for start in range(0, points, BATCH):
        n = min(BATCH, points - start)
        out.append(
            json.dumps(
                {
                    "keys": KEYS,
                    "key": [i % len(KEYS) for i in range(n)],
                    "step": [offset + (start + i) // len(KEYS) for i in range(n)],
                    "value": [float(i % 97) for i in range(n)],
                    "wall_time": [1.7e9 + (start + i) * 1e-3 for i in range(n)],
                }
            ).encode()
        )
    return out


def ingest_rate(url: str, points: int, threads: int) -> float:
    """Points per second stored, `threads` clients each sending its share to a run of its own."""
    with httpx.Client(base_url=url, headers=HEADERS, timeout=120) as client:
        runs = [client.post("/api/runs", json={"project": "bench"}).json()["id"] for _ in range(threads)]
    work = [bodies(points // threads, 0) for _ in range(threads)]
    barrier = threading.Barrier(threads + 1)

    def send(i: int) -> None:
        with httpx.Client(base_url=url, headers=HEADERS, timeout=120) as client:
            barrier.wait()
            for body in work[i]:
                response = client.post(f"/api/runs/{runs[i]}/metrics", content=body)
                response.raise_for_status()

    pool = [threading.Thread(target=send, args=(i,)) for i in range(threads)]
    for t in pool:
        t.start()
    barrier.wait()
    began = time.perf_counter()
    for t in pool:
        t.join()
    return (points // threads) * threads / (time.perf_counter() - began)


def claim_latencies(url: str, jobs: int) -> list[float]:
    """Seconds per claim over REST, one worker claiming `jobs` queued jobs in a row."""
    with httpx.Client(base_url=url, headers=HEADERS, timeout=120) as client:
        for first in range(0, jobs, 1000):
            seeds = list(range(first, min(first + 1000, jobs)))
            client.post("/api/jobs", json={"config": CONFIG, "seeds": seeds}).raise_for_status()
        out = []
        for _ in range(jobs):
            began = time.perf_counter()
            response = client.post("/api/workers/claim", json={"worker_id": "bench"})
            out.append(time.perf_counter() - began)
            assert response.status_code == 200, response.text
        return out


def measure(label: str, database_url: str | None, points: int, jobs: int) -> None:
    """Print ingest and claim figures for one backend."""
    with tempfile.TemporaryDirectory(prefix="canary-bench-") as tmp:
        env = {"CANARY_LEASE_SECONDS": "3600"}
        if database_url:
            env["CANARY_DATABASE_URL"] = database_url
        process, url = start_server(Path(tmp) / "data", token=TOKEN, env=env)
        try:
            rates = {threads: ingest_rate(url, points, threads) for threads in (1, 4)}
            lat = sorted(claim_latencies(url, jobs))
        finally:
            stop(process)
    p95 = lat[min(len(lat) - 1, int(0.95 * len(lat)))]
    print(
        f"{label:<10} ingest {rates[1]:>9,.0f} points/s (1 client)  {rates[4]:>9,.0f} points/s (4 clients)   "
        f"claim median {statistics.median(lat) * 1e3:6.2f} ms  p95 {p95 * 1e3:6.2f} ms  ({jobs} claims)"
    )


def main() -> None:
    """Measure SQLite, then PostgreSQL when a server is named."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=200_000, help="points per ingest measurement")
    parser.add_argument("--jobs", type=int, default=500, help="claims per latency measurement")
    args = parser.parse_args()
    print(f"{os.cpu_count()} CPUs; batches of {BATCH:,} points over {len(KEYS)} series")
    measure("sqlite", None, args.points, args.jobs)
    admin = os.environ.get("CANARY_BENCH_POSTGRES_URL") or os.environ.get("CANARY_TEST_POSTGRES_URL")
    if not admin:
        print("postgres   skipped: set CANARY_BENCH_POSTGRES_URL (or run under scripts/test-postgres.sh)")
        return
    name = f"canary_bench_{uuid.uuid4().hex[:8]}"
    engine = create_engine(admin, isolation_level="AUTOCOMMIT", poolclass=NullPool)
    with engine.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{name}"'))
    try:
        url = make_url(admin).set(database=name).render_as_string(hide_password=False)
        measure("postgres", url, args.points, args.jobs)
    finally:
        with engine.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        engine.dispose()


if __name__ == "__main__":
    main()
