"""Ingest hardening: bad key names are a 422 naming the index (never a 500), every spelling of a non-finite
value is a point, and a big batch is stored in slices that a heartbeat can get between."""

from __future__ import annotations

import json
import math
import re
import threading
import time
from datetime import datetime
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from server.db import FairLock
from server.models import Job

# Each database test runs on SQLite and on PostgreSQL (see tests/conftest.py).
pytestmark = pytest.mark.backends

CONFIG: dict[str, Any] = {"algo": "ppo", "env": {"id": "CartPole-v1"}, "total_timesteps": 2000}


def new_run(client: TestClient) -> int:
    response = client.post("/api/runs", json={"project": "hardening"}, headers=client.auth_headers)  # type: ignore[attr-defined]
    assert response.status_code == 201, response.text
    return int(response.json()["id"])


def post(client: TestClient, run_id: int, body: Any) -> Any:
    """POST a batch: a dict is encoded by the stdlib, which writes a lone surrogate as its \\uD800 escape."""
    content = body if isinstance(body, bytes) else json.dumps(body).encode()
    headers = {**client.auth_headers, "Content-Type": "application/json"}  # type: ignore[attr-defined]
    return client.post(f"/api/runs/{run_id}/metrics", content=content, headers=headers)


def stored_keys(client: TestClient, run_id: int) -> dict[str, dict[str, Any]]:
    return {k["key"]: k for k in client.get(f"/api/runs/{run_id}/metrics/keys").json()["keys"]}


@pytest.mark.parametrize(
    ("name", "needle"),
    [
        ("loss\ud800", "lone UTF-16 surrogate (U+D800 at position 4)"),
        ("\udfffq", "lone UTF-16 surrogate (U+DFFF at position 0)"),
        ("a\x00b", "control character (U+0000 at position 1)"),
        ("eval/return\n", "control character (U+000A at position 11)"),
        ("x\x9by", "control character (U+009B at position 1)"),
    ],
)
def test_a_key_that_is_not_printable_text_is_422_naming_its_index_not_500(
    client: TestClient, name: str, needle: str
) -> None:
    run_id = new_run(client)
    body = {"keys": ["ok", name], "key": [0, 1, 0], "step": [1, 1, 2], "value": [1.0, 2.0, 3.0]}
    response = post(client, run_id, body)
    assert response.status_code == 422, response.text
    detail = response.json()["detail"][0]
    assert detail["loc"] == ["body", "keys", 1]
    assert "keys[1]" in detail["msg"]
    assert needle in detail["msg"]
    assert stored_keys(client, run_id) == {}
    # The server is fine afterwards: the same batch without the bad key goes in.
    good = {"keys": ["ok"], "key": [0, 0], "step": [1, 2], "value": [1.0, 3.0]}
    assert post(client, run_id, good).json() == {"accepted": 2}


def test_the_openapi_key_pattern_accepts_exactly_the_names_ingest_accepts(client: TestClient) -> None:
    schema = client.get("/openapi.json").json()
    body = schema["paths"]["/api/runs/{run_id}/metrics"]["post"]["requestBody"]["content"]["application/json"]
    pattern = body["schema"]["properties"]["keys"]["items"]["pattern"]
    run_id = new_run(client)
    names = ["a", "eval/return", "a b", "é/🙂", " a", "a ", "\ufeffa", "a\u3000", "a\x7f", "a\ud800", "a\n"]
    for name in names:
        accepted = post(client, run_id, {"keys": [name], "key": [0], "step": [1], "value": [1]}).status_code
        assert (accepted == 200) == bool(re.fullmatch(pattern, name)), name


def test_null_and_every_spelling_of_nan_and_infinity_are_points_not_a_rejected_batch(
    client: TestClient,
) -> None:
    run_id = new_run(client)
    seen: list[np.ndarray] = []

    def watch(_session: Any, _rid: int, points: Any) -> None:
        seen.append(points["q"][1].copy())  # (steps, values, wall times)

    spelled = [None, "nan", "NAN", "NaN", "inf", "-INF", "Infinity", "-infinity", "iNfInItY", 1.5]
    body = {"keys": ["q"], "key": [0] * len(spelled), "step": list(range(len(spelled))), "value": spelled}
    client.app.state.after_store.append(watch)  # type: ignore[attr-defined]
    try:
        response = post(client, run_id, body)
    finally:
        client.app.state.after_store.remove(watch)  # type: ignore[attr-defined]
    assert response.status_code == 200, response.text
    assert response.json() == {"accepted": len(spelled)}
    stored = client.get(f"/api/runs/{run_id}/metrics", params={"key": "q"}).json()["buckets"]["last"]
    assert stored == ["NaN"] * 4 + ["Infinity", "-Infinity", "Infinity", "-Infinity", "Infinity", 1.5]
    summary = stored_keys(client, run_id)["q"]
    assert summary["count"] == len(spelled)
    assert summary["nan_count"] == 4
    # What the collapse detectors are fed: null is a NaN like any other.
    (values,) = seen
    assert np.isnan(values[:4]).all()
    assert math.isinf(values[4])
    assert values[-1] == 1.5


def test_only_the_spellings_of_nan_and_infinity_may_be_strings(client: TestClient) -> None:
    run_id = new_run(client)
    response = post(client, run_id, {"keys": ["q"], "key": [0, 0], "step": [1, 2], "value": ["nan", "nope"]})
    assert response.status_code == 422
    assert response.json()["detail"][0]["loc"] == ["body", "value", 1]
    assert stored_keys(client, run_id) == {}


def _wait_for(condition: Any, what: str, timeout: float = 60.0) -> None:
    """Wait until condition() holds; a safety net against a hang, not a timing assertion."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"gave up waiting for {what}")
        time.sleep(0.005)


def test_a_heartbeat_waits_for_one_slice_of_a_big_ingest_never_for_the_whole_batch(
    client: TestClient,
) -> None:
    app: Any = client.app
    app.state.settings.ingest_slice_points = 1_000
    lock = app.state.db.write_lock
    job = client.post("/api/jobs", json={"config": CONFIG}, headers=client.auth_headers).json()["jobs"][0]  # type: ignore[attr-defined]
    claimed = client.post("/api/workers/claim", json={"worker_id": "w1"}, headers=client.auth_headers)  # type: ignore[attr-defined]
    assert claimed.status_code == 200
    run_id = new_run(client)
    n = 10_000
    body = {
        "keys": ["losses/a", "losses/b"],
        "key": [i % 2 for i in range(n)],
        "step": [i // 2 for i in range(n)],
        "value": [float(i) for i in range(n)],
    }
    # Each slice is its own write transaction; inside it, note the job's lease as that transaction sees it.
    leases: list[Any] = []
    first_slice = threading.Event()

    def each_slice(session: Any, rid: int, _points: Any) -> None:
        if rid != run_id:
            return
        leases.append(session.execute(select(Job.lease_expires_at).where(Job.id == job["id"])).scalar_one())
        if len(leases) == 1:
            first_slice.set()
            # Hold the first slice until the heartbeat is queued for the write lock behind it.
            _wait_for(lambda: lock.waiting >= 1, "the heartbeat to queue for the write lock")

    beat: dict[str, Any] = {}

    def heartbeat() -> None:
        first_slice.wait(60)
        beat["response"] = client.post(
            "/api/workers/heartbeat",
            json={"worker_id": "w1", "job_id": job["id"]},
            headers=client.auth_headers,  # type: ignore[attr-defined]
        )

    app.state.after_store.append(each_slice)
    beater = threading.Thread(target=heartbeat)
    beater.start()
    try:
        response = post(client, run_id, body)
    finally:
        app.state.after_store.remove(each_slice)
        beater.join(60)
    assert response.status_code == 200
    assert response.json() == {"accepted": n}
    assert beat["response"].status_code == 200
    renewed = client.get(f"/api/jobs/{job['id']}").json()["lease_expires_at"]

    # Ten slices, ten transactions; the heartbeat's renewal committed right after the first one, so the
    # second slice already sees it: a writer waits for one slice, not for the batch.
    assert len(leases) == n // 1_000
    assert leases[1] != leases[0]
    assert len(set(leases[1:])) == 1
    assert leases[1] == datetime.fromisoformat(renewed.replace("Z", "+00:00"))
    # Slicing changed nothing about what is stored.
    summary = stored_keys(client, run_id)
    assert summary["losses/a"]["count"] == n // 2
    assert summary["losses/b"]["count"] == n // 2
    assert summary["losses/b"]["last_value"] == float(n - 1)


def test_a_sliced_batch_keeps_last_write_wins_across_slices_and_validates_whole_first(
    client: TestClient,
) -> None:
    app: Any = client.app
    app.state.settings.ingest_slice_points = 3
    run_id = new_run(client)
    # Step 1 of "a" is written in the first slice and again in the third: the later point wins.
    body = {"keys": ["a"], "key": [0] * 7, "step": [1, 2, 3, 4, 5, 1, 6], "value": [1, 2, 3, 4, 5, 9, 6]}
    assert post(client, run_id, body).json() == {"accepted": 7}
    a = client.get(f"/api/runs/{run_id}/metrics", params={"key": "a"}).json()
    assert a["buckets"]["step"] == [1, 2, 3, 4, 5, 6]
    assert a["buckets"]["last"] == [9, 2, 3, 4, 5, 6]
    assert stored_keys(client, run_id)["a"]["count"] == 6
    # A bad point in the last slice: nothing of the batch is stored, not even the first slices.
    bad = {"keys": ["b"], "key": [0] * 7, "step": list(range(7)), "value": [1, 2, 3, 4, 5, 6, "x"]}
    response = post(client, run_id, bad)
    assert response.status_code == 422
    assert response.json()["detail"][0]["loc"] == ["body", "value", 6]
    assert "b" not in stored_keys(client, run_id)


def test_the_write_lock_goes_to_the_longest_waiter_not_back_to_the_thread_that_released_it() -> None:
    lock = FairLock()
    order: list[str] = []

    def waiter(name: str) -> None:
        with lock:
            order.append(name)

    lock.acquire()
    threads = [threading.Thread(target=waiter, args=(name,)) for name in ("heartbeat", "claim")]
    for queued, thread in enumerate(threads, start=1):
        thread.start()
        _wait_for(lambda queued=queued: lock.waiting == queued, "the waiter to queue")
    lock.release()
    with lock:  # the next slice of a big ingest: it asks at once, and still comes after both
        order.append("next slice")
    for thread in threads:
        thread.join(30)
    assert order == ["heartbeat", "claim", "next slice"]
