"""The dashboard's HTML routes, the plotly.js bundle and the Submit editor's YAML parsing, over the app."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from server.routers.pages import PLOTLY_URL


@pytest.mark.parametrize(
    ("path", "script"),
    [
        ("/", "runs.js"),
        ("/runs/1", "run.js"),
        ("/compare", "compare.js"),
        ("/alerts", "alerts.js"),
        ("/queue", "queue.js"),
        ("/submit", "submit.js"),
    ],
)
def test_pages_render_with_their_script_and_a_strict_csp(client: TestClient, path: str, script: str) -> None:
    r = client.get(path)
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/html")
    assert f'src="/static/{script}"' in r.text
    assert "script-src 'self'" in r.headers["content-security-policy"]
    assert "localStorage" in r.text  # the token dialog says where the token is kept


def test_static_assets_are_served(client: TestClient) -> None:
    for name in ("canary.js", "canary.css", "compare.js"):
        assert client.get(f"/static/{name}").status_code == 200


def test_plotly_bundle_comes_from_the_installed_package_with_long_caching(client: TestClient) -> None:
    r = client.get(PLOTLY_URL)
    assert r.status_code == 200
    assert "immutable" in r.headers["cache-control"]
    assert "max-age=31536000" in r.headers["cache-control"]
    assert len(r.content) > 1_000_000
    assert b"plotly" in r.content[:2000].lower()
    assert client.get("/vendor/plotly-0.0.1.min.js").status_code == 404


def test_run_page_refuses_a_non_integer_id(client: TestClient) -> None:
    assert client.get("/runs/abc").status_code == 422


def test_parse_config_turns_yaml_into_the_mapping_the_jobs_api_validates(client: TestClient) -> None:
    r = client.post(
        "/ui/parse-config",
        json={"text": "algo: sac\nenv: {id: Pendulum-v1}\ntotal_timesteps: 1000\n"},
        headers=client.auth_headers,
    )
    assert r.status_code == 200
    assert r.json() == {"algo": "sac", "env": {"id": "Pendulum-v1"}, "total_timesteps": 1000}


@pytest.mark.parametrize(
    ("text", "needle"),
    [("algo: [sac\n", "line 2"), ("- a\n- b\n", "got list"), ("", "got nothing")],
)
def test_parse_config_names_what_is_wrong(client: TestClient, text: str, needle: str) -> None:
    r = client.post("/ui/parse-config", json={"text": text}, headers=client.auth_headers)
    assert r.status_code == 422
    assert needle in r.json()["detail"][0]["msg"]
