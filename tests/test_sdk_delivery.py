"""The SDK's buffer, back-off, spool and replay, against an in-memory server and a fake clock."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any

import httpx
import pytest

import canary
from canary.batch import Batch
from canary.client import CanaryClient
from canary.commands.sync import discover, sync_file
from canary.delivery import Delivery, RetryPolicy
from canary.errors import CanaryError
from canary.spool import scan

SERVER = "http://canary.test"


class MemoryServer:
    """The ingest side of the REST API in memory, as an httpx transport: it can be down, or refuse."""

    def __init__(self) -> None:
        self.points: dict[tuple[int, str, int], Any] = {}
        self.batches: list[tuple[int, list[int]]] = []  # (run, steps) in arrival order
        self.runs: dict[int, dict[str, Any]] = {}
        self.down = False
        self.refuse: int | None = None  # answer every metrics POST with this status
        self.bad_value: Any = object()  # a value that gets the whole batch a 422
        self.calls = 0

    def transport(self) -> httpx.MockTransport:
        return httpx.MockTransport(self.handle)

    def client(self) -> CanaryClient:
        return CanaryClient(SERVER, "tok", transport=self.transport())

    def handle(self, request: httpx.Request) -> httpx.Response:
        self.calls += 1
        if self.down:
            raise httpx.ConnectError("connection refused", request=request)
        path = request.url.path
        body = json.loads(request.content) if request.content else {}
        if path == "/api/runs" and request.method == "POST":
            run_id = len(self.runs) + 1
            self.runs[run_id] = {**body, "id": run_id, "status": "running"}
            return httpx.Response(201, json={"id": run_id})
        parts = path.split("/")
        run_id = int(parts[3])
        if run_id not in self.runs:
            return httpx.Response(404, json={"detail": f"run {run_id} not found"})
        if path.endswith("/metrics"):
            if self.refuse is not None:
                return httpx.Response(self.refuse, json={"detail": "refused"})
            for i, v in enumerate(body["value"]):
                if v == self.bad_value:
                    return httpx.Response(422, json={"detail": f"point {i}: bad value"})
            keys = body["keys"]
            for k, s, v in zip(body["key"], body["step"], body["value"], strict=True):
                self.points[(run_id, keys[k], s)] = v
            self.batches.append((run_id, list(body["step"])))
            return httpx.Response(200, json={"accepted": len(body["step"])})
        if path.endswith("/finish"):
            self.runs[run_id].update(status=body.get("status", "finished"), summary=body.get("summary"))
            return httpx.Response(200, json=self.runs[run_id])
        return httpx.Response(200, json=self.runs[run_id])


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def batch(steps: range, key: str = "loss") -> Batch:
    n = len(steps)
    return Batch([key], [0] * n, list(steps), [float(s) for s in steps], [1.0] * n)


def delivery(server: MemoryServer, tmp_path: Path, clock: Clock, **policy: Any) -> Delivery:
    server.runs.setdefault(1, {"id": 1})
    return Delivery(
        server.client(),
        run_id=1,
        server=SERVER,
        spool_dir=tmp_path,
        policy=RetryPolicy(jitter=0, **policy),
        clock=clock,
    )


def test_backoff_schedule_is_exponential_capped_and_jittered_down() -> None:
    policy = RetryPolicy(base=0.5, factor=2, cap=30, jitter=0)
    assert [policy.delay(n) for n in range(1, 10)] == [0.5, 1, 2, 4, 8, 16, 30, 30, 30]
    jittered = RetryPolicy(base=1, cap=8, jitter=0.5)
    assert jittered.delay(3, rng=lambda: 1.0) == 2.0
    assert jittered.delay(3, rng=lambda: 0.0) == 4.0
    with pytest.raises(CanaryError, match="jitter"):
        RetryPolicy(jitter=1.5)


def test_outage_spools_backs_off_then_replays_in_order(tmp_path: Path) -> None:
    server, clock = MemoryServer(), Clock()
    d = delivery(server, tmp_path, clock)
    d.put(batch(range(0, 10)))
    assert d.pump() is None
    assert len(server.batches) == 1

    server.down = True
    d.put(batch(range(10, 20)))
    delays = []
    for _ in range(4):
        delay = d.pump()
        assert delay is not None
        delays.append(delay)
        assert d.pump() == pytest.approx(delay)  # asked again too early: it only waits
        clock.now += delay
        d.put(batch(range(20 + 10 * len(delays), 30 + 10 * len(delays))))
    assert delays == [0.5, 1.0, 2.0, 4.0]
    # Everything undelivered is on disk, not only in memory.
    assert d.pending_points() == 0
    spool_files = list(tmp_path.glob("run-1-*.spool"))
    assert len(spool_files) == 1
    assert len(scan(spool_files[0]).records) >= 5

    server.down = False
    assert d.pump() is None
    assert d.idle()
    arrival = [steps[0] for _, steps in server.batches]
    assert arrival == sorted(arrival)  # replayed in the order they were logged
    assert sorted(s for (_, _, s) in server.points) == list(range(0, 20)) + list(range(30, 70))
    assert not list(tmp_path.glob("*.spool"))  # delivered spools are removed
    assert d.delivered == 60


def test_a_batch_with_one_bad_point_is_bisected_and_the_rest_delivered(tmp_path: Path, caplog: Any) -> None:
    server, clock = MemoryServer(), Clock()
    server.bad_value = 13.0
    d = delivery(server, tmp_path, clock)
    d.put(batch(range(0, 32)))
    with caplog.at_level(logging.WARNING, logger="canary"):
        assert d.pump() is None
    assert sorted(s for (_, _, s) in server.points) == [s for s in range(32) if s != 13]
    assert d.set_aside.points == 1
    assert d.idle()
    assert server.calls <= 2 * 6 + 1  # halving, never retrying the refused batch as it was
    assert "refused 1 point(s) for good" in caplog.text


def test_permanent_refusal_is_reported_not_retried_forever(tmp_path: Path, caplog: Any) -> None:
    server, clock = MemoryServer(), Clock()
    server.refuse = 404
    d = delivery(server, tmp_path, clock)
    with caplog.at_level(logging.WARNING, logger="canary"):
        for start in range(0, 50, 10):
            d.put(batch(range(start, start + 10)))
            d.pump()
    assert server.calls == 5
    assert d.set_aside.points == 50
    assert d.idle()
    assert len(caplog.records) == 1  # the same refusal is reported once, not per batch
    (kept,) = tmp_path.glob("run-1-*.rejected")  # kept, not dropped
    assert sum(1 for r in scan(kept).records if r.kind == b"M") == 5


def test_a_refused_token_stops_sending_and_keeps_points_for_sync(tmp_path: Path) -> None:
    server, clock = MemoryServer(), Clock()
    server.refuse = 401
    d = delivery(server, tmp_path, clock)
    d.put(batch(range(0, 10)))
    assert d.pump() is None
    assert d.stalled
    assert "token" in d.stalled
    d.put(batch(range(10, 20)))
    d.pump()
    assert server.calls == 1
    assert d.set_aside.points == 0
    (path,) = tmp_path.glob("run-1-*.spool")
    d.close()
    # The right token later: `canary sync` uploads what was kept.
    server.refuse = None
    result = sync_file(path, server=SERVER, token="tok", transport=server.transport())
    assert result.points == 20
    assert sorted(s for (_, _, s) in server.points) == list(range(20))
    assert not path.exists()


def test_retrying_gives_up_after_the_configured_time_but_keeps_the_spool(tmp_path: Path) -> None:
    server, clock = MemoryServer(), Clock()
    server.down = True
    d = delivery(server, tmp_path, clock, give_up_after=60)
    d.put(batch(range(0, 10)))
    while (delay := d.pump()) is not None:
        clock.now += delay
    assert d.stalled
    assert "gave up" in d.stalled
    assert 60 <= clock.now - 1000.0 < 60 + 30
    assert list(tmp_path.glob("run-1-*.spool"))
    # A finish asks for one more try, which now succeeds.
    server.down = False
    d.retry_now()
    assert d.pump() is None
    assert d.idle()
    assert len(server.points) == 10


def test_a_new_process_replays_the_spool_a_crashed_one_left(tmp_path: Path) -> None:
    server, clock = MemoryServer(), Clock()
    server.down = True
    crashed = delivery(server, tmp_path, clock)
    crashed.put(batch(range(0, 10)))
    crashed.pump()
    crashed.spool.close()  # the process died: its file stays, its lock goes
    server.down = False
    resumed = delivery(server, tmp_path, clock)
    resumed.put(batch(range(10, 20)))
    assert resumed.pump() is None
    assert resumed.idle()
    assert [steps[0] for _, steps in server.batches] == [0, 10]  # the dead process's points first
    assert not list(tmp_path.glob("*.spool"))


def test_run_log_batches_by_size_and_finish_delivers_everything(tmp_path: Path) -> None:
    server = MemoryServer()
    run = canary.init(
        "proj",
        config={"lr": 3e-4, "inf": math.inf},
        server=SERVER,
        token="tok",
        spool_dir=tmp_path,
        batch_points=100,
        flush_interval=30,  # only size (and finish) trigger sends here
        transport=server.transport(),
    )
    assert run.id == 1
    assert server.runs[1]["config"] == {"lr": 3e-4, "inf": "Infinity"}
    for step in range(105):
        run.log({"a": step, "b": -step, "nan": math.nan}, step=step)
    run.finish(status="succeeded", summary={"best": 1.5})
    assert len(server.points) == 315
    assert server.points[(1, "nan", 7)] == "NaN"
    assert server.points[(1, "b", 104)] == -104
    assert all(len(steps) <= 100 for _, steps in server.batches)
    assert server.runs[1]["status"] == "succeeded"
    assert server.runs[1]["summary"] == {"best": 1.5}
    assert run.finished
    assert not list(tmp_path.iterdir())


def test_default_steps_count_up_from_the_last_one(tmp_path: Path) -> None:
    server = MemoryServer()
    with canary.init("p", server=SERVER, spool_dir=tmp_path, transport=server.transport()) as run:
        run.log({"x": 1})
        run.log({"x": 2})
        run.log({"x": 3}, step=100)
        run.log({"x": 4})
    assert sorted(s for (_, _, s) in server.points) == [0, 1, 100, 101]


def test_bad_input_is_named(tmp_path: Path) -> None:
    server = MemoryServer()
    run = canary.init("p", server=SERVER, spool_dir=tmp_path, transport=server.transport())
    with pytest.raises(CanaryError, match="'loss' must be a number"):
        run.log({"ok": 1.0, "loss": "high"})
    with pytest.raises(CanaryError, match="step must be an integer"):
        run.log({"x": 1}, step=1.5)  # type: ignore[arg-type]
    with pytest.raises(CanaryError, match="step must be >= 0"):
        run.log({"x": 1}, step=-1)
    with pytest.raises(CanaryError, match="non-empty strings"):
        run.log({"": 1})
    run.finish()
    with pytest.raises(CanaryError, match="finished"):
        run.log({"x": 1})
    with pytest.raises(CanaryError, match="mode must be"):
        canary.init("p", mode="shadow")  # type: ignore[arg-type]
    with pytest.raises(CanaryError, match="project"):
        canary.init("", mode="offline")
    with pytest.raises(CanaryError, match="JSON-serializable"):
        canary.init("p", mode="offline", config={"f": object()}, spool_dir=tmp_path)
    with pytest.raises(CanaryError, match="does not exist"):
        canary.init("p", run_id=99, server=SERVER, spool_dir=tmp_path, transport=server.transport())


def test_unreachable_server_at_create_is_a_clear_error(tmp_path: Path) -> None:
    server = MemoryServer()
    server.down = True
    with pytest.raises(CanaryError, match="mode='offline'"):
        canary.init("p", server=SERVER, spool_dir=tmp_path, init_timeout=0, transport=server.transport())


def test_attach_with_the_server_away_spools_and_finish_keeps_the_rest(tmp_path: Path, caplog: Any) -> None:
    server = MemoryServer()
    server.runs[5] = {"id": 5}
    server.down = True
    run = canary.init("p", run_id=5, server=SERVER, spool_dir=tmp_path, transport=server.transport())
    for step in range(20):
        run.log({"loss": step}, step=step)
    with caplog.at_level(logging.WARNING, logger="canary"):
        run.finish(status="succeeded", timeout=0.2)
    assert "not yet delivered" in caplog.text
    (path,) = tmp_path.glob("run-5-*.spool")
    server.down = False
    result = sync_file(path, server=SERVER, token="tok", transport=server.transport())
    assert result.points == 20
    assert result.finished
    assert server.runs[5]["status"] == "succeeded"


def test_offline_log_and_sync_round_trip(tmp_path: Path) -> None:
    run = canary.init(
        "proj",
        name="offline-1",
        group="g",
        config={"seed": 3},
        tags=["a"],
        mode="offline",
        spool_dir=tmp_path,
    )
    assert run.id is None
    assert run.path is not None
    for step in range(50):
        run.log({"eval/return": step * 0.5, "losses/qf_loss": math.inf if step == 7 else 1.0}, step=step)
    run.finish(status="succeeded")
    (path,) = discover(tmp_path)
    assert path == run.path

    server = MemoryServer()
    server.down = True
    with pytest.raises(CanaryError, match="run `canary sync` again"):
        sync_file(path, server=SERVER, token="tok", transport=server.transport())
    assert path.exists()
    server.down = False
    result = sync_file(path, server=SERVER, token="tok", transport=server.transport())
    assert result.created
    assert result.finished
    assert result.points == 100
    meta = server.runs[result.run_id]
    assert (meta["project"], meta["name"], meta["group"], meta["config"], meta["tags"]) == (
        "proj",
        "offline-1",
        "g",
        {"seed": 3},
        ["a"],
    )
    assert meta["status"] == "succeeded"
    assert server.points[(result.run_id, "losses/qf_loss", 7)] == "Infinity"
    assert not path.exists()
    assert discover(tmp_path) == []  # retired as .synced, not synced twice


def test_an_interrupted_sync_resumes_into_the_same_run(tmp_path: Path) -> None:
    run = canary.init("proj", mode="offline", spool_dir=tmp_path)
    for step in range(10):
        run.log({"x": step}, step=step)
    run.finish()
    server = MemoryServer()
    server.refuse = 503  # the run gets created, then the upload fails
    with pytest.raises(CanaryError):
        sync_file(run.path, server=SERVER, token="tok", transport=server.transport())  # type: ignore[arg-type]
    server.refuse = None
    result = sync_file(run.path, server=SERVER, token="tok", transport=server.transport())  # type: ignore[arg-type]
    assert not result.created
    assert result.run_id == 1
    assert len(server.runs) == 1
    assert result.points == 10


def test_sync_refuses_a_file_that_is_not_a_canary_log(tmp_path: Path) -> None:
    path = tmp_path / "notes.txt"
    path.write_text("hello")
    with pytest.raises(CanaryError, match="not a Canary offline log"):
        sync_file(path, server=SERVER, token=None)
    assert path.read_text() == "hello"


def test_an_unfinished_run_is_flushed_and_finished_at_exit(tmp_path: Path) -> None:
    import subprocess
    import sys

    script = (
        "import canary\n"
        "run = canary.init('p', mode='offline')\n"
        "for s in range(100):\n"
        "    run.log({'x': s}, step=s)\n"
    )
    env = {**__import__("os").environ, "CANARY_SPOOL_DIR": str(tmp_path)}
    subprocess.run([sys.executable, "-c", script], env=env, check=True, timeout=60)
    (path,) = discover(tmp_path)
    found = scan(path)
    kinds = [r.kind for r in found.records]
    assert kinds[0] == b"H"
    assert kinds[-1] == b"F"
    steps = [s for r in found.records if r.kind == b"M" for s in r.json()["step"]]
    assert steps == list(range(100))


def test_canary_sync_cli_names_a_missing_path_and_reports_nothing_to_do(
    tmp_path: Path, monkeypatch: Any, capsys: Any
) -> None:
    from canary.cli import main

    assert main(["sync", str(tmp_path / "missing.canary")]) == 2
    assert "missing.canary: no such file" in capsys.readouterr().err
    monkeypatch.setenv("CANARY_SPOOL_DIR", str(tmp_path))
    assert main(["sync"]) == 0
    assert "nothing to upload" in capsys.readouterr().out


def test_names_that_lived_in_canary_sdk_still_import_from_it() -> None:
    """The batch and delivery moved to canary.batch and canary.delivery; scripts importing them from
    canary.sdk, and `canary.init`/`canary.Run`, keep working and name the same objects."""
    from canary import batch, delivery, sdk

    for name in ("EMPTY_BATCH", "KEY_PATTERN", "MAX_KEY_LENGTH", "MAX_STEP", "Batch", "isolate_refused"):
        assert getattr(sdk, name) is getattr(batch, name), name
    for name in ("Delivery", "MetricsTransport", "OfflineWriter", "RetryPolicy"):
        assert getattr(sdk, name) is getattr(delivery, name), name
    assert set(sdk.__all__) >= {"DEFAULT_SERVER", "Run", "init", "key_problem"}
    assert all(hasattr(sdk, name) for name in sdk.__all__)
    assert canary.init is sdk.init
    assert canary.Run is sdk.Run
    from canary.version import __version__

    assert canary.__version__ == __version__
