"""The SDK at the server's pace: batches cut one at a time from the buffer, at exact sizes, in logged order,
every point delivered once, spooled while the server is away, and encoded exactly (NaN and infinities too)."""

from __future__ import annotations

import gc
import json
import math
import threading
from pathlib import Path
from typing import Any

import httpx
import pytest

import canary
from canary import batch as batch_module
from canary.batch import Batch
from canary.client import CanaryClient
from canary.delivery import Delivery, RetryPolicy
from canary.nonfinite import dumps
from canary.sdk import Run
from canary.spool import KIND_METRICS, scan

SERVER = "http://canary.test"


class PacedServer:
    """The ingest side of the API as an httpx transport that keeps every point sent, in arrival order.

    `gate` (when set) holds each metrics POST until the test releases it, so a test can log while a batch is
    in flight; `down` refuses connections, as a server that is away does.
    """

    def __init__(self) -> None:
        self.sent: list[tuple[str, int, Any, float]] = []  # (key, step, value, wall_time) in arrival order
        self.batches: list[int] = []  # points per batch, in arrival order
        self.down = False
        self.gate: threading.Semaphore | None = None
        self.arrived = threading.Semaphore(0)  # released as each held batch arrives

    def transport(self) -> httpx.MockTransport:
        return httpx.MockTransport(self.handle)

    def handle(self, request: httpx.Request) -> httpx.Response:
        path = request.url.path
        if path == "/api/runs":
            return httpx.Response(201, json={"id": 1})
        if self.down:
            raise httpx.ConnectError("connection refused", request=request)
        if path.endswith("/metrics"):
            body = json.loads(request.content)
            if self.gate is not None and body["step"]:
                self.arrived.release()
                assert self.gate.acquire(timeout=30), "the test never released the batch"
            keys = body["keys"]
            for k, s, v, w in zip(body["key"], body["step"], body["value"], body["wall_time"], strict=True):
                self.sent.append((keys[k], s, v, w))
            if body["step"]:
                self.batches.append(len(body["step"]))
            return httpx.Response(200, json={"accepted": len(body["step"])})
        return httpx.Response(200, json={"id": 1, "status": "finished"})


def paced_run(server: PacedServer, tmp_path: Path, **settings: Any) -> Run:
    """A run logging to `server`, spooling under `tmp_path`, quiet, with the sender settings given."""
    return canary.init(
        "p", server=SERVER, spool_dir=tmp_path, transport=server.transport(), quiet=True, **settings
    )


def test_batches_are_cut_at_batch_points_across_log_calls_in_logged_order(tmp_path: Path) -> None:
    server = PacedServer()
    run = paced_run(server, tmp_path, batch_points=7, flush_interval=30)  # only size and finish send here
    for step in range(20):  # 3 points a call: batches end inside calls
        run.log({"a": step, "b": -step, "c": step * 0.5}, step=step)
    run.finish()
    assert server.batches == [7] * 8 + [4]
    assert [(k, s) for k, s, _, _ in server.sent] == [(k, s) for s in range(20) for k in ("a", "b", "c")]
    assert [v for _, _, v, _ in server.sent] == [x for s in range(20) for x in (s, -s, s * 0.5)]
    # A call cut across two batches keeps one wall time for all its points.
    walls: dict[int, set[float]] = {}
    for _, s, _, w in server.sent:
        walls.setdefault(s, set()).add(w)
    assert all(len(w) == 1 for w in walls.values())
    assert not list(tmp_path.iterdir())


def test_the_sender_holds_one_batch_in_flight_not_the_whole_backlog(tmp_path: Path) -> None:
    server = PacedServer()
    server.gate = threading.Semaphore(0)
    run = paced_run(server, tmp_path, batch_points=10)
    run.log({f"k{i}": i for i in range(10)}, step=0)  # a full batch wakes the sender, which sends it
    assert server.arrived.acquire(timeout=10)
    for step in range(1, 50):  # 490 more points logged while the server holds the first batch
        run.log({f"k{i}": i for i in range(10)}, step=step)
    server.gate.release()
    assert server.arrived.acquire(timeout=10)  # the second batch is in flight, the backlog behind it
    assert run._delivery is not None
    assert isinstance(run._delivery, Delivery)
    assert run._delivery.pending_points() <= 10  # the backlog waits in the buffer, not as built batches
    for _ in range(49):
        server.gate.release()
    run.finish()
    assert server.batches == [10] * 50
    assert len(server.sent) == len({(k, s) for k, s, _, _ in server.sent}) == 500


def test_what_is_logged_while_a_short_batch_is_sent_waits_for_the_next_wake(tmp_path: Path) -> None:
    """A short batch is everything logged so far; the few points logged while it is in flight go at the next
    wake (flush interval, a full batch, flush or finish), not in a request of their own right after it: a
    sender that kept sending them kept itself and the server busy beside the training loop (11-14% slower)."""
    server = PacedServer()
    server.gate = threading.Semaphore(0)
    run = paced_run(server, tmp_path, batch_points=1000, flush_interval=30)
    run.log({"a": 1.0, "b": 2.0}, step=0)
    flusher = threading.Thread(target=run.flush, daemon=True)  # wakes the sender now
    flusher.start()
    assert server.arrived.acquire(timeout=10)  # the short batch is in flight
    run.log({"a": 3.0, "b": 4.0}, step=1)  # logged meanwhile
    server.gate.release()
    assert not server.arrived.acquire(timeout=1.0), "the points logged meanwhile were sent at once"
    server.gate.release()
    run.finish()
    flusher.join(timeout=10)
    assert server.batches == [2, 2]


def test_finish_delivers_everything_logged_faster_than_the_server_takes_it(tmp_path: Path) -> None:
    server = PacedServer()
    run = paced_run(server, tmp_path, batch_points=64)
    for step in range(3000):
        run.log({"x": step, "y": 2 * step}, step=step)
    run.finish()
    assert len(server.sent) == 6000
    assert [s for k, s, _, _ in server.sent if k == "x"] == list(range(3000))
    assert all(n <= 64 for n in server.batches)
    assert not list(tmp_path.iterdir())


def test_a_server_gone_mid_backlog_spools_the_rest_then_delivers_it_once(tmp_path: Path) -> None:
    server = PacedServer()
    server.gate = threading.Semaphore(0)
    run = paced_run(server, tmp_path, batch_points=10, retry=RetryPolicy(base=0.05, cap=0.1))
    run.log({f"k{i}": i for i in range(10)}, step=0)
    assert server.arrived.acquire(timeout=10)
    for step in range(1, 30):
        run.log({f"k{i}": step for i in range(10)}, step=step)
    server.down = True
    server.gate.release()  # the first batch lands; the next one finds the server gone
    assert run._delivery is not None
    assert isinstance(run._delivery, Delivery)
    delivery = run._delivery
    for _ in range(200):  # the whole backlog reaches the spool on disk, not only the batch that failed
        spool = delivery.spool.path()
        if spool is not None and spool.exists():
            spooled = sum(
                len(json.loads(r.payload)["step"]) for r in scan(spool).records if r.kind == KIND_METRICS
            )
            if spooled == 290:
                break
        threading.Event().wait(0.05)
    else:
        pytest.fail("the backlog was not spooled while the server was away")
    server.down = False
    server.gate = None
    run.finish()
    assert len(server.sent) == 300
    assert len({(k, s) for k, s, _, _ in server.sent}) == 300  # no point sent twice
    assert not list(tmp_path.glob("*.spool"))


def test_points_logged_before_a_backlog_is_replayed_wait_behind_it_in_the_delivery(tmp_path: Path) -> None:
    """While a spool left by an outage is replayed (which can take long), what was logged before the replay
    began waits in the delivery behind it, which a finish that runs out of time spools, not in the buffer."""
    server = PacedServer()
    server.down = True
    run = paced_run(server, tmp_path, batch_points=10, retry=RetryPolicy(base=0.05, cap=0.1))
    run.log({f"k{i}": i for i in range(10)}, step=0)
    assert run._delivery is not None
    assert isinstance(run._delivery, Delivery)
    delivery = run._delivery
    for _ in range(200):  # the outage spools the first batch
        if delivery.spool.has_pending():
            break
        threading.Event().wait(0.05)
    else:
        pytest.fail("the batch was not spooled while the server was away")
    server.gate = threading.Semaphore(0)
    server.down = False
    run.log({f"k{i}": i for i in range(10)}, step=1)
    flusher = threading.Thread(target=run.flush, daemon=True)
    flusher.start()
    assert server.arrived.acquire(timeout=10)  # the spool's replay is in flight
    with run._lock:
        buffered = len(run._calls)
    assert buffered == 0
    assert run._staged.points == 0
    for _ in range(5):
        server.gate.release()
    run.finish()
    flusher.join(timeout=10)
    assert sorted({s for _, s, _, _ in server.sent}) == [0, 1]
    assert len(server.sent) == len({(k, s) for k, s, _, _ in server.sent}) == 20


@pytest.mark.parametrize("with_orjson", [True, False])
def test_a_batch_encodes_the_same_points_with_or_without_orjson(
    monkeypatch: pytest.MonkeyPatch, with_orjson: bool
) -> None:
    if not with_orjson:
        monkeypatch.setattr(batch_module, "orjson", None)
    elif batch_module.orjson is None:
        pytest.skip("orjson is not installed")
    values = [0.1, -2.5e300, 5e-324, -0.0, 1.0, 3.0]
    batch = Batch(["a", "é/b"], [0, 1, 0, 1, 0, 1], [0, 0, 1, 1, 2**53, 2**53], values, [1.7e9 + 0.123] * 6)
    assert json.loads(batch.encode()) == json.loads(dumps(batch.body()))
    assert json.loads(batch.encode())["value"] == values


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_nonfinite_value_is_spelled_not_sent_as_null(bad: float) -> None:
    batch = Batch(["a"], [0, 0, 0], [0, 1, 2], [1.0, bad, 2.0], [1.7e9] * 3)
    sent = json.loads(batch.encode())
    assert sent["value"][1] == {math.inf: "Infinity", -math.inf: "-Infinity"}.get(bad, "NaN")
    assert sent["value"][::2] == [1.0, 2.0]


def test_a_step_beyond_64_bits_still_encodes_for_the_server_to_name(tmp_path: Path) -> None:
    batch = Batch(["a"], [0], [2**70], [1.0], [1.7e9])
    assert json.loads(batch.encode())["step"] == [2**70]


def test_a_finish_that_runs_out_of_time_on_a_slow_server_spools_the_backlog(tmp_path: Path) -> None:
    server = PacedServer()
    server.gate = threading.Semaphore(0)
    run = paced_run(server, tmp_path, batch_points=10, timeout=1.0)
    run.log({f"k{i}": i for i in range(10)}, step=0)
    assert server.arrived.acquire(timeout=10)
    for step in range(1, 50):
        run.log({f"k{i}": step for i in range(10)}, step=step)
    threading.Timer(1.0, server.gate.release).start()  # the batch in flight lands after finish gave up
    run.finish(timeout=0.3)
    for _ in range(60):
        server.gate.release()  # nothing else should be waiting; if it is, let it go
    assert server.batches == [10]
    spools = list(tmp_path.glob("*.spool"))
    assert len(spools) == 1
    records = scan(spools[0]).records
    steps = [s for r in records if r.kind == KIND_METRICS for s in json.loads(r.payload)["step"]]
    assert steps == [s for s in range(1, 50) for _ in range(10)]  # the whole backlog, in order, once
    assert records[-1].kind == b"F"  # and the finish, for whoever delivers the spool


def test_a_sent_batch_body_is_let_go_without_waiting_for_the_cyclic_gc() -> None:
    def handle(request: httpx.Request) -> httpx.Response:
        return httpx.Response(200, json={"accepted": 3})

    client = CanaryClient(SERVER, "tok", transport=httpx.MockTransport(handle))
    body = Batch(["a"], [0, 0, 0], [0, 1, 2], [1.0, 2.0, 3.0], [1.7e9] * 3).encode()
    gc.disable()  # a cycle through the request would keep the body until a collection
    try:
        assert client.log_metrics_raw(1, body) == 3
        holders = [type(ref).__name__ for ref in gc.get_referrers(body)]
    finally:
        gc.enable()
        client.close()
    assert "Request" not in holders
    assert "ByteStream" not in holders
