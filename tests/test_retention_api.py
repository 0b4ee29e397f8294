"""POST /api/retention: one thinning pass on request, its refusals, and the server's periodic pass."""

from __future__ import annotations

import time
from datetime import timedelta
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.models import Run, utcnow
from server.settings import Settings


def logged_run(client: TestClient, points: int = 2_000) -> int:
    """A run logged through the API, finished, and dated 40 days back."""
    headers: dict[str, str] = client.auth_headers  # type: ignore[attr-defined]
    run_id = client.post("/api/runs", json={"project": "retention"}, headers=headers).json()["id"]
    values = np.random.default_rng(run_id).normal(size=points)
    body = {"keys": ["loss"], "key": [0] * points, "step": list(range(points)), "value": values.tolist()}
    assert client.post(f"/api/runs/{run_id}/metrics", json=body, headers=headers).status_code == 200
    assert (
        client.post(f"/api/runs/{run_id}/finish", json={"status": "succeeded"}, headers=headers).status_code
        == 200
    )
    with client.app.state.db.write() as session:  # type: ignore[attr-defined]
        session.query(Run).filter(Run.id == run_id).update({"finished_at": utcnow() - timedelta(days=40)})
    return run_id


def buckets(client: TestClient, run_id: int) -> Any:
    answer = client.get(f"/api/runs/{run_id}/metrics", params={"key": "loss", "max_points": 50})
    assert answer.status_code == 200
    return answer.json()["buckets"]


def test_retention_api_thins_old_runs_and_reads_stay_the_same(client: TestClient) -> None:
    headers: dict[str, str] = client.auth_headers  # type: ignore[attr-defined]
    run_id = logged_run(client)
    before = buckets(client, run_id)
    answer = client.post("/api/retention", json={"older_than_days": 30}, headers=headers)
    assert answer.status_code == 200, answer.text
    report = answer.json()
    assert report["runs"] == 1
    assert report["series"] == 1
    assert report["points_before"] == 2_000
    assert 0 < report["points_after"] < 1_000
    assert buckets(client, run_id) == before
    exported = client.get(f"/api/runs/{run_id}/export", params={"format": "csv"})
    assert exported.status_code == 200
    assert len(exported.text.strip().splitlines()) - 1 == report["points_after"]
    again = client.post("/api/retention", json={"older_than_days": 30}, headers=headers).json()
    assert again["runs"] == 0


def test_retention_api_refuses_without_policy_or_with_bad_age(client: TestClient) -> None:
    headers: dict[str, str] = client.auth_headers  # type: ignore[attr-defined]
    for body in (None, {}, {"older_than_days": -1}, {"older_than_days": "soon"}, {"days": 3}):
        answer = client.post("/api/retention", json=body, headers=headers)
        assert answer.status_code == 422, (body, answer.text)
        assert "older_than_days" in answer.text or "days" in answer.text
    assert client.post("/api/retention", json={"older_than_days": 1}).status_code == 401


def test_retention_api_refuses_a_boolean_or_an_age_past_any_date_naming_the_field(client: TestClient) -> None:
    """A JSON false read as 0 days would thin every finished run; an age of 1e300 days has no cutoff date (it was
    a 500 from the date arithmetic)."""
    headers: dict[str, str] = client.auth_headers  # type: ignore[attr-defined]
    for body in ({"older_than_days": False}, {"older_than_days": True}, {"older_than_days": 1e300}):
        answer = client.post("/api/retention", json=body, headers=headers)
        assert answer.status_code == 422, (body, answer.text)
        assert "older_than_days" in answer.text


def test_a_retention_policy_past_any_date_is_refused_naming_the_setting() -> None:
    from server.errors import InvalidInputError
    from server.services import retention

    with pytest.raises(InvalidInputError, match="older_than_days must be a number of days from 0 to"):
        retention.check_age(None, policy=1e9)


def test_retention_policy_runs_periodically(settings: Settings) -> None:
    policy = settings.model_copy(update={"retention_days": 30.0, "retention_interval_s": 0.2})
    app = create_app(policy)
    with TestClient(app) as client:
        client.auth_headers = {"Authorization": f"Bearer {policy.token}"}  # type: ignore[attr-defined]
        run_id = logged_run(client, points=1_000)
        deadline = time.monotonic() + 30
        thinned = None
        while time.monotonic() < deadline and thinned is None:
            with app.state.db.read() as session:
                thinned = session.get(Run, run_id).metrics_thinned_at
            time.sleep(0.1)
    assert thinned is not None
