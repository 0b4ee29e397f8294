"""SQLite beside PostgreSQL: metric ingest throughput and job-claim latency through a real server's REST API.

    scripts/test-postgres.sh .venv/bin/python bench/bench_backends.py [--points 200000] [--repeats 3]
        [--jobs 500] [--processes 4] [--clients 8] [--baseline DIR]

PostgreSQL is used when CANARY_BENCH_POSTGRES_URL or CANARY_TEST_POSTGRES_URL names a server (a database is
created for each server and dropped after); otherwise only SQLite is measured. Prints figures; asserts
nothing. Ingest: columnar batches of 10,000 points over 10 series, posted by 1 and by 4 client threads, each
client to a run of its own. All servers are up at once and the measurements take turns, repeat by repeat, so
a shared machine's load drifts over all of them alike; each figure is the median of the repeats.

Several processes: the same ingest on PostgreSQL with `--clients` clients against `python -m server
--processes N`, beside one process with the same clients. For each figure the CPU seconds used by the server
processes, by PostgreSQL and by the benchmark's own client threads, over the wall seconds, say what bounds it
(on a machine with few cores, they share them).

`--baseline DIR` also measures the server code of another checkout (say `git archive OLD | tar -x -C DIR`),
interleaved with this one, so a before/after comparison runs in the same script at the same load.
Claims: one worker claiming queued jobs one after another (each an HTTP round trip and one write transaction).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import psutil
from servers import free_port, stop, wait_until_up
from sqlalchemy import create_engine, text
from sqlalchemy.engine import Engine, make_url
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


@dataclass
class Server:
    """A running server (one or several processes) and what it runs on."""

    label: str
    url: str
    process: subprocess.Popen[bytes]
    postgres: psutil.Process | None  # the PostgreSQL postmaster, when the server uses PostgreSQL
    rates: dict[str, list[float]] = field(default_factory=dict)
    cpu: dict[str, list[tuple[float, float, float]]] = field(default_factory=dict)


def cpu_seconds(process: psutil.Process | None) -> float:
    """User and system CPU seconds of a process and its living children (0 when it is gone or None)."""
    if process is None:
        return 0.0
    total = 0.0
    try:
        family = [process, *process.children(recursive=True)]
    except psutil.NoSuchProcess:
        return 0.0
    for p in family:
        try:
            times = p.cpu_times()
        except psutil.NoSuchProcess:
            continue
        total += times.user + times.system
    return total


def own_cpu_seconds() -> float:
    """CPU seconds of this benchmark process (the client threads), user and system."""
    times = os.times()
    return times.user + times.system


def ingest_rate(server: Server, points: int, threads: int) -> tuple[float, tuple[float, float, float]]:
    """Points per second stored with `threads` clients, each sending its share to a run of its own, and the
    fractions of one core that the server, PostgreSQL and the clients used meanwhile."""
    with httpx.Client(base_url=server.url, headers=HEADERS, timeout=300) as client:
        runs = [client.post("/api/runs", json={"project": "bench"}).json()["id"] for _ in range(threads)]
    work = [bodies(points // threads, 0) for _ in range(threads)]
    barrier = threading.Barrier(threads + 1)
    failures: list[BaseException] = []

    def send(i: int) -> None:
        try:
            with httpx.Client(base_url=server.url, headers=HEADERS, timeout=300) as client:
                barrier.wait()
                for body in work[i]:
                    client.post(f"/api/runs/{runs[i]}/metrics", content=body).raise_for_status()
        except BaseException as exc:  # reported by the main thread, which would otherwise wait forever
            failures.append(exc)
            raise

    pool = [threading.Thread(target=send, args=(i,)) for i in range(threads)]
    for t in pool:
        t.start()
    server_cpu, pg_cpu, own_cpu = (
        cpu_seconds(psutil.Process(server.process.pid)),
        cpu_seconds(server.postgres),
        own_cpu_seconds(),
    )
    barrier.wait()
    began = time.perf_counter()
    for t in pool:
        t.join()
    wall = time.perf_counter() - began
    if failures:
        raise RuntimeError(f"{server.label}: a client failed") from failures[0]
    used = (
        (cpu_seconds(psutil.Process(server.process.pid)) - server_cpu) / wall,
        (cpu_seconds(server.postgres) - pg_cpu) / wall,
        (own_cpu_seconds() - own_cpu) / wall,
    )
    return (points // threads) * threads / wall, used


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


def postmaster(engine: Engine) -> psutil.Process:
    """The PostgreSQL server's main process, found from its data directory's postmaster.pid (same machine)."""
    with engine.connect() as conn:
        data = Path(str(conn.execute(text("SHOW data_directory")).scalar_one()))
    return psutil.Process(int((data / "postmaster.pid").read_text().split()[0]))


@contextmanager
def databases(admin: str | None) -> Iterator[Callable[[], str]]:
    """Makes new PostgreSQL databases on the admin URL's server; drops them all at the end."""
    if admin is None:
        yield lambda: ""
        return
    engine = create_engine(admin, isolation_level="AUTOCOMMIT", poolclass=NullPool)
    names: list[str] = []

    def make() -> str:
        name = f"canary_bench_{uuid.uuid4().hex[:8]}"
        with engine.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
        names.append(name)
        return make_url(admin).set(database=name).render_as_string(hide_password=False)

    try:
        yield make
    finally:
        with engine.connect() as conn:
            for name in names:
                conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        engine.dispose()


def start(
    label: str, root: Path, data: Path, database_url: str, pg: psutil.Process | None, processes: int = 1
) -> Server:
    """`python -m server` from the checkout at `root`, on a free port, once /api/health answers."""
    port = free_port()
    env = {**os.environ, "CANARY_TOKEN": TOKEN, "CANARY_LEASE_SECONDS": "3600"}
    if database_url:
        env["CANARY_DATABASE_URL"] = database_url
    argv = [sys.executable, "-m", "server", "--port", str(port), "--data", str(data)]
    if processes > 1:
        argv += ["--processes", str(processes)]
    process = subprocess.Popen(argv, cwd=root, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_until_up(f"{url}/api/health", process, 180)
    except BaseException:
        stop(process)
        raise
    return Server(label=label, url=url, process=process, postgres=pg if database_url else None)


def load() -> str:
    """The 1, 5 and 15 minute load averages."""
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def median_rate(server: Server, name: str) -> float:
    """The median of one figure's repeats."""
    return statistics.median(server.rates[name])


def cores(server: Server, name: str) -> str:
    """The median fractions of a core the server, PostgreSQL and the clients used during one figure, and the
    CPU time per point they add up to (what a loaded machine changes least)."""
    runs = server.cpu[name]
    parts = [statistics.median(r[i] for r in runs) for i in range(3)]
    per_point = statistics.median(
        sum(r) / rate * 1e6 for r, rate in zip(runs, server.rates[name], strict=True)
    )
    return (
        f"cores: server {parts[0]:.2f}, postgres {parts[1]:.2f}, clients {parts[2]:.2f}; "
        f"CPU {per_point:.1f} us/point"
    )


def measure(servers: list[Server], figures: list[tuple[str, int]], points: int, repeats: int) -> None:
    """Each figure (name, clients) on each server, taking turns, `repeats` times."""
    for _ in range(repeats):
        for name, clients in figures:
            for server in servers:
                rate, used = ingest_rate(server, points, clients)
                server.rates.setdefault(name, []).append(rate)
                server.cpu.setdefault(name, []).append(used)


def main() -> None:
    """Measure SQLite and PostgreSQL (when a server is named), then several processes on PostgreSQL."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=200_000, help="points per ingest measurement")
    parser.add_argument("--repeats", type=int, default=3, help="repeats of each ingest figure (median)")
    parser.add_argument("--jobs", type=int, default=500, help="claims per latency measurement")
    parser.add_argument(
        "--processes", type=int, default=4, help="server processes of the several-process figure"
    )
    parser.add_argument("--clients", type=int, default=8, help="clients of the several-process figure")
    parser.add_argument(
        "--baseline", type=Path, help="another checkout whose server to measure beside this one"
    )
    args = parser.parse_args()
    admin = os.environ.get("CANARY_BENCH_POSTGRES_URL") or os.environ.get("CANARY_TEST_POSTGRES_URL")
    print(
        f"{os.cpu_count()} CPUs; batches of {BATCH:,} points over {len(KEYS)} series; {args.points:,} points a figure"
    )
    print(f"load before: {load()}")
    roots = [("", ROOT)] + ([(f" ({args.baseline.name})", args.baseline.resolve())] if args.baseline else [])
    with tempfile.TemporaryDirectory(prefix="canary-bench-") as tmp, databases(admin) as new_database:
        pg = None
        if admin:
            engine = create_engine(admin, poolclass=NullPool)
            pg = postmaster(engine)
            engine.dispose()
        servers: list[Server] = []
        try:
            for suffix, root in roots:
                servers.append(start(f"sqlite{suffix}", root, Path(tmp) / f"sqlite{len(servers)}", "", None))
                if admin:
                    url = new_database()
                    servers.append(start(f"postgres{suffix}", root, Path(tmp) / f"pg{len(servers)}", url, pg))
            measure(servers, [("1 client", 1), ("4 clients", 4)], args.points, args.repeats)
            claims = {s.label: sorted(claim_latencies(s.url, args.jobs)) for s in servers}
        finally:
            for server in servers:
                stop(server.process)
        for server in servers:
            lat = claims[server.label]
            p95 = lat[min(len(lat) - 1, int(0.95 * len(lat)))]
            print(
                f"{server.label:<22} ingest {median_rate(server, '1 client'):>9,.0f} points/s (1 client)  "
                f"{median_rate(server, '4 clients'):>9,.0f} points/s (4 clients)   claim median "
                f"{statistics.median(lat) * 1e3:6.2f} ms  p95 {p95 * 1e3:6.2f} ms  ({args.jobs} claims)"
            )
            print(f"{'':<22}   1 client {cores(server, '1 client')}")
        by_label = {s.label: s for s in servers}
        if "postgres" in by_label:
            pg_rate, lite_rate = (median_rate(by_label[k], "1 client") for k in ("postgres", "sqlite"))
            print(f"postgres / sqlite, 1 client: {pg_rate / lite_rate:.2f}")
        print(f"load after: {load()}")
        if not admin:
            print("postgres   skipped: set CANARY_BENCH_POSTGRES_URL (or run under scripts/test-postgres.sh)")
            return
        several_processes(tmp, new_database, pg, args)


def several_processes(
    tmp: str, new_database: Callable[[], str], pg: psutil.Process | None, args: argparse.Namespace
) -> None:
    """One PostgreSQL server process beside `--processes` of them, `--clients` clients each, taking turns."""
    print(f"load before: {load()}")
    one = two = None
    try:
        one = start("1 process", ROOT, Path(tmp) / "one", new_database(), pg)
        two = start(
            f"{args.processes} processes", ROOT, Path(tmp) / "many", new_database(), pg, args.processes
        )
        figures = [("1 client", 1), (f"{args.clients} clients", args.clients)]
        measure([one, two], figures, args.points, args.repeats)
    finally:
        for server in (one, two):
            if server is not None:
                stop(server.process)
    base = median_rate(one, "1 client")
    for server in (one, two):
        for name, _ in figures:
            rate = median_rate(server, name)
            print(
                f"postgres, {server.label:<12} {name:<10} {rate:>9,.0f} points/s  ({rate / base:.2f}x one "
                f"process with 1 client)  {cores(server, name)}"
            )
    print(f"load after: {load()}")


if __name__ == "__main__":
    main()
