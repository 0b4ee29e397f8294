"""Alert webhooks: retried with backoff until delivered, logged in webhook_deliveries, Slack bodies by prefix."""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from server.app import create_app
from server.db import Database
from server.models import WebhookDelivery
from server.settings import Settings
from server.webhooks import body_for, target_of


class Receiver:
    """An HTTP endpoint on 127.0.0.1 that answers 500 to the first `fail_first` posts, then 200."""

    def __init__(self, fail_first: int) -> None:
        self.fail_first = fail_first
        self.bodies: list[tuple[str, dict[str, Any]]] = []
        self.lock = threading.Lock()
        receiver = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # named by the http.server API
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                with receiver.lock:
                    receiver.bodies.append((self.path, body))
                    failing = len(receiver.bodies) <= receiver.fail_first
                self.send_response(500 if failing else 200)
                self.end_headers()

            def log_message(self, *_args: Any) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def settings(tmp_path: Any) -> Settings:
    """The suite's settings, with private webhook addresses allowed: the receiver listens on 127.0.0.1."""
    return Settings(
        data_dir=tmp_path / "data",
        token="test-token-0123456789",
        reaper_interval_s=3600,
        webhook_allow_private=True,
    )


@pytest.fixture
def receiver() -> Iterator[Receiver]:
    r = Receiver(fail_first=2)
    yield r
    r.close()


def wait_for(predicate: Any, timeout: float = 30.0) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError("timed out")


def deliveries(db_url: str) -> list[WebhookDelivery]:
    db = Database(db_url)
    try:
        with db.read() as session:
            return list(session.scalars(select(WebhookDelivery).order_by(WebhookDelivery.id)).all())
    finally:
        db.dispose()


def test_a_failing_webhook_is_retried_with_backoff_and_its_attempts_are_logged(
    tmp_path: Any, receiver: Receiver
) -> None:
    settings = Settings(
        data_dir=tmp_path / "data",
        token="test-token-0123456789",
        reaper_interval_s=3600,
        webhooks=[f"{receiver.url}/generic", f"slack+{receiver.url}/slack"],
        webhook_allow_private=True,
    )
    with TestClient(create_app(settings)) as client:
        dispatcher = client.app.state.collapse.dispatcher  # type: ignore[attr-defined]
        dispatcher.backoff_s = 0.05
        headers = {"Authorization": f"Bearer {settings.token}"}
        run_id = client.post("/api/runs", json={"project": "p", "name": "hooked"}, headers=headers).json()[
            "id"
        ]
        body = {"keys": ["losses/qf_loss"], "key": [0], "step": [100], "value": ["NaN"], "wall_time": [1.7e9]}
        # ingest answers at once; the receiver's failures are the background thread's problem
        assert client.post(f"/api/runs/{run_id}/metrics", json=body, headers=headers).status_code == 200

        def settled() -> list[WebhookDelivery] | None:
            rows = deliveries(settings.db_url)
            return rows if len(rows) == 2 and all(r.status == "delivered" for r in rows) else None

        rows = wait_for(settled)
    assert sum(r.attempts for r in rows) == 4  # two failures, then both delivered
    assert any(r.attempts > 1 and "HTTP 500" in (r.last_error or "") for r in rows)
    assert all(r.delivered_at is not None for r in rows)
    sent = dict(receiver.bodies[-2:]) | dict(receiver.bodies)
    generic, slack = sent["/generic"], sent["/slack"]
    assert generic["event"] == "alert.raised"
    assert generic["alert"]["signature"] == "non_finite"
    assert generic["alert"]["detected_step"] == 100
    assert generic["run"]["name"] == "hooked"
    assert set(slack) == {"text"}
    assert "non-finite" in slack["text"]
    assert "hooked" in slack["text"]


def test_a_job_configures_its_own_webhooks(
    client: TestClient, receiver: Receiver, settings: Settings
) -> None:
    receiver.fail_first = 0
    config = {
        "algo": "ppo",
        "env": {"id": "CartPole-v1"},
        "total_timesteps": 1000,
        "collapse": {"webhooks": [f"{receiver.url}/job"]},
    }
    job = client.post("/api/jobs", json={"config": config}, headers=client.auth_headers).json()["jobs"][0]  # type: ignore[attr-defined]
    body = {
        "keys": ["losses/value_loss"],
        "key": [0],
        "step": [64],
        "value": [math.inf],
        "wall_time": [1.7e9],
    }
    body["value"] = ["Infinity"]
    client.post(f"/api/runs/{job['run_id']}/metrics", json=body, headers=client.auth_headers)  # type: ignore[attr-defined]
    wait_for(lambda: any(path == "/job" for path, _ in receiver.bodies))
    rows = wait_for(lambda: [r for r in deliveries(settings.db_url) if r.status == "delivered"])
    assert rows[0].url == f"{receiver.url}/job"
    assert rows[0].attempts == 1


def test_slack_targets_are_chosen_by_prefix() -> None:
    assert target_of("slack+https://hooks.example/x") == ("https://hooks.example/x", "slack")
    assert target_of("https://example/x") == ("https://example/x", "json")
    payload = {
        "event": "alert.escalated",
        "alert": {
            "run_id": 3,
            "title": "SAC entropy collapse",
            "severity": "critical",
            "detected_step": 900,
            "onset_step": 700,
            "advice": "Floor alpha.",
        },
        "run": None,
    }
    text = body_for("slack", payload)["text"]
    assert "escalated to critical" in text
    assert "run 3" in text
    assert "onset 700" in text
    assert body_for("json", payload) is payload
