"""Integers beyond 64 bits are a 422 naming the field, on every id in paths, queries and bodies (issue 12, item 4).

SQLite's driver cannot even bind such a number (OverflowError), which used to surface as a 500. Also here:
after a 500 the server says `Connection: close`, so a keep-alive client does not fail its next request on
a socket the server has already dropped.
"""

from __future__ import annotations

import http.client
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
import uvicorn
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import Settings
from tests.conftest import free_port

HUGE = 99999999999999999999  # > 2**64
CONFIG: dict[str, Any] = {"algo": "ppo", "env": {"id": "CartPole-v1"}, "total_timesteps": 2000}


def _id_params(client: TestClient) -> list[tuple[str, str, str, str]]:
    """(method, path template, param location, param name) of every integer id-like parameter in the API."""
    found = []
    for path, operations in client.get("/openapi.json").json()["paths"].items():
        for method, op in operations.items():
            for param in op.get("parameters", []):
                schema = param.get("schema", {})
                types = {schema.get("type")} | {s.get("type") for s in schema.get("anyOf", [])}
                name = param["name"]
                if "integer" in types and (param["in"] == "path" or name.endswith("id") or name == "offset"):
                    found.append((method.upper(), path, param["in"], name))
    return found


def _request(method: str, template: str, where: str, name: str) -> tuple[str, dict[str, Any]]:
    path = template
    for segment in template.split("/"):
        if segment.startswith("{"):
            value = str(HUGE) if (where == "path" and segment == "{" + name + "}") else "1"
            path = path.replace(segment, value if segment.endswith("id}") else "x")
    query = {name: str(HUGE)} if where == "query" else {}
    if template.endswith("/metrics") and method == "GET":
        query["key"] = "a"
    return path, query


def test_every_id_parameter_beyond_64_bits_is_a_422_naming_it(
    client: TestClient, auth_headers: dict[str, str]
) -> None:
    params = _id_params(client)
    names = {(where, name) for _, _, where, name in params}
    # The sweep must see the ids the issue names, or it proves nothing.
    assert {("path", "run_id"), ("path", "job_id"), ("query", "run_id"), ("query", "after_id")} <= names
    for method, template, where, name in params:
        path, query = _request(method, template, where, name)
        body: dict[str, Any] | None = {} if method == "POST" else None
        r = client.request(method, path, params=query, json=body, headers=auth_headers)
        assert r.status_code == 422, (method, path, query, r.status_code, r.text[:200])
        assert [where, name] in [e["loc"] for e in r.json()["detail"]], (method, path, r.text[:300])


@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("GET", f"/api/runs?ids=1,{HUGE}"),
        ("GET", f"/api/compare?run_ids={HUGE}&metric=a"),
        ("GET", f"/runs/{HUGE}"),
    ],
)
def test_ids_in_lists_and_pages_beyond_64_bits_are_a_4xx(client: TestClient, method: str, path: str) -> None:
    r = client.request(method, path)
    assert r.status_code == 422, r.text
    assert "run_id" in r.text or "ids" in r.text


@pytest.mark.parametrize(
    ("path", "body", "loc"),
    [
        ("/api/workers/claim", {"worker_id": "w", "pid": HUGE}, ["body", "pid"]),
        ("/api/workers/claim", {"worker_id": "w", "pid": False}, ["body", "pid"]),
        ("/api/workers/heartbeat", {"worker_id": "w", "job_id": HUGE}, ["body", "job_id"]),
        ("/api/workers/heartbeat", {"worker_id": "w", "job_id": 1, "step": HUGE}, ["body", "step"]),
        ("/api/runs/1/checkpoints", {"step": HUGE, "path": "ckpt.pt"}, ["body", "step"]),
        ("/api/jobs", {"config": {**CONFIG, "total_timesteps": HUGE}}, ["body", "config", "total_timesteps"]),
        ("/api/jobs", {"config": {**CONFIG, "seed": HUGE}}, ["body", "config", "seed"]),
        ("/api/jobs", {"config": CONFIG, "seeds": [1, HUGE]}, ["body", "seeds", 1]),
        ("/api/jobs", {"config": {**CONFIG, "resume_from": str(HUGE)}}, ["body", "config", "resume_from"]),
        (
            "/api/jobs",
            {"config": {**CONFIG, "resume_from": f"checkpoint:{HUGE}"}},
            ["body", "config", "resume_from"],
        ),
    ],
)
def test_body_integers_beyond_64_bits_are_a_422_naming_the_field(
    client: TestClient, auth_headers: dict[str, str], path: str, body: dict[str, Any], loc: list[Any]
) -> None:
    if path.startswith("/api/runs/1/"):
        assert client.post("/api/runs", json={"project": "p"}, headers=auth_headers).status_code == 201
    r = client.post(path, json=body, headers=auth_headers)
    assert r.status_code == 422, r.text
    assert loc in [e["loc"] for e in r.json()["detail"]], r.text
    assert client.get("/api/jobs").json()["total"] == 0


@pytest.fixture
def served_app(settings: Settings) -> Iterator[tuple[str, int]]:
    """The real app under uvicorn on loopback, with one extra route that fails as a server bug would."""
    app = create_app(settings)

    def broken() -> None:
        raise RuntimeError("a bug")

    app.add_api_route("/api/test-broken", broken, methods=["GET"])
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="critical"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    for _ in range(600):  # a readiness wait, polled a bounded number of times (no timing is asserted)
        if server.started:
            break
        time.sleep(0.05)
    else:
        pytest.fail("uvicorn did not start")
    yield "127.0.0.1", port
    server.should_exit = True
    thread.join(timeout=10)


def test_a_500_says_connection_close_and_the_next_request_succeeds(served_app: tuple[str, int]) -> None:
    host, port = served_app
    conn = http.client.HTTPConnection(host, port, timeout=10)
    conn.request("GET", "/api/health")
    first = conn.getresponse()
    first.read()
    assert first.status == 200
    assert first.getheader("connection", "").lower() != "close"
    conn.request("GET", "/api/test-broken")
    broken = conn.getresponse()
    body = broken.read()
    assert broken.status == 500
    assert broken.getheader("connection", "").lower() == "close", broken.getheaders()
    assert b"internal server error" in body
    # http.client honours the header: the next request opens a new connection and succeeds.
    conn.request("GET", "/api/health")
    again = conn.getresponse()
    assert again.status == 200, again.read()
    conn.close()
