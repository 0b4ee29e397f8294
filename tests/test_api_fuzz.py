"""Schemathesis over the whole API with every check: no 5xx, and every answer is one the OpenAPI document states.

The fuzzer runs in process against `create_app` on a fresh migrated database (SQLite, and PostgreSQL too
under `make test`), through the ASGI app (no socket), with the write token for the operations that declare
it. It runs the phases `st run` runs (the
schema's examples, coverage of each parameter's edges, random fuzzing, and stateful sequences that follow
the links between operations) with a fixed seed, so a failure reproduces. The default run draws a modest
number of examples per operation; `make test-slow` runs the long one. On PostgreSQL the default run leaves the
coverage phase of the three largest request bodies (a run config, a sweep spec, a metric batch: two thirds of
the fuzzer's time) to the SQLite run: the same pydantic models decide those edge cases on both backends before
anything is stored. Their examples, random fuzzing and stateful sequences still run on PostgreSQL, the largest
values they let through to a column are stored there by
test_the_largest_values_the_bodies_allow_are_stored_on_every_backend, and the long run covers them in full.

Below the fuzzer are the regression tests of what it found, one per fix.
"""

from __future__ import annotations

import json
import re
import sys
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest
import schemathesis
from fastapi import FastAPI
from fastapi.testclient import TestClient
from hypothesis import given
from hypothesis import settings as draws
from hypothesis import strategies as st
from schemathesis.engine import Status, events, from_schema
from schemathesis.python import asgi

from server.app import create_app
from server.routers.jobs import split_csv
from server.schemas import ID_LIST_PATTERN, ID_MAX, NOT_BLANK, csv_of
from server.services.runs import RUN_STATUSES
from server.settings import Settings

TOKEN = "test-token-0123456789"
SEED = 20240517
# Every check Schemathesis 4 has. max_response_time needs a limit, which a test never asserts.
ALL_CHECKS = (
    "not_a_server_error",
    "status_code_conformance",
    "content_type_conformance",
    "response_headers_conformance",
    "response_schema_conformance",
    "negative_data_rejection",
    "positive_data_acceptance",
    "missing_required_header",
    "unsupported_method",
    "allow_header_conformance",
    "use_after_free",
    "ensure_resource_availability",
    "ignored_auth",
    "object_level_authorization",
)
# positive_data_acceptance expects a 2xx (or 401/403/404/409/429) for every request the schema allows. These
# operations also refuse, with a 422 that names the field, requests no JSON Schema can tell from good ones;
# every other status stays checked there, and every other check stays on.
SCHEMA_CANNOT_SAY = ["2xx", "3xx", "401", "403", "404", "409", "422", "429"]
POSITIVE_422 = {
    # A run config names an env the server must find installed (a Gymnasium id, a ManiSkill task with its
    # assets, a module the settings allow), webhooks whose addresses DNS must resolve to public ones, and a
    # resume_from run that must exist: checked on submission, not expressible in the schema.
    ("POST", "/api/jobs"),
    # A batch is columns of one length whose key indices point into `keys`: cross-field rules.
    ("POST", "/api/runs/{run_id}/metrics"),
    # center=iqm with band=t95 is refused (a t interval is the mean's), as is a bootstrap over the cost
    # budget and a group_by path or metric no selected run has: rules across parameters and stored data.
    ("GET", "/api/compare"),
    # The name's pattern ends in `$`, which Hypothesis reads as Python does (a match may end before a final
    # newline), so it draws "x.rrd\n" as valid; JSON Schema's `$` and the server both refuse it.
    ("POST", "/api/runs/{run_id}/recordings/{name}/viewer"),
    # A sweep's parameter paths and values must each make a valid run config when applied to its base, and
    # its budget must hold its grid: rules across the spec and the run config's own.
    ("POST", "/api/sweeps"),
}
# The alert stream never ends by itself; without alerts to send, each request lasts until this timeout. The
# response's start (the token check, a run_id's lookup) must come within it too: at 0.5 s a loaded 2-core machine
# missed that on PostgreSQL in two of about eight fresh-clone runs (a ReadTimeout before any byte); each 0.5 s
# more costs this test about 15 s per backend.
STREAM_TIMEOUT_S = 1.0
# The bodies whose coverage phase (every edge of every field, well over 2,000 requests) is most of a run's
# time. Their fields are checked by pydantic and cross-field rules before any row is written, the same on
# every backend, so the default PostgreSQL run skips only that phase of theirs (see the module docstring).
COVERAGE_ON_SQLITE_ONLY = {
    ("POST", "/api/jobs"),
    ("POST", "/api/sweeps"),
    ("POST", "/api/runs/{run_id}/metrics"),
}


def fuzz_config(
    max_examples: int, *, skip_coverage_of: frozenset[tuple[str, str]] = frozenset()
) -> schemathesis.Config:
    """Every check and phase, a fixed seed, the token for the operations that declare it, no run cache kept.

    `skip_coverage_of` names (method, path) operations whose coverage phase is left out (their other phases run).
    """
    operations: list[dict[str, Any]] = [
        {
            "include-method": method,
            "include-path": path,
            "checks": {"positive_data_acceptance": {"expected-statuses": SCHEMA_CANNOT_SAY}},
            "phases": {"coverage": {"enabled": (method, path) not in skip_coverage_of}},
        }
        for method, path in sorted(POSITIVE_422)
    ]
    operations += [
        {"include-method": method, "include-path": path, "phases": {"coverage": {"enabled": False}}}
        for method, path in sorted(skip_coverage_of - POSITIVE_422)
    ]
    operations.append({"include-path": "/api/alerts/stream", "request-timeout": STREAM_TIMEOUT_S})
    return schemathesis.Config.from_dict(
        {
            "seed": SEED,
            "cache": {"enabled": False},
            "auth": {"openapi": {"token": {"bearer": TOKEN}}},
            "request-timeout": 30,
            "max-stream-events": 2,
            "generation": {"max-examples": max_examples, "deterministic": True, "database": "none"},
            "checks": {name: {"enabled": True} for name in ALL_CHECKS},
            "operations": operations,
        }
    )


@dataclass
class FuzzReport:
    """What one fuzzer run did and what it found."""

    operations: set[str] = field(default_factory=set)
    examples: int = 0
    failures: Counter[str] = field(default_factory=Counter)
    details: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)

    def describe(self) -> str:
        lines = [
            f"{len(self.operations)} operations, {self.examples} requests; failures by check: {dict(self.failures)}"
        ]
        return "\n".join(lines + self.details[:40] + self.errors[:20])


def _request_text(recorder: Any, case_id: str) -> str:
    interaction = recorder.interactions.get(case_id)
    if interaction is None:
        return "(no request recorded)"
    request, response = interaction.request, interaction.response
    body = (request.body or b"")[:300]
    answer = (
        f"{response.status_code} {(response.content or b'')[:300]!r}"
        if response is not None
        else "no response"
    )
    return f"{request.method} {request.uri} body={body!r} -> {answer}"


def run_fuzzer(
    app: FastAPI, *, max_examples: int, skip_coverage_of: frozenset[tuple[str, str]] = frozenset()
) -> FuzzReport:
    """Schemathesis's engine over the app's OpenAPI document, as `st run` would; the findings, not an exception."""
    config = fuzz_config(max_examples, skip_coverage_of=skip_coverage_of)
    schema = schemathesis.openapi.from_asgi("/openapi.json", app, config=config)
    report = FuzzReport()
    for event in from_schema(schema).execute():
        if isinstance(event, events.ScenarioFinished):
            recorder = event.recorder
            report.operations.add(recorder.label)
            report.examples += len(recorder.interactions)
            for case_id, checks in recorder.checks.items():
                for check in checks:
                    if check.status == Status.FAILURE:
                        report.failures[check.name] += 1
                        failure = check.failure_info.failure if check.failure_info else None
                        title = getattr(failure, "title", "")
                        report.details.append(
                            f"[{check.name}] {recorder.label}: {title}\n    {_request_text(recorder, case_id)}"
                        )
        elif isinstance(event, events.NonFatalError):
            report.errors.append(f"[error] {event.label}: {event.value!r}"[:500])
        elif isinstance(event, events.FatalError):
            report.errors.append(f"[fatal] {event.exception!r}"[:500])
        elif isinstance(event, events.EngineFinished):
            for failure in event.failures:  # checks that run once over the whole run
                report.failures[type(failure).__name__] += 1
                report.details.append(f"[run] {failure.title}: {failure.message[:300]}")
    return report


@pytest.fixture
def fuzz_app(settings: Settings) -> Iterator[FastAPI]:
    """The app on a fresh database; its lifespan (started by Schemathesis) is stopped, viewers included, after."""
    assert settings.token == TOKEN
    app = create_app(settings)
    yield app
    asgi.shutdown_lifespans()


def documented_operations(app: FastAPI) -> set[str]:
    methods = ("get", "put", "post", "delete", "patch")
    return {
        f"{m.upper()} {path}" for path, item in app.openapi()["paths"].items() for m in item if m in methods
    }


def assert_clean(app: FastAPI, report: FuzzReport) -> None:
    print(report.describe())  # noqa: T201 (the counts, in the test's output when run with -s)
    assert not report.errors, report.describe()
    assert not report.failures, report.describe()
    # Every operation was exercised (a skipped one would pass silently).
    assert documented_operations(app) <= report.operations, report.describe()


# On PostgreSQL too: it refuses values SQLite stores (ids beyond 32 bits were 500s there only).
@pytest.mark.backends
def test_every_operation_answers_as_its_openapi_document_says(fuzz_app: FastAPI, backend: str) -> None:
    skipped = frozenset(COVERAGE_ON_SQLITE_ONLY) if backend == "postgres" else frozenset()
    assert_clean(fuzz_app, run_fuzzer(fuzz_app, max_examples=10, skip_coverage_of=skipped))


@pytest.mark.slow
@pytest.mark.backends
def test_every_operation_answers_as_its_openapi_document_says_at_length(fuzz_app: FastAPI) -> None:
    assert_clean(fuzz_app, run_fuzzer(fuzz_app, max_examples=100))


# -- regression tests of what the fuzzer found ---------------------------------------------------------


def test_a_405_names_every_method_the_path_answers(client: TestClient) -> None:
    # GET and POST /api/jobs are two routes; each 405 used to advertise only the first one's method.
    for path, methods in [
        ("/api/jobs", "GET, POST"),
        ("/api/runs", "GET, POST"),
        ("/api/runs/1/metrics", "GET, POST"),
    ]:
        answer = client.request("OPTIONS", path)
        assert answer.status_code == 405
        assert answer.headers["allow"] == methods
    assert client.request("PATCH", "/api/runs/1/checkpoints").headers["allow"] == "GET, POST"


def test_the_alert_stream_of_an_unknown_run_is_a_404_before_it_starts(client: TestClient) -> None:
    # The run used to be looked up inside the stream, after the 200 had gone out, so the error broke it.
    answer = client.get("/api/alerts/stream", params={"run_id": 4242, "after_id": 0, "max_events": 1})
    assert answer.status_code == 404
    assert answer.json() == {"detail": "run 4242 not found"}


def test_a_body_that_is_not_utf8_is_a_422_naming_the_body(client: TestClient) -> None:
    answer = client.post(
        "/api/jobs",
        content=b"\xf1LJ\xe1\xc3iI",
        headers={**client.auth_headers, "Content-Type": "application/json"},  # type: ignore[attr-defined]
    )
    assert answer.status_code == 422
    (error,) = answer.json()["detail"]
    assert error["loc"] == ["body"]
    assert "not UTF-8" in error["msg"]


def test_a_missing_required_parameter_is_named(client: TestClient) -> None:
    # Compare's metric is optional (it picks one the runs log); a series read still needs its key.
    answer = client.get("/api/runs/1/metrics")
    assert answer.status_code == 422
    (error,) = answer.json()["detail"]
    assert error["loc"] == ["query", "key"]
    assert error["msg"] == "key is required"


@pytest.mark.parametrize("ids", ["\u0663", "+1", "1_0", "\u00b2"])
def test_run_ids_are_plain_decimal_digits(client: TestClient, ids: str) -> None:
    # int() reads "+1", "1_0" and Arabic-Indic digits as ids, which the documented pattern does not allow.
    answer = client.get("/api/runs", params={"ids": ids})
    assert answer.status_code == 422
    assert answer.json()["detail"][0]["loc"] == ["query", "ids"]


def test_request_bodies_take_only_the_json_types_their_schema_states(client: TestClient) -> None:
    auth = client.auth_headers  # type: ignore[attr-defined]
    run_id = client.post("/api/runs", json={"project": "p"}, headers=auth).json()["id"]
    checkpoint = {"step": 0, "path": "ckpt.pt", "healthy": 0}
    # pydantic's lax mode took 0 as false and "5" as 5; the schema says boolean and integer.
    answer = client.post(f"/api/runs/{run_id}/checkpoints", json=checkpoint, headers=auth)
    assert answer.status_code == 422
    assert answer.json()["detail"][0]["loc"] == ["body", "healthy"]
    claim = client.post("/api/workers/claim", json={"worker_id": "w", "pid": False}, headers=auth)
    assert claim.status_code == 422
    # 5e-324 s is a positive number, and a lease that lapses before any heartbeat could renew it.
    claim = client.post("/api/workers/claim", json={"worker_id": "w", "lease_seconds": 5e-324}, headers=auth)
    assert claim.status_code == 422
    assert claim.json()["detail"][0]["loc"] == ["body", "lease_seconds"]
    finish = client.post(f"/api/runs/{run_id}/finish", json={"status": "failed", "error": 5}, headers=auth)
    assert finish.status_code == 422
    # An integer is any number without a fraction, as JSON Schema counts: 1.0 names job 1 (none here).
    heartbeat = client.post("/api/workers/heartbeat", json={"worker_id": "w", "job_id": 1.0}, headers=auth)
    assert heartbeat.status_code == 404


def test_a_metric_batch_may_leave_wall_time_null_as_its_schema_says(client: TestClient) -> None:
    auth = client.auth_headers  # type: ignore[attr-defined]
    run_id = client.post("/api/runs", json={"project": "p"}, headers=auth).json()["id"]
    batch = {"keys": ["a"], "key": [0], "step": [1], "value": [0.5], "wall_time": None}
    assert client.post(f"/api/runs/{run_id}/metrics", json=batch, headers=auth).json() == {"accepted": 1}
    document = client.get("/openapi.json").json()
    body = document["paths"]["/api/runs/{run_id}/metrics"]["post"]["requestBody"]["content"][
        "application/json"
    ]
    assert body["schema"]["properties"]["wall_time"]["type"] == ["array", "null"]
    assert body["schema"]["properties"]["keys"]["uniqueItems"] is True


def test_the_alert_stream_sends_each_alert_as_the_list_does(client: TestClient) -> None:
    auth = client.auth_headers  # type: ignore[attr-defined]
    run_id = client.post("/api/runs", json={"project": "p"}, headers=auth).json()["id"]
    batch = {"keys": ["losses/qf_loss"], "key": [0], "step": [10], "value": ["NaN"]}
    assert client.post(f"/api/runs/{run_id}/metrics", json=batch, headers=auth).status_code == 200
    (listed,) = client.get("/api/alerts", params={"run_id": run_id}).json()
    with client.stream("GET", "/api/alerts/stream", params={"after_id": 0, "max_events": 1}) as response:
        text = "".join(response.iter_text())
    sent = json.loads(text.split("data: ", 1)[1].split("\n", 1)[0])
    # Replayed alerts used to carry the table's columns with str(datetime): "2024-05-17 12:00:00".
    assert sent == listed
    assert "T" in sent["created_at"]


@pytest.mark.backends
def test_an_id_beyond_the_id_columns_is_a_422_on_every_backend(client: TestClient) -> None:
    # Row ids are 32-bit on PostgreSQL, which answered a larger one with an error (a 500), not "none".
    beyond = ID_MAX + 1
    requests: list[tuple[str, dict[str, str | int]]] = [
        (f"/api/runs/{beyond}", {}),
        (f"/api/jobs/{beyond}", {}),
        ("/api/alerts", {"run_id": beyond}),
        ("/api/runs", {"ids": f"1,{beyond}"}),
        ("/api/alerts/stream", {"after_id": beyond}),
    ]
    for path, params in requests:
        answer = client.get(path, params=params)
        assert answer.status_code == 422, (path, answer.text)
    assert client.get(f"/api/runs/{ID_MAX}").status_code == 404
    assert client.get("/api/runs", params={"ids": str(ID_MAX)}).json()["total"] == 0


@pytest.mark.backends
def test_what_the_database_cannot_store_is_a_422_not_a_500(client: TestClient, backend: str) -> None:
    auth = client.auth_headers  # type: ignore[attr-defined]
    # PostgreSQL text holds no NUL character; its driver refused, and the server answered 500.
    found = client.get("/api/runs", params={"group": "a\x00b"})
    created = client.post("/api/runs", json={"project": "p\x00"}, headers=auth)
    compared = client.get("/api/compare", params={"metric": "m", "run_ids": "3000000000"})
    if backend == "sqlite":  # SQLite stores both, and its integers are 64-bit
        assert (found.status_code, created.status_code, compared.status_code) == (200, 201, 404)
        return
    assert found.status_code == 422
    assert found.json()["detail"][0]["loc"] == ["query", "group"]
    assert "NUL" in found.json()["detail"][0]["msg"]
    assert created.status_code == 422
    assert created.json()["detail"][0]["loc"] == ["body"]
    assert compared.status_code == 422
    assert compared.json()["detail"][0]["loc"] == ["query", "run_ids"]


@pytest.mark.backends
def test_the_largest_values_the_bodies_allow_are_stored_on_every_backend(client: TestClient) -> None:
    # The edges of the bodies whose coverage phase the default PostgreSQL fuzz leaves out that reach a column:
    # a step of 2**53, the largest seed, the priority bounds, a 200-character group.
    auth = client.auth_headers  # type: ignore[attr-defined]
    run_id = client.post("/api/runs", json={"project": "p"}, headers=auth).json()["id"]
    top_step = 2**53
    batch = {"keys": ["a"], "key": [0, 0], "step": [0, top_step], "value": [1.0, 2.0]}
    answer = client.post(f"/api/runs/{run_id}/metrics", json=batch, headers=auth)
    assert answer.status_code == 200, answer.text
    assert answer.json() == {"accepted": 2}
    series = client.get(f"/api/runs/{run_id}/metrics", params={"key": "a"}).json()
    assert series["buckets"]["step"] == [0, top_step]
    config = {"algo": "ppo", "env": {"id": "CartPole-v1"}, "total_timesteps": 1000}
    for priority in (-1000, 1000):
        body = {"config": config, "seeds": [0, 2**31 - 1], "priority": priority, "group": "g" * 200}
        answer = client.post("/api/jobs", json=body, headers=auth)
        assert answer.status_code == 201, answer.text
        for job in answer.json()["jobs"]:
            stored = client.get(f"/api/jobs/{job['id']}").json()
            assert stored["priority"] == priority
        assert sorted(job["seed"] for job in answer.json()["jobs"]) == [0, 2**31 - 1]


@pytest.mark.parametrize("run_ids", ["\u00b2", "1,\u00b2", "\u0663"])
def test_compare_run_ids_are_plain_decimal_digits(client: TestClient, run_ids: str) -> None:
    # str.isdigit() takes "²", which int() cannot read (a 500), and Arabic-Indic digits, which it can.
    answer = client.get("/api/compare", params={"metric": "m", "run_ids": run_ids})
    assert answer.status_code == 422
    assert answer.json()["detail"][0]["loc"] == ["query", "run_ids"]


def test_writes_declare_the_bearer_token_and_every_status_they_answer(client: TestClient) -> None:
    document = client.get("/openapi.json").json()
    assert document["components"]["securitySchemes"]["token"] == {
        "type": "http",
        "scheme": "bearer",
        "description": "the server's API token (`canary token` prints it)",
    }
    cancel = document["paths"]["/api/jobs/{job_id}/cancel"]["post"]
    assert cancel["security"] == [{"token": []}]
    assert {"400", "401", "404", "409", "422"} <= set(cancel["responses"])
    assert cancel["responses"]["422"]["content"]["application/json"]["schema"] == {
        "$ref": "#/components/schemas/ValidationErrorOut"
    }
    assert {"404", "422"} <= set(document["paths"]["/api/runs/{run_id}"]["get"]["responses"])
    assert "security" not in document["paths"]["/api/runs/{run_id}"]["get"]


def test_query_parameters_document_the_values_the_server_checks(client: TestClient) -> None:
    document = client.get("/openapi.json").json()

    def schema_of(path: str, name: str) -> dict[str, Any]:
        (param,) = [p for p in document["paths"][path]["get"]["parameters"] if p["name"] == name]
        return dict(param["schema"])

    assert schema_of("/api/alerts", "severity")["enum"] == ["info", "warning", "critical"]
    assert schema_of("/api/compare", "center")["enum"] == ["mean", "iqm"]
    assert schema_of("/api/compare", "points")["minimum"] == 2
    assert "-created_at" in schema_of("/api/runs", "sort")["enum"]
    # Each still gets the service's own message, which names the values that would do.
    answer = client.get("/api/alerts", params={"severity": "loud"})
    assert answer.status_code == 422
    assert "expected one of info, warning, critical" in answer.text


def _server_reads_ids(value: str) -> bool:
    """Whether GET /api/runs would take `value` as its ids parameter (what _int_list accepts)."""
    parts = split_csv(value) or []
    return all(p.isascii() and p.isdigit() and 1 <= int(p) <= ID_MAX for p in parts)


@draws(max_examples=300, derandomize=True, database=None)
@given(
    st.one_of(
        st.text(alphabet=st.sampled_from("0123456789, \t\n\x1c\u3000+-_a\u0663"), max_size=12),
        st.lists(st.integers(min_value=0, max_value=2**64), max_size=3).map(
            lambda ns: ",".join(map(str, ns))
        ),
        st.integers(min_value=ID_MAX - 3, max_value=ID_MAX + 3).map(str),
        st.text(max_size=6),
    )
)
def test_the_id_list_pattern_says_exactly_what_the_server_reads(value: str) -> None:
    assert (re.fullmatch(ID_LIST_PATTERN, value) is not None) == _server_reads_ids(value)


@draws(max_examples=300, derandomize=True, database=None)
@given(
    st.one_of(
        st.lists(st.sampled_from([*"ab, \t\n\x1c\u3000", "running", "crashed", "queued"]), max_size=8).map(
            "".join
        ),
        st.text(max_size=6),
    )
)
def test_the_status_pattern_says_exactly_what_the_server_reads(value: str) -> None:
    parts = split_csv(value) or []
    assert (re.fullmatch(csv_of(RUN_STATUSES), value) is not None) == all(p in RUN_STATUSES for p in parts)


@given(st.text(max_size=4))
@draws(max_examples=300, derandomize=True, database=None)
def test_not_blank_is_what_strip_leaves_something_of(value: str) -> None:
    assert (re.search(NOT_BLANK, value) is not None) == bool(value.strip())


def test_blank_is_every_character_strip_removes() -> None:
    blank = re.compile(NOT_BLANK)
    assert all((blank.fullmatch(chr(c)) is None) == chr(c).isspace() for c in range(sys.maxunicode + 1))
