"""What a request can make the server reach: webhooks only to public http(s) addresses, and no answer to a
Host header it does not know (the DNS-rebinding guard for the open reads).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from server.app import create_app
from server.models import WebhookDelivery
from server.settings import Settings

TOKEN = "test-token-0123456789"
CONFIG = {"algo": "ppo", "env": {"id": "CartPole-v1"}, "total_timesteps": 1000}
INTERNAL = (
    "http://127.0.0.1:9/hook",
    "http://localhost/hook",
    "http://[::1]/hook",
    "http://[::ffff:127.0.0.1]/hook",
    "http://2130706433/hook",  # 127.0.0.1 written as one number
    "http://0.0.0.0/hook",
    "http://169.254.169.254/latest/meta-data/",
    "http://10.1.2.3/hook",
    "http://172.16.0.1/hook",
    "https://192.168.1.1/hook",
    "http://100.64.0.1/hook",
    "slack+http://127.0.0.1/hook",
)
NOT_HTTP = (
    "file:///etc/passwd",
    "gopher://127.0.0.1:70/x",
    "ftp://example.com/x",
    "127.0.0.1:9/x",
    "http:///x",
)


class Receiver:
    """An HTTP endpoint on 127.0.0.1 that records each POST's path, Host header and body."""

    def __init__(self) -> None:
        self.seen: list[tuple[str, str, Any]] = []
        receiver = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # named by the http.server API
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                receiver.seen.append((self.path, self.headers["Host"], body))
                self.send_response(200)
                self.end_headers()

            def log_message(self, *_args: Any) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.port = int(self.server.server_address[1])
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def receiver() -> Iterator[Receiver]:
    r = Receiver()
    yield r
    r.close()


def app_client(tmp_path: Path, **overrides: Any) -> TestClient:
    settings = Settings(data_dir=tmp_path / "data", token=TOKEN, reaper_interval_s=3600, **overrides)
    return TestClient(create_app(settings))


def submit(client: TestClient, webhooks: list[str]) -> Any:
    config = {**CONFIG, "collapse": {"webhooks": webhooks}}
    return client.post("/api/jobs", json={"config": config}, headers={"Authorization": f"Bearer {TOKEN}"})


def wait_for(predicate: Any, timeout: float = 30.0) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError("timed out")


def test_a_job_webhook_to_an_internal_address_is_refused_at_submission(tmp_path: Path) -> None:
    with app_client(tmp_path) as client:
        for url in INTERNAL:
            answer = submit(client, ["https://93.184.215.14/ok", url])
            assert answer.status_code == 422, (url, answer.text)
            [detail] = answer.json()["detail"]
            assert detail["loc"] == ["body", "config", "collapse", "webhooks", 1], detail
            assert "private address" in detail["msg"]
            assert "CANARY_WEBHOOK_ALLOW_PRIVATE" in detail["msg"]
        for url in NOT_HTTP:
            answer = submit(client, [url])
            assert answer.status_code == 422, (url, answer.text)
            assert "webhooks" in answer.json()["detail"][0]["loc"]
        assert submit(client, ["https://93.184.215.14/ok"]).status_code == 201
        assert client.get("/api/jobs").json()["total"] == 1


def test_the_setting_lets_private_addresses_through_but_never_other_schemes(tmp_path: Path) -> None:
    with app_client(tmp_path, webhook_allow_private=True) as client:
        assert submit(client, list(INTERNAL)).status_code == 201
        for url in NOT_HTTP:
            assert submit(client, [url]).status_code == 422, url


def test_a_name_that_resolves_to_an_internal_address_at_send_time_is_not_posted_to(
    tmp_path: Path, receiver: Receiver
) -> None:
    # Accepted while the name resolved elsewhere; by the time an alert is sent it points at loopback.
    url = f"http://hooks.example.com:{receiver.port}/alert"
    with app_client(tmp_path, webhooks=[url]) as client:
        dispatcher = client.app.state.collapse.dispatcher  # type: ignore[attr-defined]
        dispatcher.resolve = lambda host, port: ["127.0.0.1"] if host == "hooks.example.com" else []
        dispatcher.max_attempts = 1
        headers = {"Authorization": f"Bearer {TOKEN}"}
        run_id = client.post("/api/runs", json={"project": "p"}, headers=headers).json()["id"]
        body = {"keys": ["losses/qf_loss"], "key": [0], "step": [100], "value": ["NaN"], "wall_time": [1.7e9]}
        assert client.post(f"/api/runs/{run_id}/metrics", json=body, headers=headers).status_code == 200

        def settled() -> list[WebhookDelivery] | None:
            with client.app.state.db.read() as session:  # type: ignore[attr-defined]
                rows = list(session.scalars(select(WebhookDelivery)).all())
            return rows if rows and all(r.status == "failed" for r in rows) else None

        [row] = wait_for(settled)
    assert "resolves to 127.0.0.1" in (row.last_error or "")
    assert "private address" in (row.last_error or "")
    assert receiver.seen == []


def test_a_post_goes_to_the_checked_address_with_the_names_host_header(receiver: Receiver) -> None:
    from server.webhooks import _post_to, pinned_url

    _post_to("127.0.0.1", f"http://hooks.example.com:{receiver.port}/x?y=1", {"ok": True}, 5.0)
    assert receiver.seen == [("/x?y=1", f"hooks.example.com:{receiver.port}", {"ok": True})]
    assert pinned_url("https://hooks.example.com/a", "2001:db8::1") == (
        "https://[2001:db8::1]/a",
        {"Host": "hooks.example.com"},
        {"sni_hostname": "hooks.example.com"},
    )


# -- trusted hosts: the DNS-rebinding guard -------------------------------------------------------------------

REBOUND = ("evil.example", "evil.example:8000", "127.0.0.1.evil.example", "localhost.evil.example:8000")


def status_for(client: TestClient, host: str) -> int:
    return client.get("/api/runs", headers={"Host": host}).status_code


def test_a_host_header_the_server_does_not_know_is_refused(tmp_path: Path) -> None:
    with app_client(tmp_path) as client:
        for host in REBOUND:
            answer = client.get("/api/runs", headers={"Host": host})
            assert answer.status_code == 400, host
            assert "trusted_hosts" in answer.json()["detail"]
            assert "CANARY_TRUSTED_HOSTS" in answer.json()["detail"]
        assert client.get("/api/health", headers={"Host": "evil.example"}).status_code == 400
        for host in (
            "localhost",
            "localhost:8000",
            "LocalHost.",
            "127.0.0.1:8000",
            "[::1]:8000",
            "testserver",
        ):
            assert status_for(client, host) == 200, host


def test_the_trusted_hosts_setting_adds_names_and_domains(tmp_path: Path) -> None:
    with app_client(tmp_path, trusted_hosts=["canary.lab.example", "*.corp.example"]) as client:
        for host in ("canary.lab.example", "canary.lab.example:8000", "gpu1.corp.example", "localhost"):
            assert status_for(client, host) == 200, host
        for host in ("corp.example", "lab.example", *REBOUND):
            assert status_for(client, host) == 400, host
    with app_client(tmp_path, trusted_hosts=["*"]) as client:
        assert all(status_for(client, host) == 200 for host in REBOUND)


def test_bound_to_all_interfaces_the_machines_own_name_is_answered(tmp_path: Path) -> None:
    import socket

    with app_client(tmp_path, host="0.0.0.0") as client:
        assert status_for(client, socket.gethostname()) == 200
        assert status_for(client, "evil.example") == 400


def test_a_real_server_refuses_a_rebound_name_but_answers_the_address_it_was_reached_on(
    live_server: Any,
) -> None:
    import httpx

    assert httpx.get(f"{live_server.url}/api/runs", headers={"Host": "evil.example"}).status_code == 400
    assert httpx.get(f"{live_server.url}/api/runs").status_code == 200  # Host: 127.0.0.1:<port>
    assert httpx.get(f"http://localhost:{live_server.port}/api/runs").status_code == 200
