"""Compare on long series: read compactly from the rollups, yet starting and ending where each run does."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.services import compare_service


def _run_with(client: TestClient, n: int, spacing: int, first: int) -> int:
    r = client.post(
        "/api/runs", json={"project": "reads", "group": "g", "config": {}}, headers=client.auth_headers
    )  # type: ignore[attr-defined]
    run_id = int(r.json()["id"])
    steps = [first + i * spacing for i in range(n)]
    body = {
        "keys": ["eval/return", "time/rollout_time", "time/update_time"],
        "key": [0] * n + [1] * n + [2] * n,
        "step": steps * 3,
        "value": [2.0 * s for s in steps] + [s / 100 for s in steps] + [s / 50 for s in steps],
        "wall_time": [1.7e9 + s for s in steps] * 3,
    }
    r = client.post(f"/api/runs/{run_id}/metrics", json=body, headers=client.auth_headers)  # type: ignore[attr-defined]
    assert r.status_code == 200, r.text
    return run_id


@pytest.mark.parametrize("x", ["step", "train_time", "wall_time"])
def test_long_series_are_read_compactly_but_span_each_run_exactly(client: TestClient, x: str) -> None:
    compare_service._cache.clear()
    a = _run_with(client, 30_000, 10, first=5)
    b = _run_with(client, 20_000, 10, first=1_000)
    body = client.get(
        "/api/compare",
        params={"run_ids": f"{a},{b}", "metric": "eval/return", "x": x, "points": 200, "traces": True},
    ).json()
    (g,) = body["groups"]
    runs = {r["id"]: r for r in g["runs"]}
    # Fewer points read than logged, at least twice the grid, and each run's own first and last x kept.
    assert 400 <= runs[a]["points"] < 30_000
    assert 400 <= runs[b]["points"] < 20_000
    scale = {"step": 1.0, "train_time": 0.03, "wall_time": 1.0}[x]
    if x != "wall_time":
        assert runs[a]["x_first"] == pytest.approx(5 * scale)
        assert runs[a]["x_last"] == pytest.approx(299_995 * scale)
        assert runs[b]["x_first"] == pytest.approx(1_000 * scale)
        assert runs[b]["x_last"] == pytest.approx(200_990 * scale)
    # A linear metric interpolates exactly; past run b's end only run a counts (nothing extrapolated).
    grid = np.array(g["x"])
    for trace in g["traces"]:
        y = np.array([np.nan if v is None else v for v in trace["y"]])
        present = np.isfinite(y)
        if x == "step":
            assert y[present] == pytest.approx(2.0 * grid[present])
        assert np.all(grid[present] >= runs[trace["run_id"]]["x_first"] - 1e-9)
        assert np.all(grid[present] <= runs[trace["run_id"]]["x_last"] + 1e-9)
    assert g["n"][-1] == 1
    assert max(g["n"]) == 2
