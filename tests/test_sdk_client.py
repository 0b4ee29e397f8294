"""CanaryClient against an injected transport: error classes, NaN encoding, request shapes."""

from __future__ import annotations

import json
import math
import os
import socket
from typing import Any

import httpx
import pytest

from canary import client, nonfinite
from canary.client import CanaryClient
from canary.errors import CanaryError, LeaseLost, ServerError, ServerUnavailable
from canary.nonfinite import decode_nonfinite, dumps, encode_nonfinite, spell


def make_client(handler: Any, token: str | None = "tok") -> CanaryClient:
    return CanaryClient("http://canary.test/", token, transport=httpx.MockTransport(handler))


def test_nonfinite_round_trip() -> None:
    body = {"value": [1.0, math.nan, math.inf, -math.inf], "nested": {"x": (math.nan,)}}
    wire = json.loads(dumps(body))
    assert wire == {"value": [1.0, "NaN", "Infinity", "-Infinity"], "nested": {"x": ["NaN"]}}
    back = decode_nonfinite(wire)
    assert back["value"][0] == 1.0
    assert math.isnan(back["value"][1])
    assert back["value"][2] == math.inf
    assert back["value"][3] == -math.inf
    assert encode_nonfinite("NaN") == "NaN"  # strings are left as they are
    assert [spell(v) for v in (0.25, math.nan, math.inf, -math.inf)] == [0.25, "NaN", "Infinity", "-Infinity"]


def test_the_client_uses_the_one_nonfinite_codec() -> None:
    """canary.client's codec names (where scripts first imported them) are canary.nonfinite's, not copies."""
    for name in ("encode_nonfinite", "decode_nonfinite", "dumps"):
        assert getattr(client, name) is getattr(nonfinite, name), name


def test_log_metrics_sends_columnar_body_with_token() -> None:
    seen: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        return httpx.Response(200, json={"accepted": 3})

    client = make_client(handler)
    batch = {
        "keys": ["a", "b"],
        "key": [0, 1, 0],
        "step": [1, 1, 2],
        "value": [0.5, math.nan, 2.0],
        "wall_time": [1.0, 1.0, 2.0],
    }
    assert client.log_metrics(7, batch) == 3
    request = seen[0]
    assert request.method == "POST"
    assert request.url.path == "/api/runs/7/metrics"
    assert request.headers["Authorization"] == "Bearer tok"
    assert json.loads(request.content)["value"] == [0.5, "NaN", 2.0]


def test_4xx_raises_server_error_with_detail() -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        detail = [{"loc": ["body", "config", "algo"], "msg": "Input should be 'sac' or 'ppo'", "type": "x"}]
        return httpx.Response(422, json={"detail": detail})

    with pytest.raises(ServerError) as info:
        make_client(handler).submit_jobs({"algo": "dqn"})
    assert info.value.status == 422
    assert "config.algo" in str(info.value)
    assert "'sac' or 'ppo'" in str(info.value)
    assert not isinstance(info.value, ServerUnavailable)


def test_401_hints_at_the_token() -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        return httpx.Response(401, json={"detail": "missing or wrong bearer token"})

    with pytest.raises(ServerError, match="CANARY_TOKEN"):
        make_client(handler, token=None).create_run("p")


@pytest.mark.parametrize("status", [429, 500, 502, 503, 504])
def test_5xx_and_429_are_retryable(status: int) -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        return httpx.Response(status, text="busy", headers={"Retry-After": "3"})

    with pytest.raises(ServerUnavailable) as info:
        make_client(handler).health()
    assert info.value.status == status
    assert info.value.retry_after == 3.0


def test_connection_failure_and_timeout_are_retryable() -> None:
    def refuse(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("connection refused", request=request)

    def slow(request: httpx.Request) -> httpx.Response:
        raise httpx.ReadTimeout("timed out", request=request)

    with pytest.raises(ServerUnavailable, match="cannot reach"):
        make_client(refuse).health()
    with pytest.raises(ServerUnavailable, match="timed out"):
        make_client(slow).health()


def test_claim_returns_none_on_204_and_the_job_otherwise() -> None:
    answers = [httpx.Response(204), httpx.Response(200, json={"job": {"id": 4, "run_id": 9}})]

    def handler(request: httpx.Request) -> httpx.Response:
        assert json.loads(request.content) == {
            "worker_id": "w1",
            "lease_seconds": 30,
            "host": socket.gethostname(),
            "pid": os.getpid(),
        }
        return answers.pop(0)

    client = make_client(handler)
    assert client.claim("w1", lease_seconds=30) is None
    assert client.claim("w1", lease_seconds=30) == {"id": 4, "run_id": 9}


def test_heartbeat_409_is_lease_lost() -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        return httpx.Response(409, json={"detail": "lease lost"})

    with pytest.raises(LeaseLost) as info:
        make_client(handler).heartbeat("w1", 3, step=100)
    assert info.value.status == 409
    assert isinstance(info.value, ServerError)


def test_series_and_summary_decode_nonfinite() -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        if request.url.path == "/api/runs/2/metrics":
            assert request.url.params["key"] == "NaN"
            assert "max_points" not in request.url.params
            return httpx.Response(200, json={"key": "NaN", "x": [1, 2], "value": ["NaN", 1.5]})
        return httpx.Response(200, json={"id": 2, "name": "NaN", "summary": {"loss": "Infinity"}})

    client = make_client(handler)
    series = client.get_series(2, "NaN")
    assert series["key"] == "NaN"
    assert math.isnan(series["value"][0])
    assert series["value"][1] == 1.5
    run = client.get_run(2)
    assert run["name"] == "NaN"
    assert run["summary"]["loss"] == math.inf


def test_list_answers_bare_or_wrapped() -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        if request.url.path == "/api/runs":
            assert dict(request.url.params) == {"status": "running"}
            return httpx.Response(200, json={"runs": [{"id": 1}], "total": 1})
        return httpx.Response(200, json=[{"id": "w"}])

    client = make_client(handler)
    assert client.list_runs(status="running", group=None) == [{"id": 1}]
    assert client.list_workers() == [{"id": "w"}]


def test_bad_arguments_are_named() -> None:
    with pytest.raises(CanaryError, match="must start with http"):
        CanaryClient("localhost:8000")
    client = make_client(lambda r: httpx.Response(200, json={}))
    with pytest.raises(CanaryError, match="job status"):
        client.complete_job(1, "w", "done")
    with pytest.raises(CanaryError, match="x must be"):
        client.get_series(1, "k", x="time")


def test_non_json_answer_is_a_clear_error() -> None:
    client = make_client(lambda r: httpx.Response(200, text="<html>hello</html>"))
    with pytest.raises(CanaryError, match="not JSON"):
        client.health()
