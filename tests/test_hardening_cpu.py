"""What an unauthenticated reader can make the server spend: a budget on the Compare bootstrap, its results
cached; Rerun viewers started only by an authorized POST, reused rather than churned, stopped when idle, and
gone with the server.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from metric_series import columnar_body

from server.app import create_app
from server.services import compare_service
from server.settings import Settings

TOKEN = "test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def app_client(tmp_path: Path, **overrides: Any) -> TestClient:
    settings = Settings(data_dir=tmp_path / "data", token=TOKEN, reaper_interval_s=3600, **overrides)
    return TestClient(create_app(settings))


def seeded_runs(client: TestClient, n: int = 3) -> str:
    """`n` runs of one group with a noisy curve each (fresh numbers every call); their ids as run_ids."""
    ids = []
    for seed in range(n):
        body = {"project": "p", "name": f"s{seed}", "group": "g", "config": {"algo": "sac"}}
        run_id = client.post("/api/runs", json=body, headers=AUTH).json()["id"]
        curve = [(step * 100, step + random.random()) for step in range(50)]
        answer = client.post(
            f"/api/runs/{run_id}/metrics", json=columnar_body({"eval/return": curve}), headers=AUTH
        )
        assert answer.status_code == 200, answer.text
        ids.append(str(run_id))
    return ",".join(ids)


@pytest.fixture
def counted_bootstraps(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Counts every call of the statistics' summarize (the bootstrap), with the cache emptied first."""
    calls: list[int] = []
    real = compare_service.compare.summarize

    def counting(*args: Any, **kwargs: Any) -> Any:
        calls.append(kwargs.get("resamples", 0))
        return real(*args, **kwargs)

    monkeypatch.setattr(compare_service.compare, "summarize", counting)
    compare_service._summaries.clear()
    return calls


def test_a_compare_over_the_cost_budget_is_a_422_before_any_bootstrap(
    tmp_path: Path, counted_bootstraps: list[int]
) -> None:
    with app_client(tmp_path) as client:
        run_ids = seeded_runs(client)
        query: dict[str, Any] = {
            "run_ids": run_ids,
            "metric": "eval/return",
            "center": "iqm",
            "resamples": 50_000,
            "points": 5000,
        }
        answer = client.get("/api/compare", params=query)
        assert answer.status_code == 422, answer.text
        [detail] = answer.json()["detail"]
        assert detail["loc"] == ["query", "resamples"]
        assert "750,000,000 bootstrap draws" in detail["msg"] and "budget of 100,000,000" in detail["msg"]
        assert counted_bootstraps == []
        # The same numbers without a bootstrap cost nothing to resample, and are answered.
        assert (
            client.get("/api/compare", params={**query, "center": "mean", "band": "t95"}).status_code == 200
        )
        assert (
            client.get("/api/compare", params={**query, "resamples": 2000, "points": 200}).status_code == 200
        )


def test_the_compare_budget_is_a_server_setting(tmp_path: Path) -> None:
    with app_client(tmp_path, compare_max_cost=1_000_000) as client:
        query: dict[str, Any] = {
            "run_ids": seeded_runs(client),
            "metric": "eval/return",
            "band": "bootstrap95",
        }
        answer = client.get("/api/compare", params=query)  # 2000 resamples × 3 runs × 200 points
        assert answer.status_code == 422 and "budget of 1,000,000" in answer.text
        assert client.get("/api/compare", params={**query, "points": 150}).status_code == 200


def test_a_repeated_compare_is_answered_from_the_cache_until_its_data_change(
    tmp_path: Path, counted_bootstraps: list[int]
) -> None:
    with app_client(tmp_path) as client:
        run_ids = seeded_runs(client)
        query: dict[str, Any] = {
            "run_ids": run_ids,
            "metric": "eval/return",
            "band": "bootstrap95",
            "resamples": 5000,
        }
        first = client.get("/api/compare", params=query).json()
        assert counted_bootstraps == [5000]
        for _ in range(3):
            assert client.get("/api/compare", params=query).json() == first
        assert client.get("/api/compare", params={**query, "format": "csv"}).status_code == 200
        assert counted_bootstraps == [5000]
        run_id = run_ids.split(",")[0]
        more = columnar_body({"eval/return": [(5000, 100.0)]})
        assert client.post(f"/api/runs/{run_id}/metrics", json=more, headers=AUTH).status_code == 200
        changed = client.get("/api/compare", params=query).json()
        assert counted_bootstraps == [5000, 5000] and changed != first
