"""Claim latency on SQLite: median and p95 of the queue's atomic claim, alone and with concurrent claimers.

    python bench/bench_claims.py --jobs 2000 --workers 1,4,8

Prints figures; asserts nothing. Each claim is one write transaction (BEGIN IMMEDIATE + UPDATE … RETURNING,
the job_events row, the run and worker rows), timed from open to commit.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

from rl.config import RunConfig
from server import queue
from server.db import Database, run_migrations
from server.services import jobs as job_service

CONFIG = RunConfig.model_validate({"algo": "ppo", "env": {"id": "CartPole-v1"}, "total_timesteps": 1000})


def fill(db: Database, n: int) -> None:
    """Queue n jobs (in submissions of at most 1,000 seeds, as the API allows)."""
    for first in range(0, n, 1000):
        with db.write() as session:
            job_service.submit(
                session,
                config=CONFIG,
                seeds=list(range(first, min(first + 1000, n))),
                priority=0,
                group=None,
                max_attempts=3,
                now=datetime.now(UTC),
            )


def measure(n_jobs: int, n_workers: int, *, shared_lock: bool) -> tuple[list[float], float]:
    """Seconds per claim while n_workers threads drain a queue of n_jobs, and the seconds the drain took."""
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'bench.db'}"
        run_migrations(url)
        setup = Database(url)
        fill(setup, n_jobs)
        # shared_lock: one server process (threads share the write lock); else one connection per worker process.
        dbs = [setup] * n_workers if shared_lock else [Database(url) for _ in range(n_workers)]
        latencies: list[list[float]] = [[] for _ in range(n_workers)]
        barrier = threading.Barrier(n_workers)

        def work(index: int) -> None:
            barrier.wait()
            while True:
                start = time.perf_counter()
                with dbs[index].write() as session:
                    got = queue.claim(session, worker_id=f"w{index}", now=datetime.now(UTC), lease_seconds=60)
                if got is None:
                    return
                latencies[index].append(time.perf_counter() - start)

        threads = [threading.Thread(target=work, args=(i,)) for i in range(n_workers)]
        started = time.perf_counter()
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        elapsed = time.perf_counter() - started
        for db in set(dbs):
            db.dispose()
        return [x for per in latencies for x in per], elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=2000, help="jobs queued per measurement")
    parser.add_argument("--workers", default="1,4,8", help="comma-separated concurrent claimer counts")
    parser.add_argument(
        "--separate", action="store_true", help="also measure one connection per worker (no shared lock)"
    )
    args = parser.parse_args()
    modes = [True, False] if args.separate else [True]
    print(f"claim latency on SQLite, {args.jobs} jobs per run")
    print(f"{'mode':<22}{'workers':>8}{'claims':>8}{'median ms':>11}{'p95 ms':>9}{'claims/s':>10}")
    for shared in modes:
        for workers in [int(w) for w in args.workers.split(",")]:
            lat, elapsed = measure(args.jobs, workers, shared_lock=shared)
            p95 = statistics.quantiles(lat, n=20)[18] if len(lat) >= 20 else max(lat)
            mode = "one process" if shared else "separate connections"
            print(
                f"{mode:<22}{workers:>8}{len(lat):>8}{statistics.median(lat) * 1e3:>11.2f}{p95 * 1e3:>9.2f}"
                f"{len(lat) / elapsed:>10.0f}"
            )


if __name__ == "__main__":
    main()
