"""Benchmark the dashboard's two heavy paths and print figures.

1. GET /api/compare over R runs of P points each onto a G-point grid (defaults: 30 × 100,000 → 1,000),
   through the ASGI app in process (routing, SQLite reads, statistics, JSON): median and p90 ms.
   Goal: median ≤ 300 ms. The last case leaves metric and group_by open (Compare picks them) and asks for a
   threshold, so it also pays for the time to threshold, P(A > B) between the groups and the parallel
   coordinates.
2. The Runs page with N runs (default 1,000) in headless Chromium against a real server subprocess: time from
   navigation start until every row is in the table. Goal: ≤ 1 s.

    python bench/bench_compare.py              # full sizes
    python bench/bench_compare.py --quick      # small sizes, to check the benchmark works
    python bench/bench_compare.py --skip-browser
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from fastapi.testclient import TestClient
from servers import start_server, stop

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from server import ingest  # noqa: E402
from server.app import create_app  # noqa: E402
from server.services import compare_service  # noqa: E402
from server.services import runs as runs_service  # noqa: E402
from server.settings import Settings  # noqa: E402
from tests.headless import CHROMIUM, LAUNCH_ARGS  # noqa: E402

TOKEN = "bench-token-0123456789"


def seed_compare_data(app: object, *, runs: int, points: int) -> list[int]:
    """Create `runs` finished runs in two groups, each with `points` points of eval/success_once and time keys."""
    db = app.state.db  # type: ignore[attr-defined]
    now = datetime.now(UTC)
    ids: list[int] = []
    rng = np.random.default_rng(0)
    for i in range(runs):
        algo = "sac" if i % 2 == 0 else "ppo"
        with db.write() as session:
            run = runs_service.create_run(
                session,
                project="bench",
                name=f"{algo}-{i}",
                group=f"bench-{algo}",
                config={"algo": algo, "env": {"id": "PickCube-v1"}, "seed": i},
                tags=[],
                source="sdk",
                now=now,
            )
            ids.append(run.id)
        steps = np.arange(points, dtype=np.int64) * 100
        success = 1 / (1 + np.exp(-(steps / steps[-1] * 12 - 6 + rng.normal(0, 0.5)))) + rng.normal(
            0, 0.02, points
        )
        rollout = steps * (0.001 + 0.0002 * (i % 3))
        update = steps * 0.0015
        # Stored in slices so one transaction never holds the whole run.
        for lo in range(0, points, 50_000):
            sl = slice(lo, lo + 50_000)
            n = steps[sl].size
            batch = ingest.Batch(
                keys=["eval/success_once", "time/rollout_time", "time/update_time"],
                key=np.repeat(np.arange(3, dtype=np.int64), n),
                step=np.tile(steps[sl], 3),
                value=np.concatenate([success[sl], rollout[sl], update[sl]]).astype(np.float64),
                wall_time=np.tile(1.7e9 + steps[sl] * 0.003, 3).astype(np.float64),
            )
            with db.write() as session:
                ingest.store_batch(session, run_id=run.id, batch=batch)
        with db.write() as session:
            runs_service.finish_run(
                session, run_id=run.id, status="succeeded", summary=None, error=None, now=now
            )
    return ids


def bench_compare(*, runs: int, points: int, grid: int, repeats: int) -> None:
    """Time GET /api/compare on the step and train_time axes, with the t band and the IQM bootstrap."""
    with tempfile.TemporaryDirectory() as tmp:
        app = create_app(Settings(data_dir=Path(tmp), token=TOKEN, reaper_interval_s=3600))
        with TestClient(app) as client:
            t0 = time.perf_counter()
            ids = seed_compare_data(app, runs=runs, points=points)
            print(f"seeded {runs} runs x {points:,} points x 3 keys in {time.perf_counter() - t0:.1f} s")
            run_ids = ",".join(map(str, ids))
            # The machine may be shared: say how busy it was, so figures from different moments are not compared.
            print("load average (1, 5, 15 min) before timing: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
            metric = {"metric": "eval/success_once"}
            cases: list[tuple[str, dict[str, str | float]]] = [
                ("x=step, mean + t95", {"x": "step", **metric}),
                ("x=train_time, mean + t95", {"x": "train_time", **metric}),
                ("x=step, iqm + bootstrap95 (2000)", {"x": "step", "center": "iqm", **metric}),
                ("x=train_time, defaults + threshold", {"x": "train_time", "threshold": 0.5}),
            ]
            for label, extra in cases:
                params: dict[str, str | float] = {"run_ids": run_ids, "points": grid, **extra}
                for cold in (True, False):
                    times = []
                    for _ in range(repeats):
                        if cold:
                            # Cold: every series is read from SQLite (the first look at these runs).
                            compare_service._cache.clear()
                        start = time.perf_counter()
                        r = client.get("/api/compare", params=params)
                        times.append((time.perf_counter() - start) * 1000)
                        assert r.status_code == 200, r.text
                    times.sort()
                    p90 = times[min(len(times) - 1, int(0.9 * len(times)))]
                    print(
                        f"/api/compare {label}, {'cold' if cold else 'warm (series cached)'}: {runs} runs x "
                        f"{points:,} points -> {grid} grid: median {statistics.median(times):.0f} ms, "
                        f"p90 {p90:.0f} ms over {repeats} (goal <= 300 ms median)"
                    )
            print("load average (1, 5, 15 min) after timing: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))


def bench_runs_page(*, runs: int, repeats: int) -> None:
    """Time the Runs page with `runs` runs until every row is drawn, in headless Chromium."""
    if not os.path.exists(CHROMIUM):
        print(f"Runs page: skipped, no chromium at {CHROMIUM}")
        return
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp)
        app = create_app(Settings(data_dir=data, token=TOKEN, reaper_interval_s=3600))
        now = datetime.now(UTC)
        with app.state.db.write() as session:
            for i in range(runs):
                runs_service.create_run(
                    session,
                    project="bench",
                    name=f"run-{i}",
                    group=f"g{i % 20}",
                    config={
                        "algo": "sac" if i % 2 else "ppo",
                        "env": {"id": "Pendulum-v1"},
                        "total_timesteps": 50_000,
                    },
                    tags=["bench"],
                    source="sdk",
                    now=now,
                )
        app.state.db.dispose()
        proc, url = start_server(data, token=TOKEN, timeout=60)
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=LAUNCH_ARGS)
                page = browser.new_page(viewport={"width": 1400, "height": 1000})
                page.goto(f"{url}/compare")  # warm the static caches once, as a returning user has them
                times = []
                for _ in range(repeats):
                    page.goto(f"{url}/")
                    page.wait_for_function(
                        f"() => document.querySelectorAll('#runs-table tbody tr').length === {runs}"
                    )
                    times.append(page.evaluate("() => performance.now()"))
                browser.close()
            print(
                f"Runs page with {runs} runs: rows drawn {statistics.median(times):.0f} ms after navigation "
                f"(median of {repeats}; goal <= 1000 ms)"
            )
        finally:
            stop(proc)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--grid", type=int, default=1_000)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--page-runs", type=int, default=1_000)
    parser.add_argument("--quick", action="store_true", help="small sizes, to check that the benchmark works")
    parser.add_argument("--skip-browser", action="store_true")
    args = parser.parse_args()
    if args.quick:
        args.runs, args.points, args.grid, args.repeats, args.page_runs = 6, 30_000, 200, 3, 100
    bench_compare(runs=args.runs, points=args.points, grid=args.grid, repeats=args.repeats)
    if not args.skip_browser:
        bench_runs_page(runs=args.page_runs, repeats=max(3, args.repeats // 3))


if __name__ == "__main__":
    main()
