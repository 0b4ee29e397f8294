"""Several server processes on one PostgreSQL database: the same points and alerts as one, live alerts shared.

The PostgreSQL tests skip without CANARY_TEST_POSTGRES_URL (`scripts/test-postgres.sh` starts a throwaway
server). The real servers are `python -m server` subprocesses on loopback: two on two ports on one database
(shared by the module's tests, each with runs of its own), so a test says which process each request goes
to; `--processes N` (one port, the kernel picks the process) is checked on its own.
"""

from __future__ import annotations

import json
import math
import os
import random
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, TypeVar

import httpx
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select, text
from sqlalchemy.orm import Session

from canary.cli import main as canary_main
from rl.collapse import Monitor
from server.__main__ import main as server_main
from server.app import ProcessesError, check_processes, create_app
from server.collapse import AlertHub, CollapseWatch
from server.db import Database, run_migrations
from server.ingest import store_batch, validate_batch
from server.models import DetectorState, Run
from server.settings import Settings
from server.webhooks import WebhookDispatcher
from tests.conftest import REPO_ROOT, TEST_TOKEN, LiveServer, PostgresDatabases, free_port

T = TypeVar("T")
HEADERS = {"Authorization": f"Bearer {TEST_TOKEN}"}
KEYS = ["eval/return", "losses/alpha", "losses/entropy", "losses/grad_norm", "losses/qf_loss"]
STEPS_PER_BATCH = 50
BATCHES = 24
# Non-finite values at these steps: the collapse watch raises (and escalates) alerts on them.
NAN_AT = {
    ("losses/qf_loss", 300),
    ("losses/qf_loss", 301),
    ("losses/grad_norm", 800),
    ("losses/qf_loss", 1000),
}
NAN_BATCH = {"keys": ["losses/qf_loss"], "key": [0], "step": [10], "value": ["NaN"], "wall_time": [1.7e9]}


def wait_for(found: Callable[[], T | None], timeout: float = 20.0) -> T:
    """Poll until `found` answers something (the deadline only bounds a failing test)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = found()
        if value is not None:
            return value
        time.sleep(0.05)
    raise AssertionError(f"nothing after {timeout} s")


@pytest.fixture(scope="module")
def shared_url(postgres_server: PostgresDatabases) -> str:
    """One migrated PostgreSQL database for the module's servers."""
    url = postgres_server.create()
    run_migrations(url)
    return url


@pytest.fixture(scope="module")
def pair(
    shared_url: str, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[LiveServer, LiveServer]]:
    """Two server processes on two ports and one database, started side by side."""
    root = tmp_path_factory.mktemp("pair")
    servers = (
        LiveServer(root / "a", env={"CANARY_DATABASE_URL": shared_url}),
        LiveServer(root / "b", env={"CANARY_DATABASE_URL": shared_url}),
    )
    try:
        with ThreadPoolExecutor(2) as pool:
            # a generous deadline: on a loaded machine a server's imports alone take tens of seconds
            for started in [pool.submit(s.start, 180.0) for s in servers]:
                started.result()
        yield servers
    finally:
        for server in servers:
            server.kill()


def batches(seed: int = 0) -> list[dict[str, Any]]:
    """A run's points as the SDK sends them: every key at every step, in batches of consecutive steps."""
    rng = random.Random(seed)
    out = []
    for b in range(BATCHES):
        points: list[tuple[int, int, Any]] = []
        for step in range(b * STEPS_PER_BATCH, (b + 1) * STEPS_PER_BATCH):
            values = [
                -500 + step / 10 + rng.gauss(0, 20),
                0.2 * math.exp(-step / 2_000) + rng.random() * 0.01,
                -1 + rng.gauss(0, 0.1),
                1 + rng.random(),
                1 + rng.random(),
            ]
            for k, (key, value) in enumerate(zip(KEYS, values, strict=True)):
                points.append((k, step, "NaN" if (key, step) in NAN_AT else value))
        out.append(
            {
                "keys": KEYS,
                "key": [k for k, _, _ in points],
                "step": [s for _, s, _ in points],
                "value": [v for _, _, v in points],
                "wall_time": [1.7e9 + s for _, s, _ in points],
            }
        )
    return out


def new_run(url: str, name: str) -> int:
    response = httpx.post(f"{url}/api/runs", json={"project": "p", "name": name}, headers=HEADERS)
    assert response.status_code in (200, 201), response.text
    return int(response.json()["id"])


def post_all(url: str, run_id: int, sequence: list[dict[str, Any]]) -> None:
    with httpx.Client(base_url=url, headers=HEADERS, timeout=60) as client:
        for body in sequence:
            response = client.post(f"/api/runs/{run_id}/metrics", json=body)
            assert response.status_code == 200, response.text


def stored(url: str, run_id: int) -> tuple[dict[tuple[str, int], Any], list[tuple[Any, ...]]]:
    """A run's points (every key, whole and downsampled from the rollups) and its alerts, as the API answers."""
    points = {}
    with httpx.Client(base_url=url, timeout=30) as client:
        for key in KEYS:
            wanted: list[dict[str, str | int]] = [{"key": key}, {"key": key, "max_points": 40}]
            for params in wanted:
                response = client.get(f"/api/runs/{run_id}/metrics", params=params)
                assert response.status_code == 200, response.text
                points[(key, len(params))] = response.json()["buckets"]
        response = client.get(f"/api/runs/{run_id}/alerts")
    assert response.status_code == 200, response.text
    alerts = sorted(
        (
            a["signature"],
            a["severity"],
            a["onset_step"],
            a["detected_step"],
            json.dumps(a["evidence"], sort_keys=True),
        )
        for a in response.json()
    )
    return points, alerts


def test_two_processes_ingesting_one_run_store_what_one_process_stores(
    pair: tuple[LiveServer, LiveServer],
) -> None:
    """Both processes get every batch of one run at once (a client's retries spread over processes)."""
    first, second = pair
    sequence = batches()
    alone = new_run(first.url, "one process")
    post_all(first.url, alone, sequence)
    expected = stored(first.url, alone)
    assert expected[1], "the batches raise no alert, so the comparison would show nothing"

    run_id = new_run(first.url, "two processes")
    with ThreadPoolExecutor(2) as pool:
        for sent in [pool.submit(post_all, s.url, run_id, sequence) for s in pair]:
            sent.result(timeout=120)
    assert stored(first.url, run_id) == expected
    assert stored(second.url, run_id) == expected


def read_events(
    url: str, params: dict[str, Any], connected: threading.Event
) -> list[tuple[str, dict[str, Any]]]:
    """The events of one SSE stream until it ends (`max_events`), setting `connected` once it is open.

    Read for 40 s at most (a keep-alive comes every 15 s), so a test whose event never comes fails, not hangs.
    """
    events: list[tuple[str, dict[str, Any]]] = []
    event = ""
    deadline = time.monotonic() + 40
    with httpx.stream("GET", f"{url}/api/alerts/stream", params=params, timeout=30) as response:
        assert response.status_code == 200, response.read()
        for line in response.iter_lines():
            if time.monotonic() > deadline:
                break
            if line == ": connected":
                connected.set()
            elif line.startswith("event: "):
                event = line.removeprefix("event: ")
            elif line.startswith("data: "):
                events.append((event, json.loads(line.removeprefix("data: "))))
    return events


def test_an_alert_raised_in_one_process_reaches_a_stream_of_the_other(
    pair: tuple[LiveServer, LiveServer],
) -> None:
    first, second = pair
    run_id = new_run(first.url, "streamed")
    connected = threading.Event()
    with ThreadPoolExecutor(1) as pool:
        listened = pool.submit(read_events, second.url, {"run_id": run_id, "max_events": 1}, connected)
        assert connected.wait(20), "the stream never opened"
        response = httpx.post(f"{first.url}/api/runs/{run_id}/metrics", json=NAN_BATCH, headers=HEADERS)
        assert response.status_code == 200, response.text
        ((event, alert),) = listened.result(timeout=20)
    (stored_alert,) = httpx.get(f"{first.url}/api/runs/{run_id}/alerts").json()
    assert event == "alert.raised"
    assert alert == stored_alert
    assert (alert["signature"], alert["detected_step"]) == ("non_finite", 10)


def test_feeds_of_one_run_from_two_processes_wait_for_each_other(shared_url: str) -> None:
    """While one process feeds a run's detectors, another's feed of the same run waits, then sees what it fed."""
    settings = Settings(database_url=shared_url, token=TEST_TOKEN)
    one, two = Database(shared_url), Database(shared_url)  # two processes' databases: two write locks
    watches = [CollapseWatch(db, settings, WebhookDispatcher(db), AlertHub()) for db in (one, two)]

    def feed(watch: CollapseWatch, session: Session, run_id: int, key: str, start: int) -> None:
        """Store ten points of `key` from `start` with the watch as the after-store hook, as ingest does."""
        steps = list(range(start, start + 10))
        payload = {"keys": [key], "key": [0] * 10, "step": steps, "value": [1.0] * 10, "wall_time": steps}
        store_batch(session, run_id=run_id, batch=validate_batch(payload), after_store=[watch.on_ingest])

    try:
        with one.write() as session:
            run = Run(project="p", name="locked", source="sdk", status="running")
            session.add(run)
            session.flush()
            run_id = run.id
            feed(watches[0], session, run_id, "losses/qf_loss", 0)
        fed, release = threading.Event(), threading.Event()

        def hold() -> None:
            with one.write() as session:
                feed(watches[0], session, run_id, "losses/qf_loss", 10)
                fed.set()
                release.wait(20)  # the transaction stays open, as under a slow batch

        def feed_other() -> None:
            with two.write() as session:
                feed(watches[1], session, run_id, "losses/entropy", 0)

        with ThreadPoolExecutor(2) as pool:
            held = pool.submit(hold)
            assert fed.wait(20)
            other = pool.submit(feed_other)
            with one.read() as session:  # the second feed is waiting for a lock
                wait_for(lambda: session.scalar(text("SELECT 1 FROM pg_locks WHERE NOT granted LIMIT 1")))
            release.set()
            held.result(timeout=20)
            other.result(timeout=20)
        with one.read() as session:
            state = session.scalar(select(DetectorState.state).where(DetectorState.run_id == run_id))
        assert state is not None
        monitor = Monitor.from_state(state["monitor"])
        assert monitor.last_step == {"losses/qf_loss": 19, "losses/entropy": 9}
    finally:
        one.dispose()
        two.dispose()


def test_only_the_leading_process_sends_webhooks(tmp_path: Path, postgres_server: PostgresDatabases) -> None:
    """An alert stored by a process that does not lead is sent by the leader, promptly, and only by it."""
    own_url = postgres_server.create()  # not the module's: one of its servers would lead there
    run_migrations(own_url)
    posted: dict[str, list[dict[str, Any]]] = {"first": [], "second": []}
    apps = []
    for name in posted:
        settings = Settings(
            data_dir=tmp_path / name,
            database_url=own_url,
            token=TEST_TOKEN,
            reaper_interval_s=3600,
            webhooks=["https://hooks.example.com/canary"],
        )
        apps.append(create_app(settings, migrate=False))
    with TestClient(apps[0]) as leading, TestClient(apps[1]) as follower:
        for app, name in zip(apps, posted, strict=True):
            app.state.collapse.dispatcher.post = lambda url, body, timeout, name=name: posted[name].append(
                body
            )
            app.state.collapse.dispatcher.poll_s = 3600  # only a wake-up sends, not the periodic look
        run_id = follower.post("/api/runs", json={"project": "p", "name": "hooked"}, headers=HEADERS).json()[
            "id"
        ]
        assert (
            follower.post(f"/api/runs/{run_id}/metrics", json=NAN_BATCH, headers=HEADERS).status_code == 200
        )
        (body,) = wait_for(lambda: [b for b in posted["first"] if b["run"]["id"] == run_id] or None)
        assert body["alert"]["signature"] == "non_finite"
        assert leading.get("/api/health").status_code == 200
        assert [b for b in posted["second"] if b["run"]["id"] == run_id] == []
        assert apps[0].state.webhook_leader.held  # the first to start leads
        assert not apps[1].state.webhook_leader.held


def test_more_than_one_process_on_sqlite_is_refused_saying_why(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sqlite = Settings(data_dir=tmp_path / "data")
    check_processes(sqlite, 1)
    with pytest.raises(ProcessesError, match="needs PostgreSQL"):
        check_processes(sqlite, 2)
    with pytest.raises(ProcessesError, match="at least 1"):
        check_processes(sqlite, 0)
    with pytest.raises(SystemExit) as exited:
        server_main(["--processes", "3", "--data", str(tmp_path / "data")])
    assert exited.value.code == 2
    message = capsys.readouterr().err
    assert "--processes 3 needs PostgreSQL" in message
    assert "SQLite takes one writer at a time" in message
    # the CLI's server command says the same, and starts nothing
    assert (
        canary_main(
            ["server", "--processes", "2", "--port", str(free_port()), "--data", str(tmp_path / "cli")]
        )
        == 2
    )
    assert "canary server: --processes 2 needs PostgreSQL" in capsys.readouterr().err


def test_processes_flag_serves_one_port_from_several_processes(tmp_path: Path, shared_url: str) -> None:
    port = free_port()
    env = {**os.environ, "CANARY_TOKEN": TEST_TOKEN, "CANARY_DATABASE_URL": shared_url}
    log = (tmp_path / "server.log").open("wb")
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "server",
            "--port",
            str(port),
            "--processes",
            "2",
            "--data",
            str(tmp_path / "d"),
        ],
        cwd=REPO_ROOT,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{port}"
    try:

        def healthy() -> bool | None:
            assert process.poll() is None, (tmp_path / "server.log").read_text()[-3000:]
            try:
                return httpx.get(f"{url}/api/health", timeout=1).status_code == 200 or None
            except httpx.TransportError:
                return None

        wait_for(healthy, timeout=180)
        children = subprocess.run(
            ["pgrep", "-P", str(process.pid), "-f", "spawn_main"], capture_output=True, text=True
        )
        assert len(children.stdout.split()) == 2
        run_id = new_run(url, "one port")
        connected = threading.Event()
        with ThreadPoolExecutor(1) as pool:
            listened = pool.submit(read_events, url, {"run_id": run_id, "max_events": 1}, connected)
            assert connected.wait(20)
            # whichever process stores it, the stream's process hears of it
            with httpx.Client(base_url=url, headers=HEADERS | {"Connection": "close"}) as client:
                assert client.post(f"/api/runs/{run_id}/metrics", json=NAN_BATCH).status_code == 200
            ((event, alert),) = listened.result(timeout=20)
        assert (event, alert["run_id"], alert["signature"]) == ("alert.raised", run_id, "non_finite")
    finally:
        process.terminate()
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=10)
        log.close()


REWRITE_QUERY: dict[str, str | int] = {"metric": "eval/return", "points": 100, "band": "none"}


def steady() -> dict[str, Any]:
    """100 points of 1.0; then REWRITE rewrites step 50 in place (same wall time: the series' summary stays)."""
    steps = list(range(100))
    return {
        "keys": ["eval/return"],
        "key": [0] * 100,
        "step": steps,
        "value": [1.0] * 100,
        "wall_time": [1e9 + s for s in steps],
    }


REWRITE = {"keys": ["eval/return"], "key": [0], "step": [50], "value": [1000.0], "wall_time": [1e9 + 50]}


def test_a_comparison_after_a_rewrite_in_place_shows_the_rewritten_value(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path / "data", token=TEST_TOKEN, reaper_interval_s=3600)
    with TestClient(create_app(settings)) as client:
        run_id = client.post("/api/runs", json={"project": "p", "name": "rewritten"}, headers=HEADERS).json()[
            "id"
        ]
        assert client.post(f"/api/runs/{run_id}/metrics", json=steady(), headers=HEADERS).status_code == 200
        query: dict[str, str | int] = {**REWRITE_QUERY, "run_ids": str(run_id)}
        assert max(client.get("/api/compare", params=query).json()["groups"][0]["center"]) == 1.0
        assert client.post(f"/api/runs/{run_id}/metrics", json=REWRITE, headers=HEADERS).status_code == 200
        assert max(client.get("/api/compare", params=query).json()["groups"][0]["center"]) == 1000.0


def test_a_comparison_in_one_process_shows_what_the_other_stored(pair: tuple[LiveServer, LiveServer]) -> None:
    """The process that answers a comparison has it cached from before the other process rewrote a point."""
    first, second = pair
    run_id = new_run(first.url, "compared")
    post_all(first.url, run_id, [steady()])
    query: dict[str, str | int] = {**REWRITE_QUERY, "run_ids": str(run_id)}
    assert max(httpx.get(f"{second.url}/api/compare", params=query).json()["groups"][0]["center"]) == 1.0
    post_all(first.url, run_id, [REWRITE])
    assert max(httpx.get(f"{second.url}/api/compare", params=query).json()["groups"][0]["center"]) == 1000.0
