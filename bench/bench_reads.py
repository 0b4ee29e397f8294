"""Downsampled series reads: one 1,000,000-point series into 1,000 buckets, over HTTP and in-process.

    python bench/bench_reads.py                 # 1,000,000 points, 1,000 buckets, median of 15
    python bench/bench_reads.py --quick         # 100,000 points, median of 7 (a check, not a figure)

The series is ingested through the REST endpoint into a real server on a temporary data dir (steps spaced 8
apart, as with 8 parallel envs), then read with GET /api/runs/{id}/metrics?max_points=N on the step and the
wall-time axes; the in-process figure calls server.series.series_view on the same SQLite file (no HTTP, no
JSON encoding). A raw full read (every point, in-process) is timed beside them for scale.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from servers import start_server, stop  # noqa: E402

TOKEN = "bench-token-0123456789"
KEY = "losses/qf_loss"


def timed(fn: Callable[[], object], repeats: int) -> float:
    """Median milliseconds of fn() over repeats calls, after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        began = time.perf_counter()
        fn()
        times.append(time.perf_counter() - began)
    return statistics.median(times) * 1e3


def main() -> None:
    """Build the series, time the reads, print medians."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--buckets", type=int, default=1_000)
    parser.add_argument("--repeats", type=int, default=15, help="timed reads per figure (at least 7)")
    parser.add_argument("--quick", action="store_true", help="100,000 points, 7 repeats")
    args = parser.parse_args()
    if args.quick:
        args.points, args.repeats = 100_000, 7
    if args.repeats < 7 or args.points < 1 or args.buckets < 1:
        parser.error("--repeats must be at least 7, --points and --buckets at least 1")

    data = Path(tempfile.mkdtemp(prefix="canary-reads-"))
    process, url = start_server(data / "data", token=TOKEN, log=data / "server.log")
    headers = {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"}
    try:
        with httpx.Client(base_url=url, timeout=120) as client:
            run_id = client.post("/api/runs", json={"project": "bench"}, headers=headers).json()["id"]
            began = time.perf_counter()
            for start in range(0, args.points, 10_000):
                idx = range(start, min(args.points, start + 10_000))
                body = {
                    "keys": [KEY],
                    "key": [0] * len(idx),
                    "step": [i * 8 for i in idx],
                    "value": [((i * 2654435761) % 1000) / 1000.0 for i in idx],
                    "wall_time": [1.7e9 + i * 0.01 for i in idx],
                }
                response = client.post(
                    f"/api/runs/{run_id}/metrics", content=json.dumps(body), headers=headers
                )
                response.raise_for_status()
            print(f"ingested {args.points:,} points in {time.perf_counter() - began:.1f} s")

            for x in ("step", "wall_time"):
                params = {"key": KEY, "x": x, "max_points": args.buckets}
                answer = client.get(f"/api/runs/{run_id}/metrics", params=params).json()
                assert answer["points"] == args.points, answer["points"]
                n = len(answer["buckets"]["x"])

                def get(p: dict[str, object] = params) -> object:
                    return client.get(f"/api/runs/{run_id}/metrics", params=p).raise_for_status()  # type: ignore[arg-type]

                ms = timed(get, args.repeats)
                print(f"HTTP        x={x:<9} {args.points:,} points -> {n:,} buckets: median {ms:7.1f} ms")

        from server import series
        from server.db import Database

        db = Database(f"sqlite:///{data / 'data' / 'canary.db'}")
        try:
            for x in ("step", "wall_time"):

                def read(x: str = x) -> object:
                    with db.read() as session:
                        return series.series_view(
                            session, run_id=run_id, key=KEY, x=x, max_points=args.buckets
                        )

                n = len(read()["buckets"]["x"])  # type: ignore[index]
                ms = timed(read, args.repeats)
                print(f"in-process  x={x:<9} {args.points:,} points -> {n:,} buckets: median {ms:7.1f} ms")

            def raw() -> object:
                with db.read() as session:
                    return series.read_series(session, run_id, KEY)

            ms = timed(raw, max(3, args.repeats // 5))
            print(f"in-process  raw read of every point (for scale):                median {ms:7.1f} ms")
        finally:
            db.dispose()
    finally:
        stop(process)
        shutil.rmtree(data, ignore_errors=True)


if __name__ == "__main__":
    main()
