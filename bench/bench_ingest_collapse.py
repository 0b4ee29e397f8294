"""What collapse detection adds to metric ingest: store_batch with and without the collapse watch as its after-store hook.

Each batch is what a SAC trainer sends: every detector-watched key (losses, alpha, entropy, Q, saturation,
returns, episode lengths, throughput) at each logged step, plus a few keys no detector reads, for a healthy
run. Each batch is stored into two runs, one watched and one not, back to back, so both timings of a batch see
the machine in the same state; prints the microseconds per batch and per point of each, the median of each
batch's difference (wall and CPU time), the stored detector state's size, and how long writing it as JSON
takes.

    .venv/bin/python bench/bench_ingest_collapse.py [--batches 200] [--steps-per-batch 50]
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import random
import statistics
import sys
import tempfile
import time
import timeit
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy import select

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from server import collapse, ingest
from server.db import SQLITE_JSON_WRITER, Database, run_migrations
from server.models import Alert, DetectorState, Run, utcnow
from server.settings import Settings
from server.webhooks import WebhookDispatcher

WATCHED = [
    "eval/return",
    "losses/actor_loss",
    "losses/alpha",
    "losses/alpha_loss",
    "losses/entropy",
    "losses/grad_norm",
    "losses/qf_loss",
    "losses/qf_mean_values",
    "time/sps",
    "train/action_saturation",
    "train/episode_len",
    "train/return",
]
UNWATCHED = ["time/rollout_time", "time/update_time", "charts/learning_rate"]


def make_batches(n: int, steps_per_batch: int, step_every: int = 100) -> list[ingest.Batch]:
    """Healthy-looking SAC batches, deterministic."""
    rng = random.Random(0)
    keys = WATCHED + UNWATCHED
    out = []
    step = 0
    for _ in range(n):
        idx: list[int] = []
        steps: list[int] = []
        values: list[float] = []
        for _ in range(steps_per_batch):
            step += step_every
            for i, key in enumerate(keys):
                idx.append(i)
                steps.append(step)
                values.append(_value(key, step, rng))
        payload: dict[str, Any] = {
            "keys": keys,
            "key": idx,
            "step": steps,
            "value": values,
            "wall_time": [1.7e9 + s / 1000 for s in steps],
        }
        out.append(ingest.validate_batch(payload))
    return out


def _value(key: str, step: int, rng: random.Random) -> float:
    if key == "losses/alpha":
        return 0.2 * math.exp(-step / 200_000) + rng.random() * 0.01
    if key == "losses/alpha_loss":
        # alpha x (entropy - target), as CleanRL logs it, for an entropy held near its target of -1 nats: a
        # loss that said the entropy sat far from its target would make the tuner look broken (AlphaCollapse)
        return 0.2 * math.exp(-step / 200_000) * rng.gauss(0, 0.1)
    if key == "losses/entropy":
        return -1.0 + rng.gauss(0, 0.1)
    if key.endswith("return"):
        return -1000 + step / 200 + rng.gauss(0, 30)
    if key == "train/episode_len":
        return 200.0
    if key == "time/sps":
        return 3000 + rng.gauss(0, 100)
    if key == "train/action_saturation":
        return 0.05 + rng.random() * 0.02
    return 1.0 + rng.random()


def _new_run(db: Database, name: str) -> int:
    with db.write() as session:
        run_row = Run(project="bench", name=name, source="sdk", config={}, created_at=utcnow())
        session.add(run_row)
        session.flush()
        return run_row.id


def run(
    db: Database, batches: list[ingest.Batch], watch: collapse.CollapseWatch
) -> dict[str, dict[str, list[float]]]:
    """Each batch stored twice, into a run without the collapse watch and into one with it, one after the other
    (in turn which goes first), each in its own write transaction as the endpoint does: the two timings of a
    batch see the same machine, so a machine that speeds up or slows down between batches moves both.

    Returns wall and CPU seconds per store_batch call: {"plain" | "watched": {"wall" | "cpu": [...]}}."""
    runs = {"plain": (_new_run(db, "plain"), []), "watched": (_new_run(db, "watched"), [watch.on_ingest])}
    timings: dict[str, dict[str, list[float]]] = {name: {"wall": [], "cpu": []} for name in runs}
    for i, b in enumerate(batches):
        for name in ("plain", "watched") if i % 2 == 0 else ("watched", "plain"):
            run_id, hooks = runs[name]
            t0, c0 = time.perf_counter(), time.process_time()
            with db.write() as session:
                ingest.store_batch(session, run_id=run_id, batch=b, after_store=hooks)
            timings[name]["wall"].append(time.perf_counter() - t0)
            timings[name]["cpu"].append(time.process_time() - c0)
    watched = runs["watched"][0]
    watch.flush()  # the state as the last batch left it (it is written every few thousand points)
    with db.read() as session:
        row = session.get(DetectorState, watched)
        state = row.state if row is not None else {}
        raised = session.scalars(select(Alert.signature).where(Alert.run_id == watched)).all()
    # a healthy run raises none: an alarmed detector does more work per point than a quiet one
    print(f"  alerts raised: {len(raised)}" + (f" ({', '.join(sorted(set(raised)))})" if raised else ""))
    print(f"  detector state after {len(batches)} batches: {len(str(state)) / 1024:.1f} KiB (repr)")
    print("  writing it as JSON, median of 5 x 20: " + _write_times(state))
    return timings


def _write_times(state: dict[str, Any]) -> str:
    """The database's JSON writer (SQLite's) on the stored state, against the standard library's."""
    writers: dict[str, Callable[[Any], str]] = {
        "the database's writer": SQLITE_JSON_WRITER,
        "json.dumps": json.dumps,
    }
    out = []
    for name, write in writers.items():
        runs = [timeit.timeit(functools.partial(write, state), number=20) / 20 for _ in range(5)]
        out.append(f"{name} {statistics.median(runs) * 1e3:.2f} ms")
    return ", ".join(out)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, default=200)
    parser.add_argument("--steps-per-batch", type=int, default=50)
    args = parser.parse_args()
    batches = make_batches(args.batches, args.steps_per_batch)
    points = len(batches[0])
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{tmp}/bench.db"
        run_migrations(url)
        db = Database(url)
        settings = Settings(data_dir=Path(tmp), token="bench-token-0123456789")
        watcher = collapse.CollapseWatch(db, settings, WebhookDispatcher(db), collapse.AlertHub())
        print(
            f"{len(batches)} batches of {points} points ({len(WATCHED)} watched + {len(UNWATCHED)} other keys)"
        )
        timings = run(db, batches, watcher)
        for name, label in (("plain", "ingest only"), ("watched", "ingest + detectors")):
            wall, cpu = (statistics.median(timings[name][k]) for k in ("wall", "cpu"))
            print(
                f"  {label:20s} median {wall * 1e6:8.0f} us/batch  {wall * 1e6 / points:6.2f} us/point"
                f"  (CPU {cpu * 1e6 / points:6.2f})"
            )
        extra = {
            k: statistics.median(
                w - p for w, p in zip(timings["watched"][k], timings["plain"][k], strict=True)
            )
            for k in ("wall", "cpu")
        }
        share = extra["wall"] / statistics.median(timings["plain"]["wall"])
        print(
            f"detectors add {extra['wall'] * 1e6:.0f} us/batch = {extra['wall'] * 1e6 / points:.2f} us/point "
            f"({share:+.0%}); CPU {extra['cpu'] * 1e6 / points:.2f} us/point "
            "(medians of each batch's difference)"
        )
        db.dispose()
    return 0


if __name__ == "__main__":
    sys.exit(main())
