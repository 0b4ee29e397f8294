"""What an unauthenticated reader can make the server spend: a budget on the Compare bootstrap, its results
cached; Rerun viewers started only by an authorized POST, reused rather than churned, stopped when idle, and
gone with the server.
"""

from __future__ import annotations

import random
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from metric_series import columnar_body

from server.app import create_app
from server.services import compare_service
from server.settings import Settings

TOKEN = "test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def app_client(tmp_path: Path, **overrides: Any) -> TestClient:
    settings = Settings(data_dir=tmp_path / "data", token=TOKEN, reaper_interval_s=3600, **overrides)
    return TestClient(create_app(settings))


def seeded_runs(client: TestClient, n: int = 3) -> str:
    """`n` runs of one group with a noisy curve each (fresh numbers every call); their ids as run_ids."""
    ids = []
    for seed in range(n):
        body = {"project": "p", "name": f"s{seed}", "group": "g", "config": {"algo": "sac"}}
        run_id = client.post("/api/runs", json=body, headers=AUTH).json()["id"]
        curve = [(step * 100, step + random.random()) for step in range(50)]
        answer = client.post(
            f"/api/runs/{run_id}/metrics", json=columnar_body({"eval/return": curve}), headers=AUTH
        )
        assert answer.status_code == 200, answer.text
        ids.append(str(run_id))
    return ",".join(ids)


@pytest.fixture
def counted_bootstraps(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Counts every call of the statistics' summarize (the bootstrap), with the cache emptied first."""
    calls: list[int] = []
    real = compare_service.compare.summarize

    def counting(*args: Any, **kwargs: Any) -> Any:
        calls.append(kwargs.get("resamples", 0))
        return real(*args, **kwargs)

    monkeypatch.setattr(compare_service.compare, "summarize", counting)
    compare_service._summaries.clear()
    return calls


def test_a_compare_over_the_cost_budget_is_a_422_before_any_bootstrap(
    tmp_path: Path, counted_bootstraps: list[int]
) -> None:
    with app_client(tmp_path) as client:
        run_ids = seeded_runs(client)
        query: dict[str, Any] = {
            "run_ids": run_ids,
            "metric": "eval/return",
            "center": "iqm",
            "resamples": 50_000,
            "points": 5000,
        }
        answer = client.get("/api/compare", params=query)
        assert answer.status_code == 422, answer.text
        [detail] = answer.json()["detail"]
        assert detail["loc"] == ["query", "resamples"]
        assert "750,000,000 bootstrap draws" in detail["msg"]
        assert "budget of 100,000,000" in detail["msg"]
        assert counted_bootstraps == []
        # The same numbers without a bootstrap cost nothing to resample, and are answered.
        assert (
            client.get("/api/compare", params={**query, "center": "mean", "band": "t95"}).status_code == 200
        )
        assert (
            client.get("/api/compare", params={**query, "resamples": 2000, "points": 200}).status_code == 200
        )


def test_the_compare_budget_is_a_server_setting(tmp_path: Path) -> None:
    with app_client(tmp_path, compare_max_cost=1_000_000) as client:
        query: dict[str, Any] = {
            "run_ids": seeded_runs(client),
            "metric": "eval/return",
            "band": "bootstrap95",
        }
        answer = client.get("/api/compare", params=query)  # 2000 resamples × 3 runs × 200 points
        assert answer.status_code == 422
        assert "budget of 1,000,000" in answer.text
        assert client.get("/api/compare", params={**query, "points": 150}).status_code == 200


def test_a_repeated_compare_is_answered_from_the_cache_until_its_data_change(
    tmp_path: Path, counted_bootstraps: list[int]
) -> None:
    with app_client(tmp_path) as client:
        run_ids = seeded_runs(client)
        query: dict[str, Any] = {
            "run_ids": run_ids,
            "metric": "eval/return",
            "band": "bootstrap95",
            "resamples": 5000,
        }
        first = client.get("/api/compare", params=query).json()
        assert counted_bootstraps == [5000]
        for _ in range(3):
            assert client.get("/api/compare", params=query).json() == first
        assert client.get("/api/compare", params={**query, "format": "csv"}).status_code == 200
        assert counted_bootstraps == [5000]
        run_id = run_ids.split(",")[0]
        more = columnar_body({"eval/return": [(5000, 100.0)]})
        assert client.post(f"/api/runs/{run_id}/metrics", json=more, headers=AUTH).status_code == 200
        changed = client.get("/api/compare", params=query).json()
        assert counted_bootstraps == [5000, 5000]
        assert changed != first


# -- Rerun viewers -------------------------------------------------------------------------------------------

FAKE_RERUN = """#!{python}
import socket, sys, time
args = sys.argv[1:]
ports = [int(args[args.index(flag) + 1]) for flag in ("--web-viewer-port", "--port")]
sockets = []
for port in ports:
    s = socket.socket()
    s.bind(("127.0.0.1", port))
    s.listen()
    sockets.append(s)
while True:
    time.sleep(1)
"""


@pytest.fixture
def fake_rerun(tmp_path: Path) -> str:
    """A stand-in for `rerun --serve-web`: listens on the two ports it is given and idles."""
    path = tmp_path / "rerun"
    path.write_text(FAKE_RERUN.format(python=sys.executable))
    path.chmod(0o755)
    return str(path)


def gone(pid: int) -> bool:
    """True once `pid` has exited (a zombie nobody reaped yet counts as exited)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


class RecordingPool:
    """Stands in for the app's ViewerPool and records what was opened."""

    def __init__(self) -> None:
        self.opened: list[Path] = []

    def open(self, path: Path) -> str:
        self.opened.append(path)
        return "http://127.0.0.1:1/?url=x"

    def close(self) -> None:
        pass


def test_a_viewer_is_started_only_by_an_authorized_post(tmp_path: Path) -> None:
    with app_client(tmp_path) as client:
        run_id = client.post("/api/runs", json={"project": "p"}, headers=AUTH).json()["id"]
        directory = Path(client.app.state.settings.artifacts) / "runs" / str(run_id) / "recordings"  # type: ignore[attr-defined]
        directory.mkdir(parents=True)
        (directory / "eval.rrd").write_bytes(b"RRF2")
        pool = RecordingPool()
        client.app.state.rerun_viewers = pool  # type: ignore[attr-defined]
        viewer = client.get(f"/api/runs/{run_id}/recordings").json()["recordings"][0]["viewer"]
        assert (
            client.get(viewer, follow_redirects=False).status_code == 405
        )  # a cross-site <img> does nothing
        assert client.post(viewer).status_code == 401
        assert pool.opened == []
        answer = client.post(viewer, headers=AUTH)
        assert answer.status_code == 200
        assert answer.json()["url"] == "http://127.0.0.1:1/?url=x"
        assert pool.opened == [directory.resolve() / "eval.rrd"]


def test_alternating_requests_reuse_viewers_instead_of_killing_and_restarting_them(
    tmp_path: Path, fake_rerun: str
) -> None:
    from server.services.recordings import ViewerPool, ViewersBusy

    files = [tmp_path / f"{name}.rrd" for name in "abc"]
    pool = ViewerPool(max_viewers=2, idle_s=600, replace_after_s=60, binary=fake_rerun)
    try:
        url_a, url_b = pool.open(files[0], now=0), pool.open(files[1], now=1)
        first = sorted(pool.pids())
        for t in range(2, 12):
            assert pool.open(files[t % 2], now=t) == (url_a, url_b)[t % 2]
            with pytest.raises(ViewersBusy, match="try again in"):
                pool.open(files[2], now=t + 0.5)
        assert sorted(pool.pids()) == first  # nothing killed, nothing restarted
        assert pool.running() == 2
        # Once a viewer has sat unopened long enough, a new file may take its slot: the least recent goes.
        pool.open(files[2], now=100)
        assert pool.running() == 2
        assert pool.open(files[1], now=101) == url_b
        assert gone(first[0]) or gone(first[1])
    finally:
        pool.close()
    assert all(gone(pid) for pid in first)


def test_an_idle_viewer_is_stopped_after_the_timeout(tmp_path: Path, fake_rerun: str) -> None:
    from server.services.recordings import ViewerPool

    pool = ViewerPool(max_viewers=2, idle_s=30, binary=fake_rerun)
    try:
        pool.open(tmp_path / "a.rrd", now=0)
        [pid] = pool.pids()
        pool.open(tmp_path / "a.rrd", now=20)  # opened again: the idle clock starts over
        assert pool.expire(now=45) == 1
        assert not gone(pid)
        assert pool.expire(now=51) == 0
        deadline = time.monotonic() + 10
        while not gone(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert gone(pid)
    finally:
        pool.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the parent-death signal is Linux's")
def test_viewers_die_when_the_server_is_killed(tmp_path: Path, fake_rerun: str) -> None:
    # The server's pool in a process of its own, opened from a short-lived request thread as the API does.
    script = f"""
import sys, threading, time
from pathlib import Path
from server.services.recordings import ViewerPool
pool = ViewerPool(binary={fake_rerun!r})
request = threading.Thread(target=pool.open, args=(Path({str(tmp_path / "a.rrd")!r}),))
request.start(); request.join()
print(pool.pids()[0], flush=True)
time.sleep(600)
"""
    server = subprocess.Popen(
        [sys.executable, "-c", script], stdout=subprocess.PIPE, cwd=Path(__file__).parent.parent
    )
    try:
        assert server.stdout is not None
        pid = int(server.stdout.readline())
        time.sleep(0.5)
        assert not gone(pid), "the viewer must outlive the request thread that started it"
        server.kill()  # kill -9: no atexit, no lifespan
        server.wait(timeout=10)
        deadline = time.monotonic() + 10
        while not gone(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert gone(pid), "the viewer outlived the server"
    finally:
        if server.poll() is None:
            server.kill()
