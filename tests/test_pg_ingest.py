"""Set-based ingest (binary COPY, rollups merged by the upsert itself) stores what it always did, on both backends.

Each sequence of batches is checked against an oracle computed in numpy from the points alone: the last
write of every (series, step), the summary row, and every rollup row rebuilt from scratch. The PostgreSQL
half runs under scripts/test-postgres.sh and skips without it.
"""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np
import pytest
import sqlalchemy as sa
from alembic import command

from server.db import Database, alembic_config
from server.metrics.batch import MAX_STEP, Batch
from server.metrics.dialect import copy_binary
from server.metrics.points import read_points
from server.metrics.rollups import ROLLUP_LEVELS, level_shift
from server.metrics.store import store_batch
from server.models import Run

pytestmark = pytest.mark.backends

Points = dict[tuple[str, int], tuple[float, float]]  # (key, step) -> (value, wall time)


def make_run(db: Database) -> int:
    """A run row to log into."""
    with db.write() as session:
        run = Run(project="pg-ingest")
        session.add(run)
        session.flush()
        return run.id


def send(db: Database, run_id: int, points: list[tuple[str, int, float, float]], sent: Points) -> None:
    """Store one batch of (key, step, value, wall) points and record what the last write of each leaves."""
    keys = sorted({p[0] for p in points})
    batch = Batch(
        keys=keys,
        key=np.array([keys.index(p[0]) for p in points], dtype=np.int64),
        step=np.array([p[1] for p in points], dtype=np.int64),
        value=np.array([p[2] for p in points], dtype=np.float64),
        wall_time=np.array([p[3] for p in points], dtype=np.float64),
    )
    with db.write() as session:
        store_batch(session, run_id=run_id, batch=batch)
    for key, step, value, wall in points:
        sent[(key, step)] = (value, wall)


def series_ids(db: Database, run_id: int) -> dict[str, dict[str, Any]]:
    """The run's metric_keys rows by name."""
    with db.read() as session:
        rows = session.execute(
            sa.text(
                "SELECT id, key, count, nan_count, first_step, last_step, last_value, last_wall_time, "
                "min_value, max_value, chunk_shift FROM metric_keys WHERE run_id = :run"
            ),
            {"run": run_id},
        ).mappings()
        return {row["key"]: dict(row) for row in rows}


def expected_rollups(steps: np.ndarray, values: np.ndarray, walls: np.ndarray, shift: int) -> dict[Any, Any]:
    """Every rollup row a series of these points must have, (level, chunk) -> summary, from the points alone."""
    out: dict[Any, Any] = {}
    for level in range(ROLLUP_LEVELS):
        chunk = steps >> level_shift(shift, level)
        for c in np.unique(chunk).tolist():
            m = chunk == c
            v, w = values[m], walls[m]
            finite = v[~np.isnan(v)]
            out[(level, c)] = (
                int(m.sum()),
                int(np.isnan(v).sum()),
                int(steps[m][-1]),
                float(finite.min()) if finite.size else None,
                float(finite.max()) if finite.size else None,
                None if math.isnan(v[-1]) else float(v[-1]),
                float(w[-1]),
                float(w.min()),
                float(w.max()),
            )
    return out


def check_store(db: Database, run_id: int, sent: Points) -> None:
    """Points, summaries and rollups of the run are exactly what its last writes imply."""
    rows = series_ids(db, run_id)
    assert sorted(rows) == sorted({key for key, _ in sent})
    for name, row in rows.items():
        mine = sorted((step, *vw) for (key, step), vw in sent.items() if key == name)
        steps = np.array([m[0] for m in mine], dtype=np.int64)
        values = np.array([m[1] for m in mine], dtype=np.float64)
        walls = np.array([m[2] for m in mine], dtype=np.float64)
        with db.read() as session:
            got_steps, got_values, got_walls = read_points(session.connection(), row["id"], 0, MAX_STEP)
        assert got_steps.tolist() == steps.tolist(), name
        np.testing.assert_array_equal(got_values, values)
        np.testing.assert_array_equal(got_walls, walls)
        finite = values[~np.isnan(values)]
        assert (row["count"], row["nan_count"]) == (steps.size, int(np.isnan(values).sum())), name
        assert (row["first_step"], row["last_step"]) == (steps[0], steps[-1]), name
        assert row["last_value"] == (None if math.isnan(values[-1]) else values[-1]), name
        assert row["last_wall_time"] == walls[-1], name
        assert row["min_value"] == (float(finite.min()) if finite.size else None), name
        assert row["max_value"] == (float(finite.max()) if finite.size else None), name
        with db.read() as session:
            stored = session.execute(
                sa.text(
                    "SELECT level, chunk, n, nan_n, step_hi, vmin, vmax, last_value, last_wall, wall_lo, "
                    "wall_hi FROM metric_rollups WHERE key_id = :id"
                ),
                {"id": row["id"]},
            ).all()
        got = {(r[0], r[1]): tuple(r[2:]) for r in stored}
        if row["chunk_shift"] is None:
            assert got == {}, name
        else:
            assert got == expected_rollups(steps, values, walls, row["chunk_shift"]), name


def test_appends_that_split_chunks_and_nan_stretches_give_the_rollups_built_from_scratch(
    db: Database,
) -> None:
    """fold_in merges a batch's first chunk of each level into the stored one in SQL: counts add, extremes
    skip NaN on either side (a stored all-NaN chunk, then finite points; finite, then all NaN), last wins."""
    run_id = make_run(db)
    sent: Points = {}
    rng = np.random.default_rng(3)
    step = {"a": 0, "b": 0, "c": 0}
    for size in (70, 13, 1, 250, 5, 997, 64, 3):
        points = []
        for key in step:
            for _ in range(size):
                step[key] += int(rng.integers(1, 4))
                value = float(rng.standard_normal())
                if key == "b" and size in (13, 5):  # whole batches of NaN, landing inside stored chunks
                    value = math.nan
                if key == "c" and rng.random() < 0.2:
                    value = math.nan
                points.append((key, step[key], value, 1.7e9 + float(rng.random()) * 1e3))
        rng.shuffle(points)  # the store sorts; wall times are not monotonic either
        send(db, run_id, points, sent)
        check_store(db, run_id, sent)


def test_a_batch_mixing_new_steps_and_overwrites_stores_each_point_once(db: Database) -> None:
    """Points past a series' end go straight in (COPY on PostgreSQL) and the rest are upserted, in one batch;
    an overwrite that lowers a chunk's maximum, a filled-in gap and a repeated step inside the batch all
    leave what the last write says."""
    run_id = make_run(db)
    sent: Points = {}
    send(db, run_id, [(k, s, float(s % 17), 1e9 + s) for k in ("x", "y") for s in range(0, 400, 2)], sent)
    mixed = [
        ("x", 100, 99.0, 5.0),  # overwrite
        ("x", 16, -3.0, 6.0),  # overwrite the maximum of its chunk with something lower
        ("x", 101, math.nan, 7.0),  # fill in a gap
        ("x", 500, 1.0, 8.0),  # past the end
        ("x", 502, 2.0, 9.0),
        ("y", 600, 4.0, 10.0),  # y only appends
        ("y", 601, 5.0, 11.0),
        ("x", 500, 3.0, 12.0),  # the same step again: the later write wins
    ]
    send(db, run_id, mixed, sent)
    check_store(db, run_id, sent)
    send(db, run_id, [("x", s, -float(s), 2e9) for s in range(0, 600, 3)], sent)
    check_store(db, run_id, sent)


def test_the_same_batches_store_the_same_rows_on_a_second_run(db: Database) -> None:
    """A retry of every batch (a replayed spool) changes nothing: same points, summaries and rollups."""
    run_id = make_run(db)
    sent: Points = {}
    batches = [[("k", s, float(s) * 0.5, 1e9 + s) for s in range(lo, lo + 300)] for lo in (0, 300, 600)]
    for points in batches:
        send(db, run_id, points, sent)
    before = series_ids(db, run_id)
    for points in batches:
        send(db, run_id, points, sent)
    assert series_ids(db, run_id) == before
    check_store(db, run_id, sent)


def test_deleting_a_run_deletes_its_points_and_rollups(db: Database) -> None:
    """The cascade from a run to its series' points and rollups (a trigger on PostgreSQL, foreign keys on SQLite)."""
    keep, drop = make_run(db), make_run(db)
    for run_id in (keep, drop):
        send(db, run_id, [("k", s, 1.0, 1e9) for s in range(200)], {})
    with db.write() as session:
        session.execute(sa.text("DELETE FROM runs WHERE id = :id"), {"id": drop})
    with db.read() as session:
        left = session.execute(
            sa.text(
                "SELECT k.run_id, count(*) FROM metric_points p JOIN metric_keys k ON k.id = p.key_id "
                "GROUP BY k.run_id"
            )
        ).all()
        points = session.execute(sa.text("SELECT count(*) FROM metric_points")).scalar_one()
        rollups = session.execute(
            sa.text(
                "SELECT count(*) FROM metric_rollups r WHERE r.key_id NOT IN (SELECT id FROM metric_keys)"
            )
        ).scalar_one()
    assert [tuple(r) for r in left] == [(keep, 200)]
    assert points == 200
    assert rollups == 0


def test_binary_copy_writes_every_null_pattern_and_extreme_value(db: Database, backend: str) -> None:
    """copy_binary: NaN in any float column becomes NULL, rows of mixed NULL patterns all arrive, and integer
    and float extremes (steps up to 2**53, -0.0, infinities) survive the big-endian encoding."""
    if backend != "postgres":
        pytest.skip("binary COPY is PostgreSQL's")
    ints = np.array([0, 1, -1, 2**31 - 1, -(2**31), 7], dtype=np.int64)
    big = np.array([0, MAX_STEP, -1, 2**62, 5, 6], dtype=np.int64)
    small = np.array([0, 1, -1, 32767, -32768, 3], dtype=np.int64)
    a = np.array([math.nan, 1.5, -0.0, math.inf, math.nan, 2.0])
    b = np.array([1.0, math.nan, -math.inf, math.nan, math.nan, 5e-324])
    with db.write() as session:
        cursor = session.connection().connection.dbapi_connection.cursor()  # type: ignore[union-attr]
        cursor.execute("CREATE TEMP TABLE copied (i integer, s smallint, g bigint, a float8, b float8)")
        data = copy_binary([(ints, "int4"), (small, "int2"), (big, "int8"), (a, "float8"), (b, "float8")])
        with cursor.copy("COPY copied (i, s, g, a, b) FROM STDIN (FORMAT BINARY)") as copy:
            copy.write(data)
        cursor.execute("SELECT i, s, g, a, b FROM copied ORDER BY i")
        got = cursor.fetchall()
        cursor.close()

    def cell(x: float) -> float | None:
        return None if math.isnan(x) else x

    want = sorted(
        zip(
            ints.tolist(),
            small.tolist(),
            big.tolist(),
            map(cell, a.tolist()),
            map(cell, b.tolist()),
            strict=True,
        )
    )
    assert [tuple(r) for r in got] == want
    assert math.copysign(1.0, next(r[3] for r in got if r[0] == -1)) == -1.0  # -0.0 kept its sign


def test_migration_replaces_the_point_foreign_keys_and_downgrades_keeping_rows(
    db: Database, db_url: str, backend: str
) -> None:
    """On PostgreSQL 0010 drops the per-row foreign keys of points and rollups (the cascade moves to a
    trigger); downgrading restores them with the rows kept, and upgrading again drops them again."""
    if backend != "postgres":
        pytest.skip("the migration changes PostgreSQL only")
    run_id = make_run(db)
    send(db, run_id, [("k", s, 1.0, 1e9) for s in range(100)], {})
    db.dispose()

    def foreign_keys() -> dict[str, list[str]]:
        engine = sa.create_engine(db_url)
        try:
            inspector = sa.inspect(engine)
            return {
                t: [fk["referred_table"] for fk in inspector.get_foreign_keys(t)]
                for t in ("metric_points", "metric_rollups")
            }
        finally:
            engine.dispose()

    assert foreign_keys() == {"metric_points": [], "metric_rollups": []}
    cfg = alembic_config(db_url)
    command.downgrade(cfg, "0009_metric_retention")
    assert foreign_keys() == {"metric_points": ["metric_keys"], "metric_rollups": ["metric_keys"]}
    command.upgrade(cfg, "head")
    assert foreign_keys() == {"metric_points": [], "metric_rollups": []}
    again = Database(db_url)
    try:
        with again.read() as session:
            assert session.execute(sa.text("SELECT count(*) FROM metric_points")).scalar_one() == 100
    finally:
        again.dispose()


def test_two_servers_storing_one_run_at_once_take_turns_on_the_runs_row(db_url: str, backend: str) -> None:
    """Points past a series' end are copied in without an upsert, which is safe only because a second
    transaction storing a batch for the same run (another server process) waits on the run's row lock and
    then reads the series as the first left it: its overlapping batch overwrites, it does not collide."""
    if backend != "postgres":
        pytest.skip("on SQLite one write transaction runs at a time anyway")
    first, second = Database(db_url), Database(db_url)
    try:
        run_id = make_run(first)
        sent: Points = {}
        holding, release = threading.Event(), threading.Event()
        errors: list[BaseException] = []

        def hold(_session: Any, _run_id: int, _points: Any) -> None:
            holding.set()
            release.wait(30)

        def store(db: Database, points: list[tuple[str, int, float, float]], hooks: list[Any]) -> None:
            try:
                keys = ["k"]
                batch = Batch(
                    keys=keys,
                    key=np.zeros(len(points), dtype=np.int64),
                    step=np.array([p[1] for p in points], dtype=np.int64),
                    value=np.array([p[2] for p in points], dtype=np.float64),
                    wall_time=np.array([p[3] for p in points], dtype=np.float64),
                )
                with db.write() as session:
                    store_batch(session, run_id=run_id, batch=batch, after_store=hooks)
            except BaseException as exc:
                errors.append(exc)

        early = [("k", s, 1.0, 1e9 + s) for s in range(1000)]
        late = [("k", s, 2.0, 2e9 + s) for s in range(500, 1500)]
        a = threading.Thread(target=store, args=(first, early, [hold]))
        a.start()
        assert holding.wait(30)
        b = threading.Thread(target=store, args=(second, late, []))
        b.start()
        # Let the first commit only once the second is waiting for the run's row.
        with first.read() as session:
            for _ in range(600):
                waiting = session.execute(
                    sa.text(
                        "SELECT count(*) FROM pg_stat_activity WHERE datname = current_database() "
                        "AND wait_event_type = 'Lock'"
                    )
                ).scalar_one()
                if waiting:
                    break
                session.rollback()
                threading.Event().wait(0.05)
        assert waiting == 1
        release.set()
        a.join(30)
        b.join(30)
        assert errors == []
        for key, step, value, wall in early + late:
            sent[(key, step)] = (value, wall)
        check_store(first, run_id, sent)
    finally:
        first.dispose()
        second.dispose()
