"""Benchmark the Runs page with N runs (default 1,000) in headless Chromium, and print the figures.

Each run is what a real one looks like on the page: a whole stored run config (every field filled in, as a
submitted run's is), tags, notes, three projects, and a handful of metric series whose latest values fill the
metric and return columns (Canary's, SB3's and CleanRL's return keys, a third each). The server is a real
`python -m server` subprocess; the time is from navigation start until every row is in the table (and, printed
beside it, until the rows far down the table are searchable too: they are hidden until the table is drawn).

It first times the list API alone (httpx, the query the page sends), then three views: the plain table; a hyperparameter table (three config columns, sorted by one) from its URL; and
the same with a column filter that keeps about half the runs. Goal: <= 1 s each.

    python bench/bench_runs_page.py              # 1,000 runs
    python bench/bench_runs_page.py --runs 100   # a quick check that it works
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
from typing import Any

import httpx
import numpy as np
from servers import start_server, stop

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rl.config import RunConfig  # noqa: E402
from server import ingest  # noqa: E402
from server.app import create_app  # noqa: E402
from server.services import runs as runs_service  # noqa: E402
from server.settings import Settings  # noqa: E402
from tests.headless import CHROMIUM, LAUNCH_ARGS  # noqa: E402

TOKEN = "bench-token-0123456789"
RETURN_KEYS = ("eval/return", "rollout/ep_rew_mean", "charts/episodic_return")
OTHER_KEYS = ("eval/success_once", "time/sps", "losses/qf_loss", "losses/actor_loss", "losses/alpha")
# The latest values the page asks GET /api/runs for (runs.js's METRIC_KEYS), to time that answer alone.
PAGE_LATEST = "eval/success_once,time/sps,eval/return,rollout/ep_rew_mean,charts/episodic_return,train/return"
HYPERPARAMETER_VIEW = "?cols=sac.batch_size,sac.policy_lr,env.num_envs&sort=-c:sac.batch_size"
FILTERED_VIEW = HYPERPARAMETER_VIEW + "&f.sac.batch_size=%3E%3D512"


def seed_runs(data: Path, runs: int) -> None:
    """Store `runs` runs with whole configs and a few series each, straight through the services."""
    app = create_app(Settings(data_dir=data, token=TOKEN, reaper_interval_s=3600))
    db = app.state.db
    now = datetime.now(UTC)
    rng = np.random.default_rng(0)
    with db.write() as session:
        for i in range(runs):
            config = RunConfig.model_validate(
                {
                    "algo": "sac",
                    "env": {"id": "Pendulum-v1", "num_envs": [4, 8, 16][i % 3]},
                    "total_timesteps": 50_000,
                    "seed": i,
                    "sac": {"batch_size": [256, 512, 1024][i % 3], "policy_lr": [3e-4, 1e-3][i % 2]},
                }
            ).model_dump(mode="json")
            run = runs_service.create_run(
                session,
                project=f"project-{i % 3}",
                name=f"sac-pendulum-{i}",
                group=f"g{i % 20}",
                config=config,
                tags=["bench", f"lr{i % 2}"],
                source="sdk",
                now=now,
            )
            runs_service.edit_run(
                session, run_id=run.id, changes={"notes": f"run {i}: a note of a few words"}
            )
            keys = [RETURN_KEYS[i % 3], *OTHER_KEYS]
            steps = np.arange(0, 50_000, 5_000, dtype=np.int64)
            n = steps.size
            batch = ingest.Batch(
                keys=keys,
                key=np.repeat(np.arange(len(keys), dtype=np.int64), n),
                step=np.tile(steps, len(keys)),
                value=rng.normal(0, 1, n * len(keys)).astype(np.float64),
                wall_time=np.tile(1.7e9 + steps * 0.01, len(keys)).astype(np.float64),
            )
            ingest.store_batch(session, run_id=run.id, batch=batch)
    db.dispose()


def time_view(page: Any, url: str, rows: int, repeats: int) -> tuple[list[float], list[float]]:
    """Milliseconds from navigation start until `rows` rows are drawn, and until the rows far down the table are
    searchable too (runs.js keeps them hidden until the table is drawn, then idle), once per repeat."""
    times, settled = [], []
    for _ in range(repeats):
        page.goto(url)
        page.wait_for_function(
            f"() => document.querySelectorAll('#runs-table tbody tr').length === {rows}", timeout=60_000
        )
        times.append(float(page.evaluate("() => performance.now()")))
        page.wait_for_function(
            "() => document.querySelector('#runs-table tbody').classList.contains('drawn')", timeout=60_000
        )
        settled.append(float(page.evaluate("() => performance.now()")))
    return times, settled


def time_api(url: str, config: str, repeats: int) -> list[float]:
    """Milliseconds for the server to answer the list the page asks for, with nothing drawn (httpx)."""
    params = {"limit": "1000", "config": config, "latest": PAGE_LATEST, "offset": "0"}
    times = []
    with httpx.Client(base_url=url, timeout=60) as client:
        for _ in range(repeats):
            t0 = time.perf_counter()
            client.get("/api/runs", params=params).raise_for_status()
            times.append((time.perf_counter() - t0) * 1000)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--runs", type=int, default=1_000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    if not os.path.exists(CHROMIUM):
        print(f"Runs page: skipped, no chromium at {CHROMIUM}")
        return
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp)
        t0 = time.perf_counter()
        seed_runs(data, args.runs)
        print(f"seeded {args.runs} runs (whole configs, 6 series each) in {time.perf_counter() - t0:.1f} s")
        proc, url = start_server(data, token=TOKEN, timeout=60)
        print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        try:
            for label, config in (
                ("no config", ""),
                ("3 config fields", "sac.batch_size,sac.policy_lr,env.num_envs"),
            ):
                times = time_api(url, config, args.repeats)
                print(
                    f"GET /api/runs as the page asks ({label}): answered in {statistics.median(times):.0f} ms "
                    f"(median of {args.repeats}, max {max(times):.0f})"
                )
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=LAUNCH_ARGS)
                page = browser.new_page(viewport={"width": 1400, "height": 1000})
                page.goto(f"{url}/compare")  # warm the static caches once, as a returning user has them
                kept = sum(1 for i in range(args.runs) if [256, 512, 1024][i % 3] >= 512)
                for label, view, rows in (
                    ("plain table", "/", args.runs),
                    ("3 config columns, sorted by one", f"/{HYPERPARAMETER_VIEW}", args.runs),
                    ("3 config columns, filtered to sac.batch_size >= 512", f"/{FILTERED_VIEW}", kept),
                ):
                    times, settled = time_view(page, f"{url}{view}", rows, args.repeats)
                    print(
                        f"Runs page, {label}: {rows} of {args.runs} runs drawn {statistics.median(times):.0f} ms "
                        f"after navigation (median of {args.repeats}, max {max(times):.0f}; goal <= 1000 ms); "
                        f"far rows searchable at {statistics.median(settled):.0f} ms"
                    )
                browser.close()
        finally:
            stop(proc)
        print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
