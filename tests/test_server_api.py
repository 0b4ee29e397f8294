"""The REST API through an in-process client: submission, bad input, auth, queue calls, runs, checkpoints."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

# Each database test runs on SQLite and on PostgreSQL (see tests/conftest.py).
pytestmark = pytest.mark.backends

CONFIG: dict[str, Any] = {"algo": "ppo", "env": {"id": "CartPole-v1"}, "total_timesteps": 2000}


def stored_counts(client: TestClient) -> tuple[int, int]:
    return client.get("/api/runs").json()["total"], client.get("/api/jobs").json()["total"]


def submit(client: TestClient, **body: Any) -> dict[str, Any]:
    response = client.post("/api/jobs", json={"config": CONFIG, **body}, headers=client.auth_headers)
    assert response.status_code == 201, response.text
    return response.json()


def claim(client: TestClient, worker_id: str = "w1") -> dict[str, Any]:
    response = client.post("/api/workers/claim", json={"worker_id": worker_id}, headers=client.auth_headers)
    assert response.status_code == 200, response.text
    return response.json()["job"]


def test_health_and_schema(client: TestClient) -> None:
    assert client.get("/api/health").json()["status"] == "ok"
    schema = client.get("/api/schema/run-config").json()
    assert "algo" in schema["properties"]
    assert "total_timesteps" in schema["required"]
    assert client.get("/openapi.json").status_code == 200


def test_two_seeds_make_two_runs_and_two_jobs(client: TestClient) -> None:
    answer = submit(client, seeds=[3, 4], group="sweep", priority=2)
    assert [j["status"] for j in answer["jobs"]] == ["queued", "queued"]
    runs = {r["id"]: r for r in client.get("/api/runs").json()["runs"]}
    assert len(runs) == 2
    for job, seed in zip(answer["jobs"], [3, 4], strict=True):
        run = runs[job["run_id"]]
        assert (run["seed"], run["config"]["seed"], run["group"], run["status"]) == (
            seed,
            seed,
            "sweep",
            "queued",
        )
        assert run["job_id"] == job["id"]
        detail = client.get(f"/api/jobs/{job['id']}").json()
        assert detail["priority"] == 2
        assert detail["events"][0]["reason"] == "submitted"


@pytest.mark.parametrize(
    ("config_patch", "loc"),
    [
        ({"algo": "dqn"}, ["body", "config", "algo"]),
        ({"sac": {"batch_sise": 256}, "algo": "sac"}, ["body", "config", "sac", "batch_sise"]),
        ({"total_timesteps": -5}, ["body", "config", "total_timesteps"]),
        ({"total_timesteps": "lots"}, ["body", "config", "total_timesteps"]),
        ({"env": {"id": "NoSuchEnv-v0"}}, ["body", "config", "env", "id"]),
        ({"colapse": {}}, ["body", "config", "colapse"]),
    ],
)
def test_bad_config_is_422_naming_the_field_and_stores_nothing(
    client: TestClient, config_patch: dict[str, Any], loc: list[str]
) -> None:
    response = client.post(
        "/api/jobs", json={"config": {**CONFIG, **config_patch}}, headers=client.auth_headers
    )
    assert response.status_code == 422, response.text
    assert loc in [err["loc"] for err in response.json()["detail"]]
    assert stored_counts(client) == (0, 0)


def test_duplicate_seeds_and_unknown_body_fields_are_refused(client: TestClient) -> None:
    response = client.post("/api/jobs", json={"config": CONFIG, "seeds": [1, 1]}, headers=client.auth_headers)
    assert response.status_code == 422
    assert "distinct" in response.text
    response = client.post("/api/jobs", json={"config": CONFIG, "seed": 1}, headers=client.auth_headers)
    assert response.status_code == 422
    assert ["body", "seed"] in [e["loc"] for e in response.json()["detail"]]
    assert stored_counts(client) == (0, 0)


def test_writes_need_the_token_and_reads_do_not(client: TestClient) -> None:
    for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": "Basic abc"}):
        response = client.post("/api/jobs", json={"config": CONFIG}, headers=headers)
        assert response.status_code == 401, headers
        assert "token" in response.json()["detail"] or "Bearer" in response.json()["detail"]
    for path, body in [
        ("/api/runs", {"project": "p"}),
        ("/api/workers/claim", {"worker_id": "w"}),
        ("/api/workers/heartbeat", {"worker_id": "w", "job_id": 1}),
        ("/api/jobs/1/cancel", None),
        ("/api/runs/1/checkpoints", {"step": 1, "path": "x"}),
    ]:
        assert client.post(path, json=body).status_code == 401, path
    assert stored_counts(client) == (0, 0)
    for path in ("/api/runs", "/api/jobs", "/api/workers", "/api/alerts", "/api/health"):
        assert client.get(path).status_code == 200, path


def test_unknown_ids_are_404_naming_the_id(client: TestClient) -> None:
    for method, path in [
        ("GET", "/api/runs/4242"),
        ("GET", "/api/jobs/4242"),
        ("POST", "/api/jobs/4242/cancel"),
        ("POST", "/api/runs/4242/finish"),
        ("GET", "/api/runs/4242/checkpoints"),
        ("GET", "/api/runs/4242/alerts"),
    ]:
        response = client.request(
            method, path, json={} if method == "POST" else None, headers=client.auth_headers
        )
        assert response.status_code == 404, (path, response.text)
        assert "4242" in response.json()["detail"]


def test_claim_heartbeat_complete_over_rest(client: TestClient, settings: Any) -> None:
    (job,) = submit(client)["jobs"]
    assert (
        client.post("/api/workers/claim", json={"worker_id": "w2"}, headers=client.auth_headers).status_code
        == 200
    )
    claimed = client.get(f"/api/jobs/{job['id']}").json()
    assert claimed["status"] == "running"
    assert claimed["worker_id"] == "w2"
    assert (
        client.post("/api/workers/claim", json={"worker_id": "w3"}, headers=client.auth_headers).status_code
        == 204
    )

    beat = client.post(
        "/api/workers/heartbeat",
        json={"worker_id": "w2", "job_id": job["id"], "step": 700},
        headers=client.auth_headers,
    )
    assert beat.status_code == 200
    assert beat.json()["action"] == "continue"
    lost = client.post(
        "/api/workers/heartbeat", json={"worker_id": "w3", "job_id": job["id"]}, headers=client.auth_headers
    )
    assert lost.status_code == 409
    # 2,000 steps asked are 16 whole rollouts of 128: the run's total is the 2,048 it will really take.
    assert client.get(f"/api/runs/{job['run_id']}").json()["progress"] == pytest.approx(700 / 2048)

    done = client.post(
        f"/api/jobs/{job['id']}/complete",
        json={"worker_id": "w2", "status": "failed", "error": "Traceback ...\nValueError: bad obs"},
        headers=client.auth_headers,
    )
    assert done.status_code == 200
    assert done.json()["status"] == "failed"
    assert done.json()["error_tail"].endswith("ValueError: bad obs")
    assert client.get(f"/api/runs/{job['run_id']}").json()["error_tail"].endswith("bad obs")
    workers = {w["id"]: w for w in client.get("/api/workers").json()}
    assert workers["w2"]["alive"]
    assert workers["w2"]["current_job_id"] is None

    requeued = client.post(f"/api/jobs/{job['id']}/requeue", headers=client.auth_headers).json()
    assert requeued["status"] == "queued"
    again = claim(client, "w4")
    assert again["id"] == job["id"]
    assert again["attempt"] == 1
    assert again["artifact_dir"].endswith(f"runs/{job['run_id']}")
    assert Path(again["artifact_dir"]).is_dir()


def test_cancel_over_rest(client: TestClient) -> None:
    first, second = submit(client, seeds=[1, 2])["jobs"]
    claim(client)
    assert (
        client.post(f"/api/jobs/{second['id']}/cancel", headers=client.auth_headers).json()["status"]
        == "cancelled"
    )
    cancelled = client.post(f"/api/jobs/{first['id']}/cancel", headers=client.auth_headers).json()
    assert (cancelled["status"], cancelled["requested_action"]) == ("stopping", "cancel")
    beat = client.post(
        "/api/workers/heartbeat", json={"worker_id": "w1", "job_id": first["id"]}, headers=client.auth_headers
    )
    assert beat.json()["action"] == "cancel"
    assert client.post(f"/api/jobs/{second['id']}/cancel", headers=client.auth_headers).status_code == 409
    assert [j["id"] for j in client.get("/api/jobs", params={"status": "stopping"}).json()["jobs"]] == [
        first["id"]
    ]
    assert client.get("/api/jobs", params={"status": "sleeping"}).status_code == 422


def test_sdk_run_lifecycle_and_non_finite_summary(client: TestClient) -> None:
    created = client.post(
        "/api/runs",
        json={
            "project": "cleanrl",
            "name": "sac-hopper",
            "tags": ["baseline", "v2"],
            "config": {"algo": "sac", "env_id": "Hopper-v4"},
        },
        headers=client.auth_headers,
    )
    assert created.status_code == 201
    run_id = created.json()["id"]
    run = client.get(f"/api/runs/{run_id}").json()
    assert (run["status"], run["source"], run["algo"], run["env_id"]) == (
        "running",
        "sdk",
        "sac",
        "Hopper-v4",
    )
    finished = client.post(
        f"/api/runs/{run_id}/finish",
        json={
            "status": "failed",
            "summary": {"final_q": "NaN", "peak": "Infinity", "low": "-Infinity", "ok": 1.5},
        },
        headers=client.auth_headers,
    )
    assert finished.status_code == 200, finished.text
    body = finished.json()
    assert body["status"] == "failed"
    assert body["summary"] == {"final_q": "NaN", "peak": "Infinity", "low": "-Infinity", "ok": 1.5}
    # A bare NaN token (what Python's json writes) is accepted and read back as the string.
    raw = client.post(
        f"/api/runs/{run_id}/finish",
        content=b'{"summary": {"loss": NaN}}',
        headers={**client.auth_headers, "Content-Type": "application/json"},
    )
    assert raw.status_code == 200
    assert raw.json()["summary"]["loss"] == "NaN"
    bad = client.post("/api/runs", json={"project": ""}, headers=client.auth_headers)
    assert bad.status_code == 422
    assert ["body", "project"] in [e["loc"] for e in bad.json()["detail"]]


def test_run_filters_search_and_sort(client: TestClient) -> None:
    for name, tags, group in [("alpha", ["x"], "g1"), ("beta_1", ["y"], "g1"), ("gamma", ["x", "y"], "g2")]:
        client.post(
            "/api/runs",
            json={"project": "p", "name": name, "tags": tags, "group": group},
            headers=client.auth_headers,
        )
    submit(client)

    def names(**params: Any) -> list[str | None]:
        response = client.get("/api/runs", params=params)
        assert response.status_code == 200, response.text
        return [r["name"] for r in response.json()["runs"]]

    assert names(tag="x", sort="name") == ["alpha", "gamma"]
    assert names(group="g1", sort="-name") == ["beta_1", "alpha"]
    assert names(q="ET", sort="name") == ["beta_1"]
    assert names(q="_") == ["beta_1"]  # underscore is literal, not a wildcard
    assert names(algo="ppo") == ["ppo-CartPole-v1-s1"]  # a submitted run's default name
    assert names(status="queued,running", limit=2, sort="id") == ["alpha", "beta_1"]
    assert client.get("/api/runs", params={"limit": 2}).json()["total"] == 4
    assert client.get("/api/runs", params={"sort": "colour"}).status_code == 422
    assert client.get("/api/runs", params={"status": "fine"}).status_code == 422


def test_checkpoint_retention_keeps_last_best_and_pre_collapse(client: TestClient, settings: Any) -> None:
    config = {**CONFIG, "checkpoint": {"keep_last": 2}}
    (job,) = client.post("/api/jobs", json={"config": config}, headers=client.auth_headers).json()["jobs"]
    run_id = job["run_id"]
    artifact_dir = Path(claim(client)["artifact_dir"])
    returns = [10.0, 90.0, 20.0, 30.0, 40.0, 50.0]
    ids = []
    for i, ret in enumerate(returns):
        path = artifact_dir / f"step{i}.pt"
        path.write_bytes(b"ckpt")
        response = client.post(
            f"/api/runs/{run_id}/checkpoints",
            json={
                "step": (i + 1) * 100,
                "path": str(path),
                "metrics": {"eval/return": ret},
                "healthy": i < 3,
            },
            headers=client.auth_headers,
        )
        assert response.status_code == 201, response.text
        ids.append(response.json()["id"])
        if i == 2:
            # A collapse detected with onset at step 350: checkpoint 3 (step 300) is the last healthy before it.
            with client.app.state.db.write() as session:
                from server.models import Alert

                session.add(
                    Alert(
                        run_id=run_id,
                        signature="entropy_collapse",
                        severity="critical",
                        onset_step=350,
                        detected_step=380,
                        evidence={},
                        advice="",
                    )
                )
    listed = {c["id"]: c for c in client.get(f"/api/runs/{run_id}/checkpoints").json()}
    assert set(listed) == {ids[1], ids[2], ids[4], ids[5]}
    assert listed[ids[1]]["kept_reason"] == "best"
    assert listed[ids[2]]["kept_reason"] == "before_collapse"
    assert listed[ids[5]]["kept_reason"] == "latest"
    assert not (artifact_dir / "step0.pt").exists()
    assert not (artifact_dir / "step3.pt").exists()
    assert (artifact_dir / "step1.pt").exists()
    assert (artifact_dir / "step5.pt").exists()
    everything = client.get(f"/api/runs/{run_id}/checkpoints", params={"include_deleted": True}).json()
    assert sum(c["deleted_at"] is not None for c in everything) == 2


def test_retention_never_deletes_outside_the_artifact_store(client: TestClient, tmp_path: Path) -> None:
    created = client.post(
        "/api/runs",
        json={"project": "p", "config": {"checkpoint": {"keep_last": 1}}},
        headers=client.auth_headers,
    )
    run_id = created.json()["id"]
    outside = tmp_path / "precious.pt"
    outside.write_bytes(b"keep me")
    client.post(
        f"/api/runs/{run_id}/checkpoints", json={"step": 1, "path": str(outside)}, headers=client.auth_headers
    )
    client.post(
        f"/api/runs/{run_id}/checkpoints",
        json={"step": 2, "path": "elsewhere.pt"},
        headers=client.auth_headers,
    )
    assert outside.exists()
    assert [c["step"] for c in client.get(f"/api/runs/{run_id}/checkpoints").json()] == [2]


def test_body_over_the_limit_is_413_and_stores_nothing(tmp_path: Path) -> None:
    from server.app import create_app
    from server.settings import Settings

    app = create_app(
        Settings(data_dir=tmp_path / "small", token="t", max_request_bytes=1000, reaper_interval_s=3600)
    )
    with TestClient(app) as small:
        headers = {"Authorization": "Bearer t"}
        big = {"project": "p", "config": {"blob": "x" * 2000}}
        response = small.post("/api/runs", json=big, headers=headers)
        assert response.status_code == 413
        assert "1000 bytes" in response.json()["detail"]
        # Without a Content-Length (chunked upload) the limit still holds.
        chunks = (b'{"project": "p", "config": {"blob": "' + b"x" * 600, b"x" * 600 + b'"}}')
        response = small.post(
            "/api/runs", content=iter(chunks), headers={**headers, "Content-Type": "application/json"}
        )
        assert response.status_code == 413
        assert small.get("/api/runs").json()["total"] == 0
        assert small.post("/api/runs", json={"project": "p"}, headers=headers).status_code == 201


def test_token_is_generated_once_and_owner_only(tmp_path: Path) -> None:
    from server.app import create_app
    from server.settings import Settings

    data = tmp_path / "fresh"
    first = create_app(Settings(data_dir=data)).state.token
    second = create_app(Settings(data_dir=data)).state.token
    assert first == second
    assert len(first) >= 32
    assert (data / "token").stat().st_mode & 0o777 == 0o600
    assert create_app(Settings(data_dir=data, token="override")).state.token == "override"


def test_a_heartbeat_renews_for_the_lease_the_worker_asks_for(client: TestClient) -> None:
    from datetime import datetime

    submit(client)
    body = {"worker_id": "slow-box", "lease_seconds": 600}
    job = client.post("/api/workers/claim", json=body, headers=client.auth_headers).json()["job"]

    def end(answer: dict[str, Any]) -> datetime:
        return datetime.fromisoformat(answer["lease_expires_at"].replace("Z", "+00:00"))

    beat = {"worker_id": "slow-box", "job_id": job["id"]}
    asked = client.post(
        "/api/workers/heartbeat", json={**beat, "lease_seconds": 600}, headers=client.auth_headers
    )
    assert asked.status_code == 200, asked.text
    default = client.post("/api/workers/heartbeat", json=beat, headers=client.auth_headers).json()
    server_lease = client.app.state.settings.lease_seconds
    # the asked renewal ends as far out as the claim did; one without a length ends the server's lease later
    assert abs((end(asked.json()) - end(job)).total_seconds()) < 60
    assert abs((end(asked.json()) - end(default)).total_seconds() - (600 - server_lease)) < 60
    too_long = client.post(
        "/api/workers/heartbeat", json={**beat, "lease_seconds": 1e6}, headers=client.auth_headers
    )
    assert too_long.status_code == 422
    assert "lease_seconds" in too_long.text
