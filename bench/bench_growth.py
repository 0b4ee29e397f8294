"""Costs as the store grows: a store of 100 M points over 1,000 runs beside a nearly empty one, same script.

    python bench/bench_growth.py                         # SQLite, 100 M points (fill takes a while)
    python bench/bench_growth.py --points 10000000       # a tenth of it, for a quicker figure
    scripts/test-postgres.sh .venv/bin/python bench/bench_growth.py --backend both

The full store is generated directly in SQL (a recursive CTE on SQLite, generate_series on PostgreSQL), not
through ingest: points, then every rollup level grouped from the level below, then each series' summary
from its coarsest level, the same arithmetic ingest does (`--check` first proves it on a small store: a
generated run's rollups, summaries and reads equal those of the same points ingested through the server's
own code). Its shape, at `--points` P: one run with a P/10-point series, one with a P/100-point series, and
the rest of the runs (`--runs`, default 1,000) with five series each sharing the remaining points.

The baseline store starts empty: ingest is measured there first, then it gets only what the reads need
(the P/100-point series and the runs Compare reads, one series each). Measured on each, through a real
`python -m server` on loopback, median of `--repeats`:

- ingest: 10,000-point batches over 10 series into a new run (goal: full >= 0.8x the empty store's rate),
- a series read as 1,000 buckets: the P/10-point one beside the P/100-point one (goal: <= 1.5x),
- Compare of 30 runs, cold (a different 30 each repeat, so nothing is cached) and warm (goal: <= 300 ms),
- the Runs page's API call (GET /api/runs as runs.js asks: 1,000 rows, the latest values of its columns;
  goal: <= 100 ms) and its first 100 rows.

Each figure is given twice: by the wall clock, and by the server process's own CPU time for the request
(on a shared machine the first says how busy the machine was, the second what the request cost). Prints
figures and the load average around them; asserts nothing. The stores are deleted at the end
(`--keep` leaves the SQLite one and prints where). PostgreSQL: CANARY_BENCH_POSTGRES_URL or
CANARY_TEST_POSTGRES_URL names a server; a database is created for each store and dropped after.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sqlite3
import statistics
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import psutil
from servers import start_server, stop

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from server.db import run_migrations  # noqa: E402
from server.metrics.rollups import LEVEL_BITS, ROLLUP_LEVELS, ROLLUP_MIN_POINTS, choose_chunk_shift  # noqa: E402

TOKEN = "bench-token-0123456789"
HEADERS = {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"}
RUN_KEYS = ("eval/return", "losses/qf_loss", "losses/actor_loss", "losses/alpha", "time/sps")
COMPARED = "eval/return"
COMPARE_RUNS = 30
INGEST_KEYS = [f"ingest/k{i}" for i in range(10)]
INGEST_BATCH = 10_000
# The latest values the Runs page asks for (runs.js's METRIC_KEYS), as bench_runs_page.py sends them.
PAGE_LATEST = "eval/success_once,time/sps,eval/return,rollout/ep_rew_mean,charts/episodic_return,train/return"
# Points per write transaction of the fill: big enough that commits cost nothing, small enough for the WAL.
FILL_TRANSACTION = 2_000_000


# -- what a store holds -----------------------------------------------------------------------------------


@dataclass
class SeriesPlan:
    """One generated series: `n` points at steps 0, spacing, 2 spacing, ..."""

    key: str
    n: int
    spacing: int


@dataclass
class RunPlan:
    """One generated run and its series."""

    name: str
    group: str
    algo: str
    seed: int
    series: list[SeriesPlan] = field(default_factory=list)


@dataclass
class StorePlan:
    """The runs to generate, with the roles the measurements give some of them."""

    runs: list[RunPlan]
    big: int | None  # index into runs of the run with the long series, if any
    mid: int  # index of the run with the 1/10-as-long series
    compared: list[int]  # indexes of the runs Compare reads, COMPARE_RUNS per repeat

    @property
    def points(self) -> int:
        return sum(s.n for r in self.runs for s in r.series)


def full_plan(points: int, runs: int, compare_sets: int) -> StorePlan:
    """The grown store: a P/10 series, a P/100 series, and the rest spread over five series per run."""
    big, mid = points // 10, points // 100
    rest = runs - 2
    per_series = max(ROLLUP_MIN_POINTS, (points - big - mid) // (rest * len(RUN_KEYS)))
    plans = [
        RunPlan("long-series", "growth-long", "sac", 0, [SeriesPlan(COMPARED, big, 1)]),
        RunPlan("mid-series", "growth-long", "sac", 1, [SeriesPlan(COMPARED, mid, 1)]),
    ]
    for i in range(rest):
        plans.append(
            RunPlan(
                f"run-{i}",
                f"growth-{i % 20}",
                "sac" if i % 2 else "ppo",
                i,
                [SeriesPlan(key, per_series, 4) for key in RUN_KEYS],
            )
        )
    compared = list(range(2, 2 + min(rest, COMPARE_RUNS * compare_sets)))
    return StorePlan(plans, big=0, mid=1, compared=compared)


def baseline_plan(full: StorePlan) -> StorePlan:
    """What the reads of the full store need, alone: its P/100 series and the compared runs' one series."""
    mid = full.runs[full.mid]
    plans = [RunPlan(mid.name, mid.group, mid.algo, mid.seed, list(mid.series))]
    for i in full.compared:
        run = full.runs[i]
        plans.append(
            RunPlan(run.name, run.group, run.algo, run.seed, [s for s in run.series if s.key == COMPARED])
        )
    return StorePlan(plans, big=None, mid=0, compared=list(range(1, len(plans))))


# -- the generator: points, rollups and summaries in SQL ----------------------------------------------------


class Generator:
    """Writes a StorePlan straight into a migrated store, on SQLite (sqlite3) or PostgreSQL (psycopg)."""

    def __init__(self, database_url: str) -> None:
        self.postgres = database_url.startswith("postgresql")
        if self.postgres:
            import psycopg
            from sqlalchemy.engine import make_url

            url = make_url(database_url).set(drivername="postgresql")
            self.conn: Any = psycopg.connect(url.render_as_string(hide_password=False))
            # The fill's GROUP BYs are costed high enough for JIT, whose compiling costs more than it saves.
            self.conn.execute("SET jit = off")
            self.conn.execute("SET synchronous_commit = off")
            self.conn.commit()
        else:
            path = database_url.removeprefix("sqlite:///")
            self.conn = sqlite3.connect(path, isolation_level=None)
            # Generated test data: a crash mid-fill loses the store, which is rebuilt anyway.
            self.conn.execute("PRAGMA journal_mode = WAL")
            self.conn.execute("PRAGMA synchronous = OFF")
            self.conn.execute("PRAGMA cache_size = -262144")
            self.conn.execute("PRAGMA temp_store = MEMORY")

    def close(self) -> None:
        self.conn.close()

    def q(self, text: str) -> str:
        """`?` placeholders in this driver's style."""
        return text.replace("?", "%s") if self.postgres else text

    @contextmanager
    def transaction(self) -> Iterator[Any]:
        cursor = self.conn.cursor()
        if not self.postgres:
            cursor.execute("BEGIN")
        try:
            yield cursor
        except BaseException:
            self.conn.rollback() if self.postgres else cursor.execute("ROLLBACK")
            raise
        else:
            self.conn.commit() if self.postgres else cursor.execute("COMMIT")
        finally:
            cursor.close()

    def scalar(self, text: str) -> Any:
        cursor = self.conn.cursor()
        cursor.execute(text)
        value = cursor.fetchone()[0]
        cursor.close()
        if self.postgres:
            self.conn.commit()
        return value

    def numbers(self, n: int) -> str:
        """A FROM clause of the integers 0 .. n-1 as column i."""
        if self.postgres:
            return f"generate_series(CAST(0 AS bigint), CAST({n - 1} AS bigint)) AS s(i)"
        return f"(WITH RECURSIVE s(i) AS (SELECT 0 UNION ALL SELECT i + 1 FROM s WHERE i < {n - 1}) SELECT i FROM s)"

    @staticmethod
    def value_sql(key_id: int) -> str:
        """A series' value at `step` (a rising curve with noise, a spike now and then, a rare NaN as NULL)."""
        return (
            f"CASE WHEN (step * 13 + {key_id}) % 100003 = 0 THEN NULL "
            f"WHEN (step * 31 + {key_id}) % 50021 = 0 THEN 50.0 "
            f"ELSE (step % 100003) * 0.00001 + ((step * 7919 + {key_id} * 104729) % 1009) * 0.001 END"
        )

    @staticmethod
    def wall_sql(key_id: int) -> str:
        return f"1700000000.0 + {key_id} * 0.001 + step * 0.01"

    def write(
        self, plan: StorePlan, *, log: Callable[[str], None] = print
    ) -> tuple[list[int], list[list[int]]]:
        """Generate every run of the plan; returns the run ids and each run's series ids, in plan order."""
        run_base = int(self.scalar("SELECT coalesce(max(id), 0) FROM runs"))
        key_base = int(self.scalar("SELECT coalesce(max(id), 0) FROM metric_keys"))
        run_ids = [run_base + 1 + i for i in range(len(plan.runs))]
        key_ids: list[list[int]] = []
        next_key = key_base + 1
        for run in plan.runs:
            key_ids.append(list(range(next_key, next_key + len(run.series))))
            next_key += len(run.series)
        self._runs(plan, run_ids, key_ids)
        started, done, pending = time.perf_counter(), 0, 0
        cursor_ctx = self.transaction()
        cursor = cursor_ctx.__enter__()
        try:
            for run, keys in zip(plan.runs, key_ids, strict=True):
                for series, key_id in zip(run.series, keys, strict=True):
                    self._series(cursor, key_id, series)
                    done += series.n
                    pending += series.n
                    if pending >= FILL_TRANSACTION:
                        cursor_ctx.__exit__(None, None, None)
                        cursor_ctx = self.transaction()
                        cursor = cursor_ctx.__enter__()
                        pending = 0
                        elapsed = time.perf_counter() - started
                        log(f"    {done:>13,} / {plan.points:,} points, {done / elapsed:,.0f} points/s")
        except BaseException as exc:
            cursor_ctx.__exit__(type(exc), exc, exc.__traceback__)
            raise
        cursor_ctx.__exit__(None, None, None)
        if self.postgres:
            with self.transaction() as cursor:
                for table in ("runs", "metric_keys"):
                    cursor.execute(
                        f"SELECT setval(pg_get_serial_sequence('{table}', 'id'), max(id)) FROM {table}"
                    )
                cursor.execute("ANALYZE")
        else:
            self.conn.execute("ANALYZE")
        return run_ids, key_ids

    def _runs(self, plan: StorePlan, run_ids: list[int], key_ids: list[list[int]]) -> None:
        """The runs rows (finished, an hour apart) and their empty metric_keys rows."""
        base = 1_700_000_000
        rows = []
        for run_id, run in zip(run_ids, plan.runs, strict=True):
            created = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(base + run_id * 3600))
            finished = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(base + run_id * 3600 + 1800))
            config = {"algo": run.algo, "env": {"id": "Pendulum-v1", "num_envs": 8}, "seed": run.seed}
            last = max((s.n - 1) * s.spacing for s in run.series)
            rows.append(
                (
                    run_id,
                    "growth",
                    run.name,
                    run.group,
                    "[]",
                    json.dumps(config),
                    run.algo,
                    "Pendulum-v1",
                    run.seed,
                    "succeeded",
                    "sdk",
                    last + 1,
                    last,
                    "{}",
                    created,
                    created,
                    finished,
                    finished,
                )
            )
        with self.transaction() as cursor:
            cursor.executemany(
                self.q(
                    'INSERT INTO runs (id, project, name, "group", tags, config, algo, env_id, seed, status, '
                    "source, total_timesteps, last_step, summary, created_at, started_at, finished_at, "
                    "last_seen_at) VALUES (" + ", ".join("?" * 18) + ")"
                ),
                rows,
            )
            cursor.executemany(
                self.q("INSERT INTO metric_keys (id, run_id, key, count, nan_count) VALUES (?, ?, ?, 0, 0)"),
                [
                    (key_id, run_id, s.key)
                    for run_id, run, keys in zip(run_ids, plan.runs, key_ids, strict=True)
                    for s, key_id in zip(run.series, keys, strict=True)
                ],
            )

    def _series(self, cursor: Any, key_id: int, series: SeriesPlan) -> None:
        """One series: its points, every rollup level, then its summary row."""
        cursor.execute(
            "INSERT INTO metric_points (key_id, step, wall_time, value) "
            f"SELECT {key_id}, step, {self.wall_sql(key_id)}, {self.value_sql(key_id)} "
            f"FROM (SELECT i * {series.spacing} AS step FROM {self.numbers(series.n)}) AS g"
        )
        if series.n < ROLLUP_MIN_POINTS:
            raise ValueError(f"a generated series needs at least {ROLLUP_MIN_POINTS} points (rollups)")
        # The geometry ingest would pick: it sizes chunks from the series' first stored points.
        shift = choose_chunk_shift(np.arange(ROLLUP_MIN_POINTS, dtype=np.int64) * series.spacing)
        columns = (
            "key_id, level, chunk, n, nan_n, step_hi, vmin, vmax, last_value, last_wall, wall_lo, wall_hi"
        )
        # Level 0 groups the points by step >> shift; its last point is the row at the chunk's highest step.
        cursor.execute(
            f"INSERT INTO metric_rollups ({columns}) "
            "SELECT g.key_id, 0, g.chunk, g.n, g.nan_n, g.step_hi, g.vmin, g.vmax, p.value, p.wall_time, "
            "g.wall_lo, g.wall_hi FROM (SELECT key_id, step >> "
            f"{shift} AS chunk, count(*) AS n, count(*) - count(value) AS nan_n, max(step) AS step_hi, "
            "min(value) AS vmin, max(value) AS vmax, min(wall_time) AS wall_lo, max(wall_time) AS wall_hi "
            f"FROM metric_points WHERE key_id = {key_id} GROUP BY key_id, step >> {shift}) AS g "
            "JOIN metric_points p ON p.key_id = g.key_id AND p.step = g.step_hi"
        )
        # Each level above groups the one below by chunk >> LEVEL_BITS; its last is its last child's last.
        for level in range(1, ROLLUP_LEVELS):
            cursor.execute(
                f"INSERT INTO metric_rollups ({columns}) "
                f"SELECT g.key_id, {level}, g.chunk, g.n, g.nan_n, g.step_hi, g.vmin, g.vmax, c.last_value, "
                "c.last_wall, g.wall_lo, g.wall_hi FROM (SELECT key_id, chunk >> "
                f"{LEVEL_BITS} AS chunk, sum(n) AS n, sum(nan_n) AS nan_n, max(step_hi) AS step_hi, "
                "min(vmin) AS vmin, max(vmax) AS vmax, max(chunk) AS child, min(wall_lo) AS wall_lo, "
                f"max(wall_hi) AS wall_hi FROM metric_rollups WHERE key_id = {key_id} AND level = {level - 1} "
                f"GROUP BY key_id, chunk >> {LEVEL_BITS}) AS g JOIN metric_rollups c ON c.key_id = g.key_id "
                f"AND c.level = {level - 1} AND c.chunk = g.child"
            )
        # The summary, as ingest's from_top makes it: totals and extremes of the coarsest level.
        top = ROLLUP_LEVELS - 1
        cursor.execute(
            f"SELECT sum(n), sum(nan_n), min(vmin), max(vmax), max(chunk) FROM metric_rollups "
            f"WHERE key_id = {key_id} AND level = {top}"
        )
        count, nan_count, lo, hi, last_chunk = cursor.fetchone()
        cursor.execute(
            f"SELECT step_hi, last_value, last_wall FROM metric_rollups WHERE key_id = {key_id} "
            f"AND level = {top} AND chunk = {last_chunk}"
        )
        last_step, last_value, last_wall = cursor.fetchone()
        cursor.execute(
            self.q(
                "UPDATE metric_keys SET count = ?, nan_count = ?, first_step = 0, last_step = ?, "
                "last_value = ?, last_wall_time = ?, min_value = ?, max_value = ?, chunk_shift = ? WHERE id = ?"
            ),
            (int(count), int(nan_count), last_step, last_value, last_wall, lo, hi, shift, key_id),
        )


# -- the check: generated equals ingested ---------------------------------------------------------------


def check_generator(database_url: str) -> None:
    """Generate a small run, ingest its points into another run through store_batch, compare everything."""
    from server.db import Database
    from server.metrics import series as series_reads
    from server.metrics.batch import Batch
    from server.metrics.points import read_points
    from server.metrics.store import store_batch
    from server.models import MetricKey, Run, utcnow

    plan = StorePlan(
        [RunPlan("generated", "check", "sac", 0, [SeriesPlan("a", 70_000, 1), SeriesPlan("b", 5_000, 4)])],
        big=None,
        mid=0,
        compared=[],
    )
    gen = Generator(database_url)
    try:
        (run_id,), (key_ids,) = gen.write(plan, log=lambda _: None)
    finally:
        gen.close()
    db = Database(database_url)
    try:
        with db.write() as session:
            copy = Run(
                project="growth", name="ingested", status="succeeded", source="sdk", created_at=utcnow()
            )
            session.add(copy)
            session.flush()
            copy_id = copy.id
        with db.read() as session:
            points = {
                s.key: read_points(session.connection(), k, 0, 2**53)
                for s, k in zip(plan.runs[0].series, key_ids, strict=True)
            }
        # Ingest as a client would send them: both series interleaved, in batches of 7,000 points.
        keys = list(points)
        key = np.concatenate([np.full(points[k][0].size, i, dtype=np.int64) for i, k in enumerate(keys)])
        step = np.concatenate([points[k][0] for k in keys])
        value = np.concatenate([points[k][1] for k in keys])
        wall = np.concatenate([points[k][2] for k in keys])
        order = np.lexsort((key, step))
        key, step, value, wall = key[order], step[order], value[order], wall[order]
        for start in range(0, step.size, 7_000):
            part = slice(start, start + 7_000)
            with db.write() as session:
                store_batch(
                    session, run_id=copy_id, batch=Batch(keys, key[part], step[part], value[part], wall[part])
                )
        with db.read() as session:
            conn = session.connection()
            for name in keys:
                a = series_reads.find_key(session, run_id, name)
                b = series_reads.find_key(session, copy_id, name)
                assert a is not None
                assert b is not None
                fields = [c.key for c in MetricKey.__table__.columns if c.key not in ("id", "run_id")]
                mismatch = [f for f in fields if getattr(a, f) != getattr(b, f)]
                if mismatch:
                    raise AssertionError(
                        f"summary of {name!r} differs in {mismatch}: {a.__dict__} vs {b.__dict__}"
                    )
                rollup_sql = (
                    "SELECT level, chunk, n, nan_n, step_hi, vmin, vmax, last_value, last_wall, wall_lo, wall_hi "
                    "FROM metric_rollups WHERE key_id = {} ORDER BY level, chunk"
                )
                ra = conn.exec_driver_sql(rollup_sql.format(a.id)).all()
                rb = conn.exec_driver_sql(rollup_sql.format(b.id)).all()
                if [tuple(r) for r in ra] != [tuple(r) for r in rb]:
                    raise AssertionError(
                        f"rollups of {name!r} differ ({len(ra)} generated rows, {len(rb)} ingested)"
                    )
                for x in ("step", "wall_time"):
                    va = series_reads.series_view(session, run_id=run_id, key=name, x=x, max_points=500)
                    vb = series_reads.series_view(session, run_id=copy_id, key=name, x=x, max_points=500)
                    if json.dumps(va["buckets"]) != json.dumps(vb["buckets"]):
                        raise AssertionError(f"the {x} read of {name!r} differs")
    finally:
        db.dispose()
    print(
        f"  check: a generated run ({sum(s.n for s in plan.runs[0].series):,} points) equals the same points "
        "ingested: summaries, every rollup row, reads on step and wall time"
    )


# -- the measurements -----------------------------------------------------------------------------------


def ingest_bodies(points: int, offset: float) -> list[bytes]:
    """Columnar 10,000-point batches over INGEST_KEYS, steps increasing."""
    out = []
    n_keys = len(INGEST_KEYS)
    for start in range(0, points, INGEST_BATCH):
        idx = np.arange(start, min(points, start + INGEST_BATCH))
        out.append(
            json.dumps(
                {
                    "keys": INGEST_KEYS,
                    "key": (idx % n_keys).tolist(),
                    "step": (idx // n_keys).tolist(),
                    "value": (((idx * 2654435761) % 1000) / 1000.0).tolist(),
                    "wall_time": (1.7e9 + offset + idx * 1e-4).tolist(),
                }
            ).encode()
        )
    return out


class Meter:
    """A client of one server, timing each request by the wall clock and by the server's own CPU time.

    The machine may be shared: the wall clock says what a user waited, the server's CPU seconds what the
    request cost, whatever else was running.
    """

    def __init__(self, client: httpx.Client, pid: int) -> None:
        self.client = client
        self.server = psutil.Process(pid)

    def cpu(self) -> float:
        times = self.server.cpu_times()
        return float(times.user + times.system)

    def get(self, path: str, params: dict[str, Any]) -> tuple[float, float]:
        """(wall ms, server CPU ms) of one GET that must answer 200."""
        cpu, t0 = self.cpu(), time.perf_counter()
        self.client.get(path, params=params).raise_for_status()
        return (time.perf_counter() - t0) * 1000, (self.cpu() - cpu) * 1000


Timings = list[tuple[float, float]]  # (wall, server CPU) per repeat


def ingest_rates(meter: Meter, points: int, repeats: int) -> Timings:
    """(points/s by the wall clock, points per server CPU-second) of each repeat, each into a new run."""
    out = []
    for repeat in range(repeats):
        bodies = ingest_bodies(points, offset=repeat * 1e4)
        run_id = meter.client.post("/api/runs", json={"project": "ingest"}, headers=HEADERS).json()["id"]
        cpu, t0 = meter.cpu(), time.perf_counter()
        for body in bodies:
            meter.client.post(f"/api/runs/{run_id}/metrics", content=body, headers=HEADERS).raise_for_status()
        out.append((points / (time.perf_counter() - t0), points / max(1e-9, meter.cpu() - cpu)))
    return out


def series_reads(meter: Meter, run_id: int, repeats: int) -> Timings:
    params = {"key": COMPARED, "x": "step", "max_points": 1000}
    meter.get(f"/api/runs/{run_id}/metrics", params)  # the first read pages the rows in
    return [meter.get(f"/api/runs/{run_id}/metrics", params) for _ in range(repeats)]


def compares(meter: Meter, run_ids: Sequence[int], repeats: int) -> tuple[Timings, Timings]:
    """Cold (a new set of runs each time, so nothing is cached) and warm (the first set again) Compares."""
    sets = [run_ids[i : i + COMPARE_RUNS] for i in range(0, len(run_ids) - COMPARE_RUNS + 1, COMPARE_RUNS)]
    params = {"metric": COMPARED, "x": "step"}
    cold = [meter.get("/api/compare", {**params, "run_ids": ",".join(map(str, s))}) for s in sets[:repeats]]
    warm = [
        meter.get("/api/compare", {**params, "run_ids": ",".join(map(str, sets[0]))}) for _ in range(repeats)
    ]
    return cold, warm


def runs_pages(meter: Meter, limit: int, repeats: int) -> Timings:
    params = {"limit": str(limit), "config": "", "latest": PAGE_LATEST, "offset": "0"}
    meter.get("/api/runs", params)
    return [meter.get("/api/runs", params) for _ in range(repeats)]


@dataclass
class Figures:
    """One store's measurements, every repeat kept: ms (points/s for ingest), by wall clock and server CPU."""

    points: int
    timings: dict[str, Timings]


def measure_store(
    label: str,
    database_url: str,
    data_dir: Path,
    plan: StorePlan,
    *,
    ingest_first: bool,
    args: argparse.Namespace,
) -> Figures:
    """Fill (or, for the baseline, ingest then fill) one store and measure it through a real server."""
    env = {"CANARY_DATABASE_URL": database_url}
    timings: dict[str, Timings] = {}

    def serve() -> tuple[Any, str]:
        log = data_dir.parent / f"{label.replace(' ', '-')}-server.log"
        try:
            return start_server(data_dir, token=TOKEN, env=env, log=log)
        except RuntimeError:
            print(log.read_text(errors="replace")[-3000:], file=sys.stderr)
            raise

    if ingest_first:
        process, url = serve()
        try:
            with httpx.Client(base_url=url, timeout=600) as client:
                timings["ingest"] = ingest_rates(Meter(client, process.pid), args.ingest_points, args.repeats)
        finally:
            stop(process)
    t0 = time.perf_counter()
    print(f"  {label}: generating {plan.points:,} points over {len(plan.runs):,} runs", flush=True)
    gen = Generator(database_url)
    try:
        run_ids, _keys = gen.write(plan)
    finally:
        gen.close()
    print(f"  {label}: generated in {time.perf_counter() - t0:,.0f} s", flush=True)
    process, url = serve()
    try:
        with httpx.Client(base_url=url, timeout=600) as client:
            meter = Meter(client, process.pid)
            print(f"  {label}: load average before timing {load()}", flush=True)
            if not ingest_first:
                timings["ingest"] = ingest_rates(meter, args.ingest_points, args.repeats)
            timings["mid_read"] = series_reads(meter, run_ids[plan.mid], args.repeats)
            if plan.big is not None:
                timings["big_read"] = series_reads(meter, run_ids[plan.big], args.repeats)
            cold, warm = compares(meter, [run_ids[i] for i in plan.compared], args.repeats)
            timings["compare_cold"], timings["compare_warm"] = cold, warm
            timings["runs_1000"] = runs_pages(meter, 1000, args.repeats)
            timings["runs_100"] = runs_pages(meter, 100, args.repeats)
            print(f"  {label}: load average after timing {load()}", flush=True)
            if args.thin and plan.big is not None:
                thin_and_read_again(meter, label, run_ids[plan.mid], run_ids[plan.big], args.repeats)
    finally:
        stop(process)
    return Figures(plan.points, timings)


def thin_and_read_again(meter: Meter, label: str, mid: int, big: int, repeats: int) -> None:
    """Thin every run (POST /api/retention, age 0: all are finished) and read the long series again."""
    cpu, t0 = meter.cpu(), time.perf_counter()
    answer = meter.client.post("/api/retention", json={"older_than_days": 0}, headers=HEADERS)
    answer.raise_for_status()
    report = answer.json()
    wall, used = time.perf_counter() - t0, meter.cpu() - cpu
    kept = report["points_after"] / max(1, report["points_before"])
    print(
        f"  {label}: retention thinned {report['runs']:,} runs, {report['points_before']:,} points to "
        f"{report['points_after']:,} ({kept:.0%}) in {wall:,.0f} s ({used:,.0f} s server CPU, "
        f"{report['points_before'] / max(used, 1e-9):,.0f} points per CPU-second)",
        flush=True,
    )
    for name, run_id in (("short", mid), ("long", big)):
        reads = series_reads(meter, run_id, repeats)
        print(
            f"  {label}: after thinning, the {name} series read as 1,000 buckets: median "
            f"{med(reads, 0):,.1f} ms wall, {med(reads, 1):,.1f} ms server CPU",
            flush=True,
        )


def load() -> str:
    return "{:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def med(timings: Timings | None, which: int) -> float | None:
    """The median wall figure (which=0), or the mean server-CPU one (which=1): CPU time is counted in clock
    ticks of 10 ms, so a single request's is coarse, and their mean over the repeats is not."""
    if not timings:
        return None
    if which == 0:
        return statistics.median(t[0] for t in timings)
    return statistics.fmean(t[1] for t in timings)


def report(backend: str, base: Figures, full: Figures, mid_n: int, big_n: int) -> None:
    """The two stores side by side, by wall clock and by server CPU, each figure beside its goal."""

    def cell(value: float | None) -> str:
        return f"{value:>10,.1f}" if value is not None else f"{'-':>10}"

    def ratio(a: float | None, b: float | None) -> str:
        return f"{a / b:.2f}x" if a is not None and b else "-"

    def row(what: str, key: str, unit: str, goal: str) -> None:
        a, b = base.timings.get(key), full.timings.get(key)
        cells = " ".join(cell(med(t, i)) for i in (0, 1) for t in (a, b))
        print(f"  {backend:<8} {what:<40} {cells}  {unit:<9} {goal}")

    print(f"  {'':<8} {'wall: median; server CPU: mean':<40} {'wall:':>10} {'':>10} {'server CPU:':>10}")
    print(f"  {'backend':<8} {'':<40} {'baseline':>10} {'full':>10} {'baseline':>10} {'full':>10}")
    print(f"  {'':<8} {'store points':<40} {base.points:>10,} {full.points:>10,}")
    b_in, f_in = base.timings["ingest"], full.timings["ingest"]
    row(
        "ingest, 10,000-point batches",
        "ingest",
        "points/s",
        f"full/empty {ratio(med(f_in, 0), med(b_in, 0))} wall, {ratio(med(f_in, 1), med(b_in, 1))} CPU "
        "(goal >= 0.8x)",
    )
    row(f"read {mid_n:,}-point series, 1,000 buckets", "mid_read", "ms", "")
    big, mid = full.timings.get("big_read"), full.timings["mid_read"]
    if big:
        row(
            f"read {big_n:,}-point series, 1,000 buckets",
            "big_read",
            "ms",
            f"long/short {ratio(med(big, 0), med(mid, 0))} wall, {ratio(med(big, 1), med(mid, 1))} CPU "
            "(goal <= 1.5x)",
        )
    row(f"Compare {COMPARE_RUNS} runs, cold", "compare_cold", "ms", "goal <= 300 ms")
    row(f"Compare {COMPARE_RUNS} runs, warm", "compare_warm", "ms", "")
    row("GET /api/runs, the page's 1,000 rows", "runs_1000", "ms", "goal <= 100 ms")
    row("GET /api/runs, first 100 rows", "runs_100", "ms", "")
    for name, figs in (("baseline", base), ("full", full)):
        print(
            f"  {backend:<8} {name} repeats (wall, server CPU): "
            + json.dumps({k: [[round(w, 1), round(c, 1)] for w, c in t] for k, t in figs.timings.items()})
        )


# -- stores on each backend -----------------------------------------------------------------------------


@contextmanager
def sqlite_store(root: Path, name: str, keep: bool) -> Iterator[tuple[str, Path]]:
    data = root / name
    data.mkdir()
    url = f"sqlite:///{data / 'canary.db'}"
    run_migrations(url)
    try:
        yield url, data
    finally:
        size = sum(p.stat().st_size for p in data.glob("canary.db*"))
        print(
            f"  sqlite {name} store: {size / 2**30:.2f} GiB on disk" + (f" (kept at {data})" if keep else "")
        )
        if not keep:
            shutil.rmtree(data, ignore_errors=True)


@contextmanager
def postgres_store(root: Path, admin: str, name: str) -> Iterator[tuple[str, Path]]:
    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url
    from sqlalchemy.pool import NullPool

    db_name = f"canary_growth_{name}_{uuid.uuid4().hex[:6]}"
    engine = create_engine(admin, isolation_level="AUTOCOMMIT", poolclass=NullPool)
    with engine.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{db_name}"'))
    url = make_url(admin).set(database=db_name).render_as_string(hide_password=False)
    data = root / name
    data.mkdir()
    try:
        run_migrations(url)
        yield url, data
    finally:
        with engine.connect() as conn:
            size = conn.execute(text(f"SELECT pg_database_size('{db_name}')")).scalar_one()
            print(f"  postgres {name} store: {size / 2**30:.2f} GiB on disk")
            conn.execute(text(f'DROP DATABASE IF EXISTS "{db_name}" WITH (FORCE)'))
        engine.dispose()
        shutil.rmtree(data, ignore_errors=True)


def run_backend(backend: str, args: argparse.Namespace, admin: str | None) -> None:
    full = full_plan(args.points, args.runs, args.repeats)
    base = baseline_plan(full)
    root = Path(tempfile.mkdtemp(prefix="canary-growth-", dir=args.tmp))
    try:

        def store(name: str) -> Any:
            if backend == "sqlite":
                return sqlite_store(root, name, args.keep)
            assert admin is not None
            return postgres_store(root, admin, name)

        with store("check") as (url, _data):
            check_generator(url)
        with store("baseline") as (url, data):
            base_figs = measure_store(f"{backend} baseline", url, data, base, ingest_first=True, args=args)
        with store("full") as (url, data):
            full_figs = measure_store(f"{backend} full", url, data, full, ingest_first=False, args=args)
        report(backend, base_figs, full_figs, full.runs[full.mid].series[0].n, full.runs[0].series[0].n)
    finally:
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--points", type=int, default=100_000_000, help="points in the full store")
    parser.add_argument("--runs", type=int, default=1_000, help="runs in the full store")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--ingest-points", type=int, default=200_000, help="points per ingest measurement")
    parser.add_argument("--backend", choices=("sqlite", "postgres", "both"), default="sqlite")
    parser.add_argument("--tmp", default=None, help="where the stores go (default: the system temp dir)")
    parser.add_argument("--keep", action="store_true", help="leave the SQLite stores on disk")
    parser.add_argument(
        "--thin", action="store_true", help="at the end, thin the full store (retention) and read again"
    )
    parser.add_argument("--check", action="store_true", help="only check generated == ingested, then stop")
    args = parser.parse_args()
    admin = os.environ.get("CANARY_BENCH_POSTGRES_URL") or os.environ.get("CANARY_TEST_POSTGRES_URL")
    backends = ["sqlite", "postgres"] if args.backend == "both" else [args.backend]
    print(
        f"{os.cpu_count()} CPUs, load average {load()}; full store {args.points:,} points over {args.runs:,} runs"
    )
    for backend in backends:
        if backend == "postgres" and not admin:
            print("postgres skipped: set CANARY_BENCH_POSTGRES_URL (or run under scripts/test-postgres.sh)")
            continue
        if args.check:
            root = Path(tempfile.mkdtemp(prefix="canary-growth-", dir=args.tmp))
            try:
                with (
                    sqlite_store(root, "check", False)
                    if backend == "sqlite"
                    else postgres_store(root, admin or "", "check")
                ) as (url, _):
                    check_generator(url)
            finally:
                shutil.rmtree(root, ignore_errors=True)
            continue
        run_backend(backend, args, admin)


if __name__ == "__main__":
    main()
