"""Metric ingest throughput through the REST endpoint into SQLite, and the same load into an MLflow server.

    python bench/bench_ingest.py                    # 2,000,000 points in 10,000-point batches, 1 and 2 threads
    python bench/bench_ingest.py --quick            # 200,000 points (a check that it works, not a figure)
    python bench/bench_ingest.py --no-mlflow        # Canary only
    python bench/bench_ingest.py --breakdown-only   # where the time of one batch goes, in-process

Canary: a real server (`python -m server`, temporary data dir) and client threads that each post pre-encoded
batches (10 interleaved series, steps increasing) to their own run; points/s is points over the wall time
from the first request to the last answer, median of --repeats runs.
MLflow: a tracking server with a SQLite backend, driven by `MlflowClient.log_batch` at its 1,000-metric limit
with the same threads (on fewer points by default: it is far slower, and a rate is a rate). MLflow is not a
Canary dependency (its pins clash), so it lives in its own virtualenv under bench/out/, created on first use.
The server's CPU time per batch is printed beside each Canary figure: on a busy machine it says what the
server itself costs, which the wall-clock rate cannot.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import httpx
import psutil
from servers import free_port, start_server, stop, wait_until_up

ROOT = Path(__file__).resolve().parent.parent
OUT = Path(__file__).resolve().parent / "out"
MLFLOW_VENV = OUT / "mlflow-venv"
TOKEN = "bench-token-0123456789"
KEYS = [f"losses/k{i}" for i in range(10)]
MLFLOW_BATCH = 1000  # MLflow's LogBatch limit: at most 1,000 metrics per request


def canary_bodies(points: int, batch: int, offset: int) -> list[bytes]:
    """Pre-encoded columnar batches: KEYS interleaved, each series' steps increasing."""
    bodies = []
    n_keys = len(KEYS)
    for start in range(0, points, batch):
        size = min(batch, points - start)
        idx = range(start, start + size)
        bodies.append(
            json.dumps(
                {
                    "keys": KEYS,
                    "key": [i % n_keys for i in idx],
                    "step": [(i // n_keys) * 8 for i in idx],
                    "value": [((i * 2654435761) % 1000) / 1000.0 for i in idx],
                    "wall_time": [1.7e9 + offset + i * 1e-4 for i in idx],
                }
            ).encode()
        )
    return bodies


def bench_canary(points: int, batch: int, threads: int, repeats: int) -> list[float]:
    """Points/s of each repeat, against one fresh Canary server."""
    data = Path(tempfile.mkdtemp(prefix="canary-bench-"))
    process, url = start_server(data / "data", token=TOKEN, log=data / "server.log")
    headers = {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"}
    rates = []
    try:
        server_cpu = psutil.Process(process.pid)
        per_thread = points // threads
        for repeat in range(repeats):
            bodies = [canary_bodies(per_thread, batch, offset=repeat * 10**6 + t) for t in range(threads)]
            with httpx.Client(base_url=url, timeout=60) as setup:
                runs = [
                    setup.post("/api/runs", json={"project": "bench"}, headers=headers).json()["id"]
                    for _ in range(threads)
                ]
            failures: list[str] = []
            barrier = threading.Barrier(threads + 1)

            def send(
                t: int, run_id: int, my_bodies: list[bytes], barrier: threading.Barrier, failures: list[str]
            ) -> None:
                with httpx.Client(base_url=url, timeout=120) as client:
                    barrier.wait()
                    for body in my_bodies:
                        response = client.post(f"/api/runs/{run_id}/metrics", content=body, headers=headers)
                        if response.status_code != 200:
                            failures.append(f"thread {t}: {response.status_code} {response.text[:200]}")
                            return

            workers = [
                threading.Thread(target=send, args=(t, runs[t], bodies[t], barrier, failures))
                for t in range(threads)
            ]
            for w in workers:
                w.start()
            barrier.wait()
            cpu_before = server_cpu.cpu_times()
            began = time.perf_counter()
            for w in workers:
                w.join()
            elapsed = time.perf_counter() - began
            cpu_after = server_cpu.cpu_times()
            if failures:
                raise RuntimeError("; ".join(failures))
            total = per_thread * threads
            rates.append(total / elapsed)
            # The server's own CPU per batch: the ceiling it would reach on an idle core, whatever else runs here.
            cpu = (cpu_after.user + cpu_after.system) - (cpu_before.user + cpu_before.system)
            print(
                f"  canary  threads={threads} repeat {repeat + 1}: {rates[-1]:>12,.0f} points/s"
                f"   (server CPU {cpu / (total / batch) * 1e3:.1f} ms per batch,"
                f" {total / cpu:,.0f} points per CPU-second)",
                flush=True,
            )
    finally:
        stop(process)
        shutil.rmtree(data, ignore_errors=True)
    return rates


MLFLOW_DRIVER = r"""
import json, sys, threading, time
from mlflow.entities import Metric
from mlflow.tracking import MlflowClient

url, points, threads, batch, repeats = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
keys = [f"losses/k{i}" for i in range(10)]
client = MlflowClient(tracking_uri=url)
experiment = client.create_experiment(f"bench-{time.time()}")
per_thread = points // threads
for repeat in range(repeats):
    runs = [client.create_run(experiment).info.run_id for _ in range(threads)]
    batches = []
    for t in range(threads):
        mine = []
        for start in range(0, per_thread, batch):
            mine.append([
                Metric(keys[i % 10], ((i * 2654435761) % 1000) / 1000.0, int((1.7e9 + i * 1e-4) * 1000), (i // 10) * 8)
                for i in range(start, min(per_thread, start + batch))
            ])
        batches.append(mine)
    barrier = threading.Barrier(threads + 1)
    def send(t):
        own = MlflowClient(tracking_uri=url)
        barrier.wait()
        for metrics in batches[t]:
            own.log_batch(runs[t], metrics=metrics)
    workers = [threading.Thread(target=send, args=(t,)) for t in range(threads)]
    for w in workers:
        w.start()
    barrier.wait()
    began = time.perf_counter()
    for w in workers:
        w.join()
    rate = per_thread * threads / (time.perf_counter() - began)
    print(json.dumps({"repeat": repeat, "rate": rate}), flush=True)
"""


def ensure_mlflow() -> Path:
    """The python of a virtualenv that has MLflow, created under bench/out/ on first use."""
    python = MLFLOW_VENV / "bin" / "python"
    check = [str(python), "-c", "import mlflow"]
    if python.exists() and subprocess.run(check, capture_output=True).returncode == 0:
        return python
    print(
        f"creating a virtualenv for MLflow in {MLFLOW_VENV.relative_to(ROOT)} (first use only)...", flush=True
    )
    OUT.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, "-m", "venv", str(MLFLOW_VENV)], check=True)
    subprocess.run([str(python), "-m", "pip", "install", "--quiet", "mlflow"], check=True)
    return python


def bench_mlflow(points: int, threads: int, repeats: int) -> list[float]:
    """Points/s of each repeat into a fresh MLflow tracking server on a SQLite backend."""
    python = ensure_mlflow()
    data = Path(tempfile.mkdtemp(prefix="mlflow-bench-"))
    port = free_port()
    log = (data / "server.log").open("wb")
    process = subprocess.Popen(
        [
            str(MLFLOW_VENV / "bin" / "mlflow"),
            "server",
            "--backend-store-uri",
            f"sqlite:///{data / 'mlflow.db'}",
            "--default-artifact-root",
            str(data / "artifacts"),
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{port}"
    rates = []
    try:
        wait_until_up(f"{url}/health", process, timeout=300)
        driver = subprocess.Popen(
            [
                str(python),
                "-c",
                MLFLOW_DRIVER,
                url,
                str(points),
                str(threads),
                str(MLFLOW_BATCH),
                str(repeats),
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert driver.stdout is not None
        for line in driver.stdout:
            result = json.loads(line)
            rates.append(float(result["rate"]))
            print(
                f"  mlflow  threads={threads} repeat {result['repeat'] + 1}: {rates[-1]:>12,.0f} points/s",
                flush=True,
            )
        if driver.wait() != 0:
            raise RuntimeError(f"the MLflow driver failed (exit {driver.returncode})")
    finally:
        stop(process)
        log.close()
        shutil.rmtree(data, ignore_errors=True)
    return rates


def breakdown(batch: int, batches: int, *, after_store: Sequence[Any] = ()) -> dict[str, float]:
    """Milliseconds per batch spent decoding+validating, storing, and committing, in-process on a temp file
    (with `after_store` hooks run inside the store's transaction, as the app runs the collapse watch)."""
    from server import ingest
    from server.db import Database, run_migrations
    from server.models import Run

    data = Path(tempfile.mkdtemp(prefix="canary-breakdown-"))
    url = f"sqlite:///{data / 'canary.db'}"
    run_migrations(url)
    db = Database(url)
    bodies = canary_bodies(batch * batches, batch, offset=0)
    parse, store, commit = [], [], []
    try:
        with db.write() as session:
            run = Run(project="bench")
            session.add(run)
            session.flush()
            run_id = run.id
        for body in bodies:
            t0 = time.perf_counter()
            parsed = ingest.parse_batch(body)
            t1 = time.perf_counter()
            with db.write_lock, db.write_sessionmaker() as session:
                ingest.store_batch(session, run_id=run_id, batch=parsed, after_store=after_store)
                t2 = time.perf_counter()
                session.commit()
            t3 = time.perf_counter()
            parse.append(t1 - t0)
            store.append(t2 - t1)
            commit.append(t3 - t2)
    finally:
        db.dispose()
        shutil.rmtree(data, ignore_errors=True)
    ms = {
        "decode+validate": statistics.median(parse) * 1e3,
        "store (points, rollups, summaries)": statistics.median(store) * 1e3,
        "commit": statistics.median(commit) * 1e3,
    }
    print(f"  in-process, median ms per {batch:,}-point batch (no HTTP):")
    for name, value in ms.items():
        print(f"    {name:<36} {value:7.2f}")
    total = sum(ms.values())
    print(f"    {'total':<36} {total:7.2f}  -> {batch / total * 1e3:,.0f} points/s in-process")
    return ms


def main() -> None:
    """Parse flags, run the benchmarks, print the figures."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--points", type=int, default=2_000_000, help="points per measured run")
    parser.add_argument("--batch", type=int, default=10_000, help="points per Canary request")
    parser.add_argument("--threads", default="1,2", help="client thread counts to measure, comma-separated")
    parser.add_argument("--repeats", type=int, default=3, help="runs per setting (the median is reported)")
    parser.add_argument(
        "--mlflow-points",
        type=int,
        default=100_000,
        help="points per MLflow run (default 100,000: at its few thousand points/s, 2M would take most of an hour)",
    )
    parser.add_argument("--no-mlflow", action="store_true", help="skip the MLflow comparison")
    parser.add_argument(
        "--quick", action="store_true", help="200,000 points, 1 repeat: a check, not a figure"
    )
    parser.add_argument("--breakdown-only", action="store_true", help="only the in-process time breakdown")
    args = parser.parse_args()
    if args.quick:
        args.points, args.repeats = 200_000, 1
        args.mlflow_points = min(args.mlflow_points, 20_000)
    thread_counts = [int(t) for t in args.threads.split(",") if t.strip()]
    if args.points < args.batch or any(t < 1 for t in thread_counts):
        parser.error("--points must be at least --batch and thread counts at least 1")

    print("== where the time goes")
    breakdown(args.batch, 20 if not args.quick else 5)
    print(
        "== the same with an after-store hook (run inside the store's transaction, as the collapse watch is)"
    )
    from server import ingest

    def hook(_session: object, _run_id: int, points: ingest.SeriesBatch) -> None:
        for steps, values, _walls in points.values():
            float(values.sum()) + int(steps[-1])

    breakdown(args.batch, 20 if not args.quick else 5, after_store=[hook])
    if args.breakdown_only:
        return
    print(f"== canary: {args.points:,} points in {args.batch:,}-point batches")
    canary: dict[int, float] = {}
    for threads in thread_counts:
        canary[threads] = statistics.median(bench_canary(args.points, args.batch, threads, args.repeats))
        print(f"canary  threads={threads}: median {canary[threads]:,.0f} points/s")
    if args.no_mlflow:
        return
    mlflow_points = args.mlflow_points
    print(f"== mlflow: {mlflow_points:,} points via log_batch of {MLFLOW_BATCH:,} metrics")
    for threads in thread_counts:
        rate = statistics.median(bench_mlflow(mlflow_points, threads, args.repeats))
        print(f"mlflow  threads={threads}: median {rate:,.0f} points/s")
        print(f"ratio   threads={threads}: canary / mlflow = {canary[threads] / rate:,.1f}x")


if __name__ == "__main__":
    main()
