"""Compare on the training-time axis: the clock series are read at the grid's resolution, not the metric's.

A train_time comparison reads three series per run (the metric, time/rollout_time, time/update_time); reading
the two clocks at the metric's budget made it cost about three step comparisons. These tests pin the clocks'
budget, that the curve it gives stays on the full-resolution one, and the reads it shares with the metric's.
"""

from __future__ import annotations

import math
from collections import defaultdict
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.metrics import compare_reads, rollups
from server.services import compare_service

pytestmark = pytest.mark.backends

ROLLOUT, UPDATE = "time/rollout_time", "time/update_time"


def _run(client: TestClient, steps: np.ndarray, series: dict[str, np.ndarray]) -> int:
    """A run logged from outside with these series, all at the same steps."""
    headers = client.auth_headers  # type: ignore[attr-defined]
    r = client.post("/api/runs", json={"project": "clock", "group": "g", "config": {}}, headers=headers)
    run_id = int(r.json()["id"])
    n = steps.size
    body = {
        "keys": list(series),
        "key": np.repeat(np.arange(len(series)), n).tolist(),
        "step": np.tile(steps, len(series)).tolist(),
        "value": [None if math.isnan(v) else v for v in np.concatenate(list(series.values())).tolist()],
        "wall_time": np.tile(1.7e9 + steps * 0.001, len(series)).tolist(),
    }
    r = client.post(f"/api/runs/{run_id}/metrics", json=body, headers=headers)
    assert r.status_code == 200, r.text
    return run_id


def _clock(steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative rollout and update seconds whose rate drifts along the run (not a straight line in step)."""
    rate = 1e-3 * (1.0 + 0.5 * np.sin(steps / steps[-1] * 7.0))
    rollout = np.cumsum(rate * 10)
    return rollout, 0.5 * rollout + steps * 2e-4


def test_train_time_reads_each_clock_series_at_the_grid_resolution(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    compare_service._cache.clear()
    steps = np.arange(30_000, dtype=np.int64) * 10
    rollout, update = _clock(steps)
    run_id = _run(client, steps, {"eval/return": steps * 2.0, ROLLOUT: rollout, UPDATE: update})
    fetched: dict[int, int] = defaultdict(int)
    real = rollups.read_chunk_ends

    def counting(cursor: Any, sql: Any, key_id: int, *args: Any, **kwargs: Any) -> list[Any]:
        rows = real(cursor, sql, key_id, *args, **kwargs)
        fetched[key_id] += len(rows)
        return rows

    # compare_reads holds its own name for the rollup read: count the rows each series fetches through it.
    monkeypatch.setattr("server.metrics.compare_reads.read_chunk_ends", counting)
    r = client.get(
        "/api/compare", params={"run_ids": run_id, "metric": "eval/return", "x": "train_time", "points": 200}
    )
    assert r.status_code == 200, r.text
    ids = _key_ids(client, run_id)
    # The metric at its own budget (at least twice the grid, 2,000 at the least), each clock at the grid's.
    assert fetched[ids["eval/return"]] >= compare_reads.read_budget(200)
    for name in (ROLLOUT, UPDATE):
        assert compare_reads.clock_read_budget(200) <= fetched[ids[name]] < compare_reads.read_budget(200)


def _key_ids(client: TestClient, run_id: int) -> dict[str, int]:
    """Each of a run's metric names with its series id, as the store numbers them."""
    app: Any = client.app
    with app.state.db.read() as session:
        summaries = compare_reads.series_summaries(session, [run_id], ["eval/return", ROLLOUT, UPDATE])
    return {key: s.key_id for (_, key), s in summaries.items()}


def test_train_time_from_coarse_clock_reads_stays_on_the_full_resolution_curve(client: TestClient) -> None:
    compare_service._cache.clear()
    steps = np.arange(40_000, dtype=np.int64) * 10
    rollout, update = _clock(steps)
    metric = (steps / steps[-1]) ** 2
    run_id = _run(client, steps, {"eval/return": metric, ROLLOUT: rollout, UPDATE: update})
    body = client.get(
        "/api/compare", params={"run_ids": run_id, "metric": "eval/return", "x": "train_time", "points": 500}
    ).json()
    (group,) = body["groups"]
    grid = np.array(group["x"])
    center = np.array([math.nan if v is None else v for v in group["center"]])
    # Every logged point placed at its exact training time, interpolated onto the same grid.
    full = np.interp(grid, rollout + update, metric)
    present = np.isfinite(center)
    assert present.sum() >= 499
    # Well inside a hundredth of a grid interval's worth of the curve's range.
    assert np.max(np.abs(center[present] - full[present])) < 1e-4


def test_a_clock_compared_on_train_time_reads_its_metric_and_clock_budgets_apart(client: TestClient) -> None:
    compare_service._cache.clear()
    steps = np.arange(30_000, dtype=np.int64) * 10
    rollout, update = _clock(steps)
    run_id = _run(client, steps, {ROLLOUT: rollout, UPDATE: update})
    body = client.get(
        "/api/compare", params={"run_ids": run_id, "metric": ROLLOUT, "x": "train_time", "points": 200}
    ).json()
    (group,) = body["groups"]
    (run,) = group["runs"]
    # Read as the metric it has the metric's budget of points; as a clock, the grid's.
    assert run["points"] >= compare_reads.read_budget(200)
    assert run["x_first"] == pytest.approx(rollout[0] + update[0])
    assert run["x_last"] == pytest.approx(rollout[-1] + update[-1])
    assert group["center"][-1] == pytest.approx(rollout[-1], rel=1e-6)


@pytest.mark.parametrize("x", ["step", "wall_time", "train_time"])
def test_long_series_with_nan_points_read_through_the_rollups(client: TestClient, x: str) -> None:
    compare_service._cache.clear()
    steps = np.arange(30_000, dtype=np.int64) * 10
    rollout, update = _clock(steps)
    metric = steps * 1.0
    metric[::7] = np.nan  # stored as NULL, some of them chunks' last points
    run_id = _run(client, steps, {"eval/return": metric, ROLLOUT: rollout, UPDATE: update})
    r = client.get(
        "/api/compare",
        params={"run_ids": run_id, "metric": "eval/return", "x": x, "points": 200, "traces": True},
    )
    assert r.status_code == 200, r.text
    (group,) = r.json()["groups"]
    (run,) = group["runs"]
    assert run["points"] >= 1_000
    assert all(v is None or math.isfinite(v) for v in group["center"])
    assert run["final"] == pytest.approx(steps[-1] * 1.0)
