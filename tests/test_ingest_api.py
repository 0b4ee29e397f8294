"""POST /api/runs/{id}/metrics: round trip, idempotency, non-finite values, and every kind of bad batch."""

from __future__ import annotations

import json
import math
from typing import Any

import pytest
from fastapi.testclient import TestClient

# Each database test runs on SQLite and on PostgreSQL (see tests/conftest.py).
pytestmark = pytest.mark.backends


def new_run(client: TestClient) -> int:
    """Create an SDK run and return its id."""
    response = client.post("/api/runs", json={"project": "ingest-tests"}, headers=client.auth_headers)  # type: ignore[attr-defined]
    assert response.status_code in (200, 201), response.text
    return int(response.json()["id"])


def post(client: TestClient, run_id: int, body: Any, **kwargs: Any) -> Any:
    """POST a batch (a dict as JSON, or raw bytes) with the token."""
    content = body if isinstance(body, bytes) else json.dumps(body).encode()
    headers = {**client.auth_headers, "Content-Type": "application/json", **kwargs.pop("headers", {})}  # type: ignore[attr-defined]
    return client.post(f"/api/runs/{run_id}/metrics", content=content, headers=headers, **kwargs)


def series(client: TestClient, run_id: int, key: str, **params: Any) -> dict[str, Any]:
    """GET one series (no auth needed) and return the answer."""
    response = client.get(f"/api/runs/{run_id}/metrics", params={"key": key, **params})
    assert response.status_code == 200, response.text
    return response.json()


def keys_of(client: TestClient, run_id: int) -> dict[str, dict[str, Any]]:
    """The run's series summaries by name."""
    response = client.get(f"/api/runs/{run_id}/metrics/keys")
    assert response.status_code == 200, response.text
    return {k["key"]: k for k in response.json()["keys"]}


GOOD = {
    "keys": ["losses/qf_loss", "eval/return"],
    "key": [0, 1, 0],
    "step": [10, 10, 20],
    "value": [0.5, -150.2, 0.25],
    "wall_time": [1.7e9, 1.7e9 + 1, 1.7e9 + 2],
}


def test_round_trip_and_summaries(client: TestClient) -> None:
    run_id = new_run(client)
    response = post(client, run_id, GOOD)
    assert response.status_code == 200, response.text
    assert response.json() == {"accepted": 3}

    qf = series(client, run_id, "losses/qf_loss")
    assert qf["points"] == 2
    assert qf["x"] == "step"
    assert qf["downsampled"] is False
    assert qf["buckets"]["step"] == [10, 20]
    assert qf["buckets"]["last"] == [0.5, 0.25]
    assert qf["buckets"]["wall_time"] == [1.7e9, 1.7e9 + 2]

    summary = keys_of(client, run_id)
    assert set(summary) == {"losses/qf_loss", "eval/return"}
    assert summary["losses/qf_loss"]["count"] == 2
    assert summary["losses/qf_loss"]["last_step"] == 20
    assert summary["losses/qf_loss"]["last_value"] == 0.25
    assert summary["losses/qf_loss"]["min"] == 0.25
    assert summary["losses/qf_loss"]["max"] == 0.5
    assert summary["eval/return"]["last_value"] == -150.2

    run = client.get(f"/api/runs/{run_id}").json()
    assert run["last_step"] == 20


def test_same_batch_twice_is_counted_once_and_last_write_wins(client: TestClient) -> None:
    run_id = new_run(client)
    assert post(client, run_id, GOOD).status_code == 200
    assert post(client, run_id, GOOD).status_code == 200
    assert series(client, run_id, "losses/qf_loss")["points"] == 2
    assert keys_of(client, run_id)["losses/qf_loss"]["count"] == 2

    rewrite = {"keys": ["losses/qf_loss"], "key": [0], "step": [20], "value": [9.0], "wall_time": [1.8e9]}
    assert post(client, run_id, rewrite).status_code == 200
    qf = series(client, run_id, "losses/qf_loss")
    assert qf["buckets"]["last"] == [0.5, 9.0]
    assert qf["buckets"]["wall_time"][-1] == 1.8e9
    summary = keys_of(client, run_id)["losses/qf_loss"]
    assert summary["count"] == 2
    assert summary["max"] == 9.0
    assert summary["last_value"] == 9.0


def test_repeated_step_inside_one_batch_keeps_the_later_point(client: TestClient) -> None:
    run_id = new_run(client)
    body = {"keys": ["a"], "key": [0, 0, 0], "step": [5, 5, 6], "value": [1.0, 2.0, 3.0]}
    assert post(client, run_id, body).json() == {"accepted": 3}
    a = series(client, run_id, "a")
    assert a["points"] == 2
    assert a["buckets"]["last"] == [2.0, 3.0]


def test_nan_and_infinities_are_stored_and_read_back(client: TestClient) -> None:
    run_id = new_run(client)
    as_strings = {
        "keys": ["q"],
        "key": [0, 0, 0, 0],
        "step": [1, 2, 3, 4],
        "value": [1.0, "NaN", "Infinity", "-Infinity"],
    }
    assert post(client, run_id, as_strings).status_code == 200
    # Python's json writes bare NaN / Infinity tokens; those are accepted too.
    bare = json.dumps({"keys": ["q"], "key": [0, 0], "step": [5, 6], "value": [math.nan, math.inf]}).encode()
    assert b"NaN" in bare
    assert post(client, run_id, bare).status_code == 200

    q = series(client, run_id, "q")
    assert q["buckets"]["last"] == [1.0, "NaN", "Infinity", "-Infinity", "NaN", "Infinity"]
    summary = keys_of(client, run_id)["q"]
    assert summary["nan_count"] == 2
    assert summary["count"] == 6
    assert summary["last_value"] == "Infinity"
    assert summary["min"] == "-Infinity"
    assert summary["max"] == "Infinity"


def test_wall_time_defaults_to_the_server_clock(client: TestClient) -> None:
    run_id = new_run(client)
    assert post(client, run_id, {"keys": ["a"], "key": [0], "step": [0], "value": [1]}).status_code == 200
    wall = series(client, run_id, "a")["buckets"]["wall_time"][0]
    assert wall > 1.6e9


def test_an_empty_batch_is_accepted(client: TestClient) -> None:
    run_id = new_run(client)
    response = post(client, run_id, {"keys": [], "key": [], "step": [], "value": [], "wall_time": []})
    assert response.status_code == 200
    assert response.json() == {"accepted": 0}


BAD_BATCHES = [
    ({"keys": ["a"], "key": [0, 0], "step": [1, 2], "value": [1.0, "oops"]}, "value", 1),
    ({"keys": ["a"], "key": [0, 0], "step": [1, 2], "value": [1.0, {"v": 2.0}]}, "value", 1),
    ({"keys": ["a"], "key": [0, 0], "step": [1, 2], "value": [1.0, "-nan"]}, "value", 1),
    ({"keys": ["a"], "key": [0, 0], "step": [1, 2], "value": [True, 1.0]}, "value", 0),
    ({"keys": ["a"], "key": [0, 0], "step": [1, 2], "value": [1.0, [2.0]]}, "value", 1),
    ({"keys": ["a"], "key": [0, 0, 0], "step": [1, -2, 3], "value": [1, 2, 3]}, "step", 1),
    ({"keys": ["a"], "key": [0, 0], "step": [1, 2.5], "value": [1, 2]}, "step", 1),
    ({"keys": ["a"], "key": [0, 0], "step": [1, "2"], "value": [1, 2]}, "step", 1),
    ({"keys": ["a"], "key": [0, 3], "step": [1, 2], "value": [1, 2]}, "key", 1),
    ({"keys": ["a"], "key": [0, -1], "step": [1, 2], "value": [1, 2]}, "key", 1),
    (
        {"keys": ["a"], "key": [0, 0], "step": [1, 2], "value": [1, 2], "wall_time": [1.7e9, "NaN"]},
        "wall_time",
        1,
    ),
    ({"keys": ["a", 7], "key": [0], "step": [1], "value": [1]}, "keys", 1),
    ({"keys": ["a", "a"], "key": [0], "step": [1], "value": [1]}, "keys", 1),
    ({"keys": [""], "key": [0], "step": [1], "value": [1]}, "keys", 0),
]


@pytest.mark.parametrize(("body", "field", "index"), BAD_BATCHES)
def test_a_bad_point_is_named_and_nothing_of_its_batch_is_stored(
    client: TestClient, body: dict[str, Any], field: str, index: int
) -> None:
    run_id = new_run(client)
    response = post(client, run_id, body)
    assert response.status_code == 422, response.text
    detail = response.json()["detail"]
    assert detail[0]["loc"][-2:] == [field, index]
    assert f"{field}[{index}]" in detail[0]["msg"]
    # The good points before the bad one were not stored either.
    assert keys_of(client, run_id) == {}
    assert client.get(f"/api/runs/{run_id}").json()["last_step"] is None


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ({"keys": ["a"], "key": [0, 0], "step": [1], "value": [1, 2]}, "differ in length"),
        ({"keys": ["a"], "key": [0], "step": [1]}, "'value' is required"),
        ({"keys": ["a"], "key": [0], "step": [1], "value": [1], "values": [1]}, "unknown field 'values'"),
        ({"keys": "a", "key": [0], "step": [1], "value": [1]}, "keys must be a list"),
        ([1, 2, 3], "JSON object"),
    ],
)
def test_malformed_batches_say_what_is_wrong(client: TestClient, body: Any, needle: str) -> None:
    run_id = new_run(client)
    response = post(client, run_id, body)
    assert response.status_code == 422
    assert needle in response.json()["detail"][0]["msg"]
    assert keys_of(client, run_id) == {}


def test_a_body_that_is_not_json_is_refused(client: TestClient) -> None:
    run_id = new_run(client)
    response = post(client, run_id, b'{"keys": [')
    assert response.status_code == 422
    assert "not valid JSON" in response.json()["detail"][0]["msg"]


def test_a_rejected_batch_leaves_earlier_points_untouched(client: TestClient) -> None:
    run_id = new_run(client)
    assert post(client, run_id, GOOD).status_code == 200
    bad = {"keys": ["losses/qf_loss"], "key": [0, 0], "step": [10, 30], "value": [123.0, "bad"]}
    assert post(client, run_id, bad).status_code == 422
    qf = series(client, run_id, "losses/qf_loss")
    assert qf["buckets"]["step"] == [10, 20]
    assert qf["buckets"]["last"] == [0.5, 0.25]


def test_unknown_run_is_404_and_stores_nothing(client: TestClient) -> None:
    response = post(client, 999_999, GOOD)
    assert response.status_code == 404
    assert "999999" in response.json()["detail"]


def test_writes_need_the_token(client: TestClient) -> None:
    run_id = new_run(client)
    response = client.post(f"/api/runs/{run_id}/metrics", json=GOOD)
    assert response.status_code == 401
    assert keys_of(client, run_id) == {}


def test_a_body_over_the_limit_is_413(client: TestClient) -> None:
    run_id = new_run(client)
    limit = client.app.state.settings.max_request_bytes  # type: ignore[attr-defined]
    n = limit // 8 + 1000
    body = json.dumps({"keys": ["a"], "key": [0] * n, "step": list(range(n)), "value": [0.0] * n}).encode()
    assert len(body) > limit
    assert post(client, run_id, body).status_code == 413

    def chunked() -> Any:
        # No Content-Length: the limit must hold on the bytes actually read.
        for start in range(0, len(body), 1 << 20):
            yield body[start : start + (1 << 20)]

    headers = {**client.auth_headers, "Content-Type": "application/json"}  # type: ignore[attr-defined]
    response = client.post(f"/api/runs/{run_id}/metrics", content=chunked(), headers=headers)
    assert response.status_code == 413
    assert keys_of(client, run_id) == {}


def test_listeners_see_each_stored_batch_and_cannot_lose_it(client: TestClient) -> None:
    run_id = new_run(client)
    seen: list[tuple[int, dict[str, tuple[list[int], list[float]]]]] = []

    def record(_session: Any, rid: int, points: Any) -> None:
        seen.append((rid, {k: (s.tolist(), v.tolist()) for k, (s, v, _walls) in points.items()}))

    def explode(_session: Any, _rid: int, _points: Any) -> None:
        raise RuntimeError("a detector bug")

    hooks = client.app.state.after_store  # type: ignore[attr-defined]
    hooks.extend([explode, record])
    try:
        body = {"keys": ["b", "a"], "key": [1, 0, 1], "step": [20, 10, 10], "value": [2.0, 5.0, 1.0]}
        assert post(client, run_id, body).status_code == 200
    finally:
        hooks.remove(explode)
        hooks.remove(record)
    assert seen == [(run_id, {"a": ([10, 20], [1.0, 2.0]), "b": ([10], [5.0])})]
    assert keys_of(client, run_id)["a"]["count"] == 2
