"""Metric retention: old finished runs' points thinned to their chunks' extremes and last points, reads unchanged."""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
import pytest

from server.db import Database
from server.errors import InvalidInputError
from server.metrics import series, thinning
from server.metrics.batch import MAX_STEP, validate_batch
from server.metrics.points import read_points
from server.metrics.store import store_batch
from server.models import MetricKey, Run
from server.services import retention

pytestmark = pytest.mark.backends

NOW = datetime(2026, 3, 1, 12, 0, tzinfo=UTC)
OLD = NOW - timedelta(days=40)


def make_run(
    db: Database, *, status: str = "succeeded", source: str = "sdk", finished: datetime | None = OLD
) -> int:
    with db.write() as session:
        run = Run(project="retention", status=status, source=source, created_at=OLD, finished_at=finished)
        session.add(run)
        session.flush()
        return run.id


def log(db: Database, run_id: int, key: str, steps: Any, values: Any) -> None:
    steps = [int(s) for s in steps]
    body = {
        "keys": [key],
        "key": [0] * len(steps),
        "step": steps,
        "value": [float(v) for v in values],
        "wall_time": [1.7e9 + s * 0.5 for s in steps],
    }
    with db.write() as session:
        store_batch(session, run_id=run_id, batch=validate_batch(body))


def noisy(n: int, seed: int = 0) -> np.ndarray:
    values = np.random.default_rng(seed).normal(size=n)
    values[::97] = np.nan
    return values


def stored(db: Database, run_id: int, key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    with db.read() as session:
        row = series.find_key(session, run_id, key)
        assert row is not None
        return read_points(session.connection(), row.id, 0, MAX_STEP)


def rollup_rows(db: Database, run_id: int, key: str) -> list[tuple[Any, ...]]:
    with db.read() as session:
        row = series.find_key(session, run_id, key)
        assert row is not None
        return [
            tuple(r)
            for r in session.connection().exec_driver_sql(
                "SELECT level, chunk, n, nan_n, step_hi, vmin, vmax, last_value, last_wall, wall_lo, wall_hi "
                f"FROM metric_rollups WHERE key_id = {row.id} ORDER BY level, chunk"
            )
        ]


def view(db: Database, run_id: int, key: str, **kwargs: Any) -> str:
    with db.read() as session:
        return json.dumps(series.series_view(session, run_id=run_id, key=key, **kwargs)["buckets"])


def thin(db: Database, days: float = 30) -> retention.RetentionReport:
    return retention.run_pass(db, older_than_days=days, now=lambda: NOW)


def test_thinning_keeps_min_max_last_per_chunk(db: Database) -> None:
    run = make_run(db)
    steps = np.arange(5_000) * 3
    log(db, run, "loss", steps, noisy(steps.size))
    before = stored(db, run, "loss")
    report = thin(db)
    after = stored(db, run, "loss")
    with db.read() as session:
        row = series.find_key(session, run, "loss")
        assert row is not None
        shift = row.chunk_shift
    assert shift is not None
    assert report.runs == 1
    assert report.points_before == steps.size
    assert report.points_after == after[0].size < steps.size / 2
    # What is kept is a subset of what was logged, unchanged.
    index = np.searchsorted(before[0], after[0])
    np.testing.assert_array_equal(before[0][index], after[0])
    np.testing.assert_array_equal(before[1][index], after[1])
    np.testing.assert_array_equal(before[2][index], after[2])
    chunk_before, chunk_after = before[0] >> shift, after[0] >> shift
    for chunk in np.unique(chunk_before):
        logged = before[1][chunk_before == chunk]
        kept = after[1][chunk_after == chunk]
        kept_steps = after[0][chunk_after == chunk]
        assert kept_steps[-1] == before[0][chunk_before == chunk][-1]
        if not np.isnan(logged).all():
            assert np.nanmin(kept) == np.nanmin(logged)
            assert np.nanmax(kept) == np.nanmax(logged)
    assert after[0][0] == 0


def test_spike_survives_thinning(db: Database) -> None:
    run = make_run(db)
    steps = np.arange(8_000)
    values = np.sin(steps / 500.0)
    values[4_321] = 1e6
    log(db, run, "q", steps, values)
    thin(db)
    steps_after, values_after, _ = stored(db, run, "q")
    assert 4_321 in steps_after.tolist()
    assert values_after.max() == 1e6
    with db.read() as session:
        buckets = series.series_view(session, run_id=run, key="q", max_points=40)["buckets"]
    assert max(buckets["max"]) == 1e6


def test_running_and_recent_runs_are_untouched(db: Database) -> None:
    running = make_run(db, status="running", finished=None)
    recent = make_run(db, finished=NOW - timedelta(days=2))
    retryable = make_run(db, status="failed", source="job")
    old = make_run(db)
    steps = np.arange(3_000)
    for run in (running, recent, retryable, old):
        log(db, run, "v", steps, noisy(steps.size, seed=run))
    before = {run: stored(db, run, "v") for run in (running, recent, retryable)}
    report = thin(db)
    assert report.runs == 1
    for run, points in before.items():
        for a, b in zip(points, stored(db, run, "v"), strict=True):
            np.testing.assert_array_equal(a, b)
    with db.read() as session:
        thinned = dict(session.query(Run.id, Run.metrics_thinned_at).all())
        flags = dict(session.query(MetricKey.run_id, MetricKey.thinned).all())
    assert thinned[old] is not None
    assert flags == {running: False, recent: False, retryable: False, old: True}


def test_series_read_after_thinning_matches_before_at_bucket_resolution(db: Database) -> None:
    run = make_run(db)
    # Long enough to be read from rollups before thinning, and one read raw before (its buckets are whole
    # chunks: 6,400 points of spacing 1 in 100 buckets of 64 steps, chunks of 8).
    log(db, run, "long", np.arange(30_000) * 2, noisy(30_000, seed=1))
    log(db, run, "short", np.arange(6_400), noisy(6_400, seed=2))
    reads = [
        ("long", {"max_points": 500}),
        ("long", {"max_points": 500, "x": "wall_time"}),
        ("long", {"max_points": 200, "x": "wall_time"}),
        ("short", {"max_points": 100}),
    ]
    before = [view(db, run, key, **kw) for key, kw in reads]
    rollups_before = {key: rollup_rows(db, run, key) for key in ("long", "short")}
    with db.read() as session:
        keys_before = series.list_keys(session, run_id=run)
    thin(db)
    assert [view(db, run, key, **kw) for key, kw in reads] == before
    assert {key: rollup_rows(db, run, key) for key in ("long", "short")} == rollups_before
    with db.read() as session:
        assert json.dumps(series.list_keys(session, run_id=run)) == json.dumps(keys_before)
        # Every point asked for: the finest chunks, each a bucket counting the points it stood for.
        whole = series.series_view(session, run_id=run, key="short")
        # Finer buckets than 4 chunks each (read raw before): whole chunks now, every point still counted.
        fine = series.series_view(session, run_id=run, key="long", max_points=1_000)["buckets"]
    assert sum(whole["buckets"]["count"]) == 6_400
    assert whole["points"] == 6_400
    assert whole["downsampled"] is True
    assert len(fine["count"]) <= 1_000
    assert sum(fine["count"]) == 30_000
    long_before = json.loads(before[0])
    assert max(fine["max"]) == max(long_before["max"])
    assert min(fine["min"]) == min(long_before["min"])


def test_thinning_again_or_in_small_windows_keeps_the_same_points(
    db: Database, monkeypatch: pytest.MonkeyPatch
) -> None:
    steps = np.arange(4_000) * 5
    values = noisy(steps.size, seed=7)
    one = make_run(db)
    log(db, one, "x", steps, values)
    thin(db)
    first = stored(db, one, "x")
    # Thinning kept points again changes nothing.
    with db.write() as session:
        row = series.find_key(session, one, "x")
        assert row is not None
        assert row.chunk_shift is not None
        window = thinning.thin_window(session.connection(), row.id, row.chunk_shift, 0, 0)
    assert window.before == window.after == first[0].size
    # Windows smaller than a chunk (the whole-chunk path) and than a few chunks give the same points.
    for size in (5, 37):
        monkeypatch.setattr(thinning, "WINDOW_POINTS", size)
        other = make_run(db)
        log(db, other, "x", steps, values)
        thin(db)
        for a, b in zip(first, stored(db, other, "x"), strict=True):
            np.testing.assert_array_equal(a, b)


def test_retention_age_must_be_given_and_valid(db: Database) -> None:
    with pytest.raises(InvalidInputError, match="no retention policy"):
        retention.check_age(None, policy=None)
    with pytest.raises(InvalidInputError, match="older_than_days"):
        retention.check_age(-1.0, policy=None)
    with pytest.raises(InvalidInputError, match="older_than_days"):
        retention.check_age(float("nan"), policy=30)
    assert retention.check_age(None, policy=30) == 30
    assert retention.check_age(7, policy=30) == 7


def test_short_series_are_left_whole(db: Database) -> None:
    run = make_run(db)
    log(db, run, "few", np.arange(40), np.arange(40.0))
    report = thin(db)
    assert report.runs == 1
    assert report.series == 0
    assert stored(db, run, "few")[0].size == 40
