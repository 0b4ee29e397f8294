"""Series reads: downsampling keeps spikes and the last point, rollups stay exact under appends and rewrites."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.db import Database
from server.metrics import series
from server.metrics.batch import MAX_STEP, validate_batch
from server.metrics.points import read_points
from server.metrics.rollups import ROLLUP_LEVELS, ROLLUP_MIN_POINTS, choose_chunk_shift, level_shift
from server.metrics.store import store_batch
from server.models import MetricKey, Run


def make_run(db: Database) -> int:
    """A run row to log into."""
    with db.write() as session:
        run = Run(project="series-tests")
        session.add(run)
        session.flush()
        return run.id


def log(db: Database, run_id: int, key: str, steps: Any, values: Any, walls: Any = None) -> None:
    """Store one series' points through the ingest service."""
    steps = [int(s) for s in steps]
    values = [float(v) for v in values]
    body: dict[str, Any] = {"keys": [key], "key": [0] * len(steps), "step": steps, "value": values}
    if walls is not None:
        body["wall_time"] = [float(w) for w in walls]
    batch = validate_batch(body)
    with db.write() as session:
        store_batch(session, run_id=run_id, batch=batch)


def key_row(db: Database, run_id: int, key: str) -> MetricKey:
    """The stored series row."""
    with db.read() as session:
        row = series.find_key(session, run_id, key)
        assert row is not None
        return row


def view(db: Database, run_id: int, key: str, **kwargs: Any) -> dict[str, Any]:
    """The GET answer for a series, computed in-process."""
    with db.read() as session:
        return series.series_view(session, run_id=run_id, key=key, **kwargs)


def stored_rollups(db: Database, key_id: int) -> dict[tuple[int, int], tuple[Any, ...]]:
    """Every rollup row of a series by (level, chunk)."""
    with db.read() as session:
        rows = session.connection().exec_driver_sql(
            "SELECT level, chunk, n, nan_n, step_hi, vmin, vmax, last_value, last_wall, wall_lo, wall_hi "
            "FROM metric_rollups WHERE key_id = ?",
            (key_id,),
        )
        return {(r[0], r[1]): tuple(r[2:]) for r in rows}


def rollups_from_scratch(db: Database, key_id: int, shift: int) -> dict[tuple[int, int], tuple[Any, ...]]:
    """The rollups a series' stored points should have, computed in numpy directly from every point."""
    with db.read() as session:
        steps, values, walls = read_points(session.connection(), key_id, 0, MAX_STEP)
    out: dict[tuple[int, int], tuple[Any, ...]] = {}
    for level in range(ROLLUP_LEVELS):
        chunk = steps >> level_shift(shift, level)
        for c in np.unique(chunk):
            m = chunk == c
            v, w, s = values[m], walls[m], steps[m]
            finite = v[~np.isnan(v)]
            out[(level, int(c))] = (
                int(m.sum()),
                int(np.isnan(v).sum()),
                int(s[-1]),
                float(finite.min()) if finite.size else None,
                float(finite.max()) if finite.size else None,
                None if math.isnan(v[-1]) else float(v[-1]),
                float(w[-1]),
                float(w.min()),
                float(w.max()),
            )
    return out


def test_short_series_reads_raw_and_fits_in_buckets(db: Database) -> None:
    run_id = make_run(db)
    log(db, run_id, "a", range(0, 50, 10), [1, 2, 3, 4, 5])
    answer = view(db, run_id, "a", max_points=100)
    assert answer["points"] == 5
    assert answer["downsampled"] is False
    assert answer["buckets"]["step"] == [0, 10, 20, 30, 40]
    assert (
        answer["buckets"]["min"] == answer["buckets"]["max"] == answer["buckets"]["last"] == [1, 2, 3, 4, 5]
    )


@pytest.mark.parametrize("n", [5_000, 200_000])
def test_a_single_spike_and_the_last_point_survive_downsampling(db: Database, n: int) -> None:
    run_id = make_run(db)
    steps = np.arange(n) * 4
    values = np.sin(np.arange(n) / 500.0)
    spike_at = int(n * 0.37)
    values[spike_at] = 1e6
    values[spike_at + 11] = -1e6
    for start in range(0, n, 10_000):
        log(db, run_id, "q", steps[start : start + 10_000], values[start : start + 10_000])
    answer = view(db, run_id, "q", max_points=1000)
    b = answer["buckets"]
    assert answer["points"] == n
    assert answer["downsampled"] is True
    assert 800 <= len(b["x"]) <= 1000
    assert max(b["max"]) == 1e6
    assert min(b["min"]) == -1e6
    assert b["step"][-1] == int(steps[-1])
    assert b["last"][-1] == pytest.approx(values[-1])
    assert sum(b["count"]) == n
    assert b["x"] == sorted(b["x"])


def test_rollup_reads_are_exact_on_the_step_axis(db: Database) -> None:
    run_id = make_run(db)
    rng = np.random.default_rng(7)
    n = 120_000
    steps = np.cumsum(rng.integers(1, 20, size=n))
    values = rng.standard_normal(n)
    values[rng.choice(n, 50, replace=False)] = np.nan
    for start in range(0, n, 7_000):
        log(db, run_id, "r", steps[start : start + 7_000], values[start : start + 7_000])
    row = key_row(db, run_id, "r")
    assert row.chunk_shift is not None
    max_points = 500
    level = series._read_level(row.chunk_shift, int(steps[0]), int(steps[-1]), max_points)
    assert level is not None  # long enough that the rollups answer
    width = 1 << level_shift(row.chunk_shift, level)
    origin, bucket_width = series._step_buckets(int(steps[0]), int(steps[-1]), max_points, align=width)
    bucket = (steps - origin) // bucket_width

    b = view(db, run_id, "r", max_points=max_points)["buckets"]
    expected_buckets = np.unique(bucket)
    assert len(b["x"]) == expected_buckets.size
    for i, k in enumerate(expected_buckets.tolist()):
        m = bucket == k
        v = values[m]
        assert b["count"][i] == int(m.sum())
        assert b["nan"][i] == int(np.isnan(v).sum())
        assert b["min"][i] == pytest.approx(float(np.nanmin(v)))
        assert b["max"][i] == pytest.approx(float(np.nanmax(v)))
        assert b["step"][i] == int(steps[m][-1])
        last = v[-1]
        assert b["last"][i] == ("NaN" if math.isnan(last) else pytest.approx(float(last)))


def test_rollups_stay_exact_through_rewrites_retries_and_late_points(db: Database) -> None:
    run_id = make_run(db)
    rng = np.random.default_rng(3)
    steps = np.arange(0, 60_000, 3)
    values = rng.standard_normal(steps.size)
    walls = 1.7e9 + steps * 0.01
    # Appends, then a retry of an earlier batch, a resume that rewrites a range with new values, a late
    # point in the middle, a NaN over a former maximum, and batches that straddle each other.
    for start in range(0, steps.size, 2_500):
        log(
            db,
            run_id,
            "z",
            steps[start : start + 2_500],
            values[start : start + 2_500],
            walls[start : start + 2_500],
        )
    log(db, run_id, "z", steps[2_500:5_000], values[2_500:5_000], walls[2_500:5_000])
    top = int(np.argmax(values))
    log(
        db,
        run_id,
        "z",
        steps[top - 40 : top + 40],
        rng.standard_normal(80) * 0.01,
        walls[top - 40 : top + 40] + 5,
    )
    log(db, run_id, "z", [1, 4, 7], [100.0, -100.0, 3.0], [1.6e9, 1.6e9, 1.6e9])
    log(db, run_id, "z", [int(steps[9_000])], [math.nan], [1.9e9])
    log(db, run_id, "z", steps[-100:] + 1, rng.standard_normal(100))

    row = key_row(db, run_id, "z")
    assert row.chunk_shift is not None
    assert stored_rollups(db, row.id) == rollups_from_scratch(db, row.id, row.chunk_shift)
    with db.read() as session:
        s, v, _ = read_points(session.connection(), row.id, 0, MAX_STEP)
    assert row.count == s.size == steps.size + 3 + 100
    assert row.nan_count == int(np.isnan(v).sum()) == 1
    assert row.first_step == 0
    assert row.last_step == int(s[-1])
    assert row.min_value == pytest.approx(float(np.nanmin(v)))
    assert row.max_value == pytest.approx(float(np.nanmax(v)))
    assert row.last_value == pytest.approx(float(v[-1]))


def test_a_series_gets_rollups_once_it_is_long_enough(db: Database) -> None:
    run_id = make_run(db)
    for step in range(ROLLUP_MIN_POINTS - 1):
        log(db, run_id, "slow", [step * 1000], [float(step)])
    assert key_row(db, run_id, "slow").chunk_shift is None
    log(db, run_id, "slow", [10**6, 10**6 + 1000], [1.0, 2.0])
    row = key_row(db, run_id, "slow")
    # Sized from the spacing the series really has (1000 steps), not from the last batch's.
    assert row.chunk_shift == choose_chunk_shift(np.arange(0, 64_000, 1000))
    assert stored_rollups(db, row.id) == rollups_from_scratch(db, row.id, row.chunk_shift)
    assert row.count == ROLLUP_MIN_POINTS + 1


@pytest.mark.parametrize("n", [3_000, 60_000])
def test_wall_time_axis_buckets_by_wall_time(db: Database, n: int) -> None:
    run_id = make_run(db)
    steps = np.arange(n)
    # Training pauses for an hour halfway: on the wall-time axis the second half starts far to the right.
    walls = 1.7e9 + steps * 0.1 + np.where(steps >= n // 2, 3600.0, 0.0)
    values = steps.astype(float)
    for start in range(0, n, 10_000):
        log(
            db,
            run_id,
            "w",
            steps[start : start + 10_000],
            values[start : start + 10_000],
            walls[start : start + 10_000],
        )
    answer = view(db, run_id, "w", x="wall_time", max_points=200)
    b = answer["buckets"]
    assert answer["x"] == "wall_time"
    assert b["x"] == sorted(b["x"])
    assert b["x"] == b["wall_time"]
    assert b["x"][-1] == pytest.approx(float(walls[-1]))
    assert b["last"][-1] == float(n - 1)
    assert sum(b["count"]) == n
    span = walls[-1] - walls[0]
    # The hour-long gap leaves empty buckets: no bucket straddles it.
    gaps = np.diff(b["x"])
    assert gaps.max() >= 3600.0 * 0.9
    assert gaps.max() < span


def test_read_series_and_read_series_on(db: Database) -> None:
    run_id = make_run(db)
    log(db, run_id, "eval/return", [100, 200, 300, 400], [1.0, 2.0, 3.0, 4.0])
    log(db, run_id, "time/rollout_time", [0, 200, 400], [0.0, 10.0, 20.0])
    log(db, run_id, "time/update_time", [0, 200, 400], [0.0, 30.0, 60.0])
    with db.read() as session:
        xs, ys = series.read_series(session, run_id, "eval/return")
        assert xs.tolist() == [100, 200, 300, 400]
        assert ys.tolist() == [1.0, 2.0, 3.0, 4.0]
        xs, ys = series.read_series_on(
            session, run_id, "eval/return", ["time/rollout_time", "time/update_time"]
        )
        assert xs.tolist() == [20.0, 40.0, 60.0, 80.0]
        assert series.read_series(session, run_id, "eval/return", x="train_time")[0].tolist() == xs.tolist()
        missing = series.read_series(session, run_id, "nope")
        assert missing[0].size == 0
        assert missing[1].size == 0
        assert series.read_series_on(session, run_id, "eval/return", "nope")[0].size == 0


def test_latest_values(db: Database) -> None:
    a, b = make_run(db), make_run(db)
    log(db, a, "x", [1, 2], [1.0, 5.0])
    log(db, a, "y", [1], [math.nan])
    log(db, b, "x", [7], [-3.0])
    with db.read() as session:
        latest = series.latest_values(session, [a, b, 999])
        assert latest[a]["x"] == 5.0
        assert math.isnan(latest[a]["y"])
        assert latest[b] == {"x": -3.0}
        assert latest[999] == {}
        assert series.latest_values(session, [a], keys=["y"])[a].keys() == {"y"}


def test_get_series_over_http(client: TestClient) -> None:
    headers = client.auth_headers  # type: ignore[attr-defined]
    run_id = client.post("/api/runs", json={"project": "p"}, headers=headers).json()["id"]
    n = 3_000
    body = {"keys": ["v"], "key": [0] * n, "step": list(range(n)), "value": [float(i % 7) for i in range(n)]}
    body["value"][1234] = "Infinity"
    assert client.post(f"/api/runs/{run_id}/metrics", json=body, headers=headers).status_code == 200
    answer = client.get(f"/api/runs/{run_id}/metrics", params={"key": "v", "max_points": 100}).json()
    assert answer["points"] == n
    assert len(answer["buckets"]["x"]) == 100
    assert "Infinity" in answer["buckets"]["max"]

    assert client.get(f"/api/runs/{run_id}/metrics", params={"key": "nope"}).status_code == 404
    assert "nope" in client.get(f"/api/runs/{run_id}/metrics", params={"key": "nope"}).json()["detail"]
    assert client.get("/api/runs/424242/metrics", params={"key": "v"}).status_code == 404
    assert client.get("/api/runs/424242/metrics/keys").status_code == 404
    bad = client.get(f"/api/runs/{run_id}/metrics", params={"key": "v", "max_points": 0})
    assert bad.status_code == 422
    assert "max_points" in str(bad.json()["detail"])
    bad = client.get(f"/api/runs/{run_id}/metrics", params={"key": "v", "x": "epoch"})
    assert bad.status_code == 422
    assert "x" in str(bad.json()["detail"])
