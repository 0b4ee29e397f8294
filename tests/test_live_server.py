"""The test servers of tests/conftest.py when two test processes pick ports at once (`make test` runs two)."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path

import conftest
import httpx
import pytest
from conftest import LiveServer


@pytest.fixture
def servers() -> Iterator[list[LiveServer]]:
    """LiveServers a test starts; all killed at teardown."""
    started: list[LiveServer] = []
    yield started
    for server in started:
        server.kill()


def test_a_server_whose_picked_port_was_taken_starts_on_another(
    tmp_path: Path, servers: list[LiveServer]
) -> None:
    server = LiveServer(tmp_path / "data")
    servers.append(server)
    taken = server.port
    with socket.socket() as squatter:  # something else binds the port between the pick and the server's bind
        squatter.bind(("127.0.0.1", taken))
        squatter.listen()
        server.start()
        assert server.port != taken
        assert server.url == f"http://127.0.0.1:{server.port}"
        assert httpx.get(f"{server.url}/api/health", timeout=10).status_code == 200
        assert server.listens()
    moved_to = server.port
    server.stop()
    server.start()  # once it has answered, a restart comes back on the same port, as a test relies on
    assert server.port == moved_to
    assert server.listens()


def test_a_server_never_takes_another_servers_answer_for_its_own(
    tmp_path: Path, servers: list[LiveServer], monkeypatch: pytest.MonkeyPatch
) -> None:
    other = LiveServer(tmp_path / "other-data")
    servers.append(other)
    other.start()
    # The next pick lands on the port the other server listens on, as a pick by another process can.
    picks = iter([other.port])
    real_free_port = conftest.free_port
    monkeypatch.setattr(conftest, "free_port", lambda: next(picks, None) or real_free_port())
    server = LiveServer(tmp_path / "mine-data")
    servers.append(server)
    assert server.port == other.port
    server.start()
    assert server.port != other.port
    assert server.listens()
    assert other.listens()
    run = httpx.post(f"{server.url}/api/runs", json={"project": "mine"}, headers=server.headers, timeout=10)
    assert run.status_code == 201, run.text
    assert httpx.get(f"{other.url}/api/runs", timeout=10).json()["total"] == 0
