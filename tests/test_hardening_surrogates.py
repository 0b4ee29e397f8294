"""A lone UTF-16 surrogate anywhere in a request is a 422 that names where it is, never a 500.

JSON may carry one (a "\\ud800" escape); no UTF-8 text, and so no database, can hold it. The answer that names
it must itself be valid JSON, and nothing of the request is stored.
"""

from __future__ import annotations

import json
from typing import Any

import pytest
from fastapi.testclient import TestClient

SURROGATE = "\\ud800"  # the JSON escape, as a client would send it


def post_raw(client: TestClient, path: str, body: str) -> Any:
    headers = {**client.auth_headers, "content-type": "application/json"}  # type: ignore[attr-defined]
    return client.post(path, content=body.encode("ascii"), headers=headers)


@pytest.mark.parametrize(
    ("path", "body", "loc"),
    [
        ("/api/runs", f'{{"project": "p{SURROGATE}"}}', ["body", "project"]),
        ("/api/runs", f'{{"project": "p", "tags": ["t{SURROGATE}"]}}', ["body", "tags"]),  # "tag 0 holds …"
        (
            "/api/jobs",
            '{"config": {"algo": "sac", "env": {"id": "Pendulum-v1"}, "total_timesteps": 1000, '
            f'"tags": ["a{SURROGATE}"]}}}}',
            ["body", "config", "tags", 0],
        ),
    ],
)
def test_a_lone_surrogate_in_a_body_is_a_422_naming_the_field(
    client: TestClient, path: str, body: str, loc: list[Any]
) -> None:
    response = post_raw(client, path, body)
    assert response.status_code == 422, response.text
    detail = json.loads(response.content)["detail"]  # valid JSON, the surrogate written as its escape
    assert detail[0]["loc"] == loc
    assert client.get("/api/runs").json()["runs"] == []  # nothing was stored


def test_the_server_answers_normally_after_one(client: TestClient) -> None:
    assert post_raw(client, "/api/runs", f'{{"project": "p{SURROGATE}"}}').status_code == 422
    assert post_raw(client, "/api/runs", '{"project": "p"}').status_code == 201
