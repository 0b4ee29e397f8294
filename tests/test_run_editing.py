"""Editing a run's name, tags and notes (PATCH /api/runs/{id}), the project list, and the notes migration."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import pytest
import sqlalchemy as sa
from alembic import command
from fastapi.testclient import TestClient

from canary.client import CanaryClient
from canary.errors import ServerError
from server.db import alembic_config

# Each database test runs on SQLite and on PostgreSQL (see tests/conftest.py).
pytestmark = pytest.mark.backends


def make_run(client: TestClient, **body: Any) -> int:
    body = {"project": "edits", "name": "first", "tags": ["sac"], "config": {"algo": "sac"}, **body}
    answer = client.post("/api/runs", json=body, headers=client.auth_headers)
    assert answer.status_code == 201, answer.text
    return int(answer.json()["id"])


def patch(client: TestClient, run_id: int, body: Any) -> Any:
    return client.patch(f"/api/runs/{run_id}", json=body, headers=client.auth_headers)


def test_patch_sets_name_tags_and_notes_and_keeps_everything_else(client: TestClient) -> None:
    rid = make_run(client, group="g1")
    before = client.get(f"/api/runs/{rid}").json()
    assert before["notes"] is None
    answer = patch(client, rid, {"name": "sac-lr3e-4", "tags": ["baseline", "lr sweep"], "notes": "<b>x</b>"})
    assert answer.status_code == 200, answer.text
    after = client.get(f"/api/runs/{rid}").json()
    assert (after["name"], after["tags"], after["notes"]) == (
        "sac-lr3e-4",
        ["baseline", "lr sweep"],
        "<b>x</b>",
    )
    for field in ("project", "group", "config", "status", "created_at", "source"):
        assert after[field] == before[field], field
    assert answer.json() == after


def test_patch_changes_only_the_fields_sent_and_null_clears(client: TestClient) -> None:
    rid = make_run(client)
    assert patch(client, rid, {"notes": "diverged after 40k steps"}).status_code == 200
    assert patch(client, rid, {"name": "renamed"}).status_code == 200
    run = client.get(f"/api/runs/{rid}").json()
    assert (run["name"], run["tags"], run["notes"]) == ("renamed", ["sac"], "diverged after 40k steps")
    assert patch(client, rid, {"notes": None, "name": None, "tags": []}).status_code == 200
    run = client.get(f"/api/runs/{rid}").json()
    assert (run["name"], run["tags"], run["notes"]) == (None, [], None)
    assert patch(client, rid, {}).status_code == 200  # nothing asked, nothing changed


def test_patch_trims_blanks_and_drops_repeated_tags(client: TestClient) -> None:
    rid = make_run(client)
    answer = patch(client, rid, {"name": "  spaced  ", "tags": [" a", "a ", "b"], "notes": ""})
    assert answer.status_code == 200, answer.text
    assert (answer.json()["name"], answer.json()["tags"], answer.json()["notes"]) == (
        "spaced",
        ["a", "b"],
        None,
    )


@pytest.mark.parametrize(
    ("body", "loc", "says"),
    [
        ({"name": ""}, ["body", "name"], "must not be empty"),
        ({"name": " \t"}, ["body", "name"], "must not be empty"),
        ({"name": "n" * 201}, ["body", "name"], "at most 200 characters"),
        ({"tags": ["ok", "a,b"]}, ["body", "tags"], "tag 1 ('a,b') holds a comma"),
        ({"tags": ["   "]}, ["body", "tags"], "tag 0 is empty or only white space"),
        ({"tags": "a,b"}, ["body", "tags"], "valid list"),
        ({"tags": None}, ["body", "tags"], "valid list"),
        ({"tags": [1]}, ["body", "tags", 0], "valid string"),
        ({"tags": ["t" * 101]}, ["body", "tags", 0], "at most 100 characters"),
        ({"notes": "n" * 20_001}, ["body", "notes"], "at most 20000 characters"),
        # PostgreSQL's text holds no NUL: refused on every backend, before anything is stored
        ({"notes": "a\x00b"}, ["body", "notes"], "notes holds a NUL character"),
        ({"name": "a\x00"}, ["body", "name"], "name holds a NUL character"),
        ({"tags": ["ok", "a\x00"]}, ["body", "tags"], "tag 1 holds a NUL character"),
        ({"status": "succeeded"}, ["body", "status"], "unknown field 'status': a run's name, tags and notes"),
        ({"name": "ok", "config": {}}, ["body", "config"], "unknown field 'config'"),
    ],
)
def test_a_bad_edit_is_a_422_naming_the_field_and_changes_nothing(
    client: TestClient, body: dict[str, Any], loc: list[Any], says: str
) -> None:
    rid = make_run(client)
    before = client.get(f"/api/runs/{rid}").json()
    answer = patch(client, rid, body)
    assert answer.status_code == 422, answer.text
    (error,) = answer.json()["detail"]
    assert error["loc"] == loc
    assert says in error["msg"]
    assert client.get(f"/api/runs/{rid}").json() == before


def test_an_edit_needs_the_token_and_a_run_that_exists(client: TestClient) -> None:
    rid = make_run(client)
    assert client.patch(f"/api/runs/{rid}", json={"name": "x"}).status_code == 401
    wrong = {"Authorization": "Bearer not-the-token"}
    assert client.patch(f"/api/runs/{rid}", json={"name": "x"}, headers=wrong).status_code == 401
    assert client.get(f"/api/runs/{rid}").json()["name"] == "first"
    missing = patch(client, 999_999, {"name": "x"})
    assert missing.status_code == 404
    assert "999999" in missing.json()["detail"]


def test_the_openapi_document_states_the_edit_and_its_refusals(client: TestClient) -> None:
    operation = client.get("/openapi.json").json()["paths"]["/api/runs/{run_id}"]["patch"]
    assert operation["security"] == [{"token": []}]
    assert {"401", "404", "422"} <= set(operation["responses"])


def test_projects_are_listed_with_their_run_counts(client: TestClient) -> None:
    make_run(client, project="alpha")
    make_run(client, project="alpha")
    make_run(client, project="beta")
    assert client.get("/api/projects").json() == {
        "projects": [{"name": "alpha", "runs": 2}, {"name": "beta", "runs": 1}]
    }
    # The project filter of the list is what the selector sets.
    assert client.get("/api/runs", params={"project": "beta"}).json()["total"] == 1


def test_the_client_edits_a_run_and_says_what_the_server_refused(client: TestClient) -> None:
    rid = make_run(client)

    def through_app(request: httpx.Request) -> httpx.Response:
        answer = client.request(
            request.method, request.url.path, content=request.content, headers=dict(request.headers)
        )
        return httpx.Response(answer.status_code, json=answer.json())

    sdk = CanaryClient("http://testserver", client.token, transport=httpx.MockTransport(through_app))  # type: ignore[attr-defined]
    run = sdk.update_run(rid, tags=["kept"], notes="from a script")
    assert (run["name"], run["tags"], run["notes"]) == ("first", ["kept"], "from a script")
    assert sdk.update_run(rid, notes=None)["notes"] is None
    with pytest.raises(ServerError, match="tags: Value error, tag 0"):
        sdk.update_run(rid, tags=[","])


def test_a_database_from_before_notes_keeps_its_runs_and_they_have_none(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'canary.db'}"
    cfg = alembic_config(url)
    command.upgrade(cfg, "0005_run_last_seen")
    engine = sa.create_engine(url)
    try:
        with engine.begin() as conn:
            conn.execute(
                sa.text(
                    "INSERT INTO runs (id, project, name, tags, config, status, source, summary, created_at) "
                    "VALUES (1, 'p', 'kept', '[\"t\"]', '{\"algo\": \"sac\"}', 'succeeded', 'sdk', '{}', "
                    "'2026-01-01 09:00:00')"
                )
            )
        command.upgrade(cfg, "head")
        with engine.connect() as conn:
            row = conn.execute(sa.text("SELECT name, tags, config, notes FROM runs WHERE id = 1")).one()
        assert tuple(row) == ("kept", '["t"]', '{"algo": "sac"}', None)
        command.downgrade(cfg, "0005_run_last_seen")
        with engine.connect() as conn:
            assert conn.execute(sa.text("SELECT name FROM runs WHERE id = 1")).scalar_one() == "kept"
    finally:
        engine.dispose()


def test_the_list_carries_only_the_config_fields_and_latest_values_asked_for(client: TestClient) -> None:
    config = {"algo": "sac", "sac": {"batch_size": 512, "tau": 0.01}, "env": {"id": "Pendulum-v1"}, "a.b": 1}
    rid = make_run(client, config=config)
    body = {"keys": ["eval/return", "losses/x"], "key": [0, 1], "step": [10, 10], "value": [-5.0, 2.0]}
    assert client.post(f"/api/runs/{rid}/metrics", json=body, headers=client.auth_headers).status_code == 200

    def listed(**params: str) -> dict[str, Any]:
        (run,) = client.get("/api/runs", params={"ids": str(rid), **params}).json()["runs"]
        return dict(run)

    assert listed()["config"] == config  # left out: all of it
    assert set(listed()["latest"]) == {"eval/return", "losses/x"}
    assert listed(config="sac.batch_size,env.id,a.b,sac.nope")["config"] == {
        "sac": {"batch_size": 512},
        "env": {"id": "Pendulum-v1"},
        "a.b": 1,
    }
    assert listed(config="")["config"] == {}
    assert listed(latest="eval/return,nope")["latest"] == {"eval/return": -5.0}
    assert listed(latest="")["latest"] == {}
    assert listed(config="", latest="")["name"] == "first"  # the rest of the run is all there
