"""SDK hardening: a bad metric name never stalls a run. The SDK refuses it when it is logged; a batch the
server refuses for good (left by an older process, or `canary sync`ed) is set aside on disk with the reason,
reported once, while the run's other points go on; and a quiet run says it is alive."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import httpx
import pytest

import canary
from canary.batch import EMPTY_BATCH, KEY_PATTERN, Batch
from canary.commands.sync import sync_file
from canary.delivery import Delivery, RetryPolicy
from canary.errors import CanaryError, ServerError
from canary.spool import KIND_FINISH, KIND_HEADER, KIND_METRICS, KIND_REFUSED, RecordFile, Spool, scan
from server import ingest
from server.services.errors import InvalidInputError

BAD = "losses/qf\ud800"  # a lone surrogate: what made SQLite's encoder answer 500 before


def old_sdk_batch(start: int, n: int, keys: list[str]) -> Batch:
    """A batch as SDKs before this fix wrote them: every name ever logged listed, the points alternating keys."""
    return Batch(
        keys,
        [i % len(keys) for i in range(n)],
        [start + i // len(keys) for i in range(n)],
        [float(i) for i in range(n)],
        [1.7e9 + i for i in range(n)],
    )


def test_the_sdk_and_the_server_accept_the_same_metric_names() -> None:
    assert KEY_PATTERN == ingest.KEY_PATTERN


BAD_NAMES = [
    (BAD, "lone UTF-16 surrogate"),
    ("a\x00b", "control character"),
    ("loss\t", "control character"),
    (" loss", "white space"),
    ("loss\u3000", "white space"),
]


def test_a_bad_metric_name_is_the_scripts_error_when_logged_and_the_run_goes_on(
    live_server: Any, tmp_path: Path
) -> None:
    run = canary.init("names", server=live_server.url, token=live_server.token, spool_dir=tmp_path)
    run.log({"train/return": 0.0}, step=0)
    for step, (name, needle) in enumerate(BAD_NAMES, start=1):
        with pytest.raises(CanaryError, match=needle):
            run.log({"train/return": 2.0, name: 3.0}, step=step)
    run.log({"train/return": 4.0}, step=10)
    run.finish()
    with httpx.Client(base_url=live_server.url) as http:
        series = http.get(f"/api/runs/{run.id}/metrics", params={"key": "train/return"}).json()
        assert series["buckets"]["step"] == [0, 10]
        assert http.get(f"/api/runs/{run.id}").json()["status"] == "succeeded"
    assert not list(tmp_path.glob("*.spool"))
    assert not list(tmp_path.glob("*.rejected"))


def test_a_spool_with_a_bad_key_is_set_aside_and_the_runs_other_points_go_on(
    live_server: Any, tmp_path: Path, caplog: Any
) -> None:
    run = canary.init("stall", server=live_server.url, token=live_server.token, spool_dir=tmp_path)
    for step in range(100):
        run.log({"train/return": float(step)}, step=step)
    assert run.flush(timeout=30)
    run.close()
    # A process of this run that died left 2,000 points spooled, in batches that list a name the server
    # refuses: before, every later point of the run queued behind the first of them for good.
    crashed = Spool(tmp_path, server=live_server.url, run_id=run.id)  # type: ignore[arg-type]
    for start in range(100, 1050, 250):
        crashed.append(old_sdk_batch(start, 500, ["train/return", BAD]).encode())
    crashed.close()

    with caplog.at_level(logging.WARNING, logger="canary"):
        again = canary.init(
            "stall", server=live_server.url, token=live_server.token, run_id=run.id, spool_dir=tmp_path
        )
        for step in range(2000, 2100):
            again.log({"train/return": float(step)}, step=step)
        assert again.flush(timeout=60)
        again.finish()

    with httpx.Client(base_url=live_server.url) as http:
        keys = {k["key"]: k["count"] for k in http.get(f"/api/runs/{run.id}/metrics/keys").json()["keys"]}
        assert http.get(f"/api/runs/{run.id}").json()["status"] == "succeeded"
    # Every point of the good name arrived: the first 100, the 1,000 spooled, the 100 logged after.
    assert keys == {"train/return": 100 + 1000 + 100}
    # The refused ones are kept with the reason, not dropped, and not left in the spool to be retried.
    assert not list(tmp_path.glob("*.spool"))
    (kept,) = tmp_path.glob(f"run-{run.id}-*.rejected")
    records = scan(kept).records
    assert records[0].kind == KIND_HEADER
    assert records[0].json()["run_id"] == run.id
    refusals = [r.json() for r in records if r.kind == KIND_REFUSED]
    batches = [Batch.decode(r.payload) for r in records if r.kind == KIND_METRICS]
    assert sum(len(b) for b in batches) == 1000
    assert all(b.keys == [BAD] for b in batches)
    assert all(r["status"] == 422 and "keys[1]" in r["reason"] for r in refusals)
    # Reported loudly, once (and summed up at the end), not per batch.
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1
    assert "set aside in" in errors[0].getMessage()
    assert "1000 point(s) the server refused are set aside" in caplog.text


class IngestTransport:
    """The server's own ingest validation behind the SDK's transport interface, counting requests."""

    def __init__(self) -> None:
        self.calls = 0
        self.stored: list[tuple[str, int]] = []

    def log_metrics_raw(self, run_id: int, content: bytes) -> int:
        self.calls += 1
        try:
            batch = ingest.parse_batch(content)
        except InvalidInputError as exc:
            detail = [{"loc": list(exc.loc), "msg": str(exc), "type": "value_error"}]
            raise ServerError(f"POST -> 422: {exc}", status=422, detail=detail) from None
        self.stored += [(batch.keys[k], int(s)) for k, s in zip(batch.key, batch.step, strict=True)]
        return len(batch)


def test_a_refused_key_costs_one_more_request_not_a_bisection_of_its_batch(tmp_path: Path) -> None:
    transport = IngestTransport()
    d = Delivery(transport, run_id=1, server="http://x.test", spool_dir=tmp_path, policy=RetryPolicy())
    d.put(old_sdk_batch(0, 5000, ["a", BAD, "b"]))
    assert d.pump() is None
    assert d.idle()
    bad = sum(1 for i in range(5000) if i % 3 == 1)
    assert transport.calls == 2
    assert len(transport.stored) == 5000 - bad
    assert {k for k, _ in transport.stored} == {"a", "b"}
    assert d.set_aside.points == bad
    d.close()


def test_a_refused_point_is_cut_out_by_the_index_the_server_names(tmp_path: Path) -> None:
    transport = IngestTransport()
    d = Delivery(transport, run_id=1, server="http://x.test", spool_dir=tmp_path, policy=RetryPolicy())
    bad = Batch(["a"], [0] * 100, list(range(100)), [float(i) for i in range(100)], [1.7e9] * 100)
    bad.step[37] = 2**60  # beyond what ingest takes
    d.put(bad)
    assert d.pump() is None
    assert transport.calls == 2
    assert len(transport.stored) == 99
    assert d.set_aside.points == 1
    d.close()


def test_a_batch_names_only_the_keys_its_points_use(tmp_path: Path) -> None:
    sent: list[dict[str, Any]] = []

    def handle(request: httpx.Request) -> httpx.Response:
        if request.url.path == "/api/runs":
            return httpx.Response(201, json={"id": 1})
        sent.append(json.loads(request.content))
        return httpx.Response(200, json={"accepted": len(sent[-1]["step"])})

    run = canary.init(
        "p", server="http://x.test", spool_dir=tmp_path, transport=httpx.MockTransport(handle), batch_points=2
    )
    run.log({"a": 1.0, "b": 2.0}, step=0)
    run.log({"c": 3.0}, step=1)
    assert run.flush(timeout=10)
    run.close()
    assert [b["keys"] for b in sent] == [["a", "b"], ["c"]]
    assert [b["key"] for b in sent] == [[0, 1], [0]]


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_a_quiet_run_sends_a_keep_alive_once_a_minute_and_only_when_all_is_delivered(tmp_path: Path) -> None:
    transport = IngestTransport()
    clock = Clock()
    bodies: list[bytes] = []
    real = transport.log_metrics_raw

    def record(run_id: int, content: bytes) -> int:
        bodies.append(content)
        return real(run_id, content)

    transport.log_metrics_raw = record  # type: ignore[method-assign]
    d = Delivery(transport, run_id=1, server="http://x.test", spool_dir=tmp_path, clock=clock, keepalive=60)
    d.put(Batch(["a"], [0], [0], [1.0], [1.7e9]))
    d.pump()
    clock.now += 59
    d.keep_alive()
    assert len(bodies) == 1  # the batch itself said the run was alive 59 s ago
    clock.now += 2
    d.keep_alive()
    d.keep_alive()
    assert bodies[1:] == [EMPTY_BATCH]
    assert ingest.parse_batch(EMPTY_BATCH).step.size == 0  # a batch the server takes
    # Points waiting (the server away) say nothing: the next real batch is the sign of life.
    d.failures = 1
    clock.now += 120
    d.keep_alive()
    assert len(bodies) == 2
    d.close()


def test_canary_sync_sets_aside_what_the_server_refuses_and_uploads_and_finishes_the_rest(
    live_server: Any, tmp_path: Path, capsys: Any
) -> None:
    # An offline log written by an SDK that did not check names: one of its names is refused.
    path = tmp_path / "offline-20260101-000000-1-abcdef.canary"
    log = RecordFile(path)
    log.append_json(KIND_HEADER, {"format": 1, "offline": True, "project": "offline", "run_id": None})
    for start in range(0, 400, 100):
        log.append(KIND_METRICS, old_sdk_batch(start, 200, ["eval/return", BAD]).encode())
    log.append_json(KIND_FINISH, {"status": "succeeded"})
    log.close()

    result = sync_file(path, server=live_server.url, token=live_server.token)
    assert result.points == 400
    assert result.set_aside == 400
    assert result.finished
    assert result.set_aside_path is not None
    assert result.set_aside_path.suffix == ".rejected"
    assert "set aside in" in result.line()
    assert "refused 100 point(s)" in capsys.readouterr().err
    kept = [Batch.decode(r.payload) for r in scan(result.set_aside_path).records if r.kind == KIND_METRICS]
    assert sum(len(b) for b in kept) == 400
    assert all(b.keys == [BAD] for b in kept)
    with httpx.Client(base_url=live_server.url) as http:
        run = http.get(f"/api/runs/{result.run_id}").json()
        keys = {
            k["key"]: k["count"] for k in http.get(f"/api/runs/{result.run_id}/metrics/keys").json()["keys"]
        }
    assert run["status"] == "succeeded"
    assert keys == {"eval/return": 400}


def test_init_refuses_run_fields_no_server_can_store_before_sending_them(tmp_path: Path) -> None:
    calls: list[str] = []

    def handle(request: httpx.Request) -> httpx.Response:
        calls.append(request.url.path)
        return httpx.Response(201, json={"id": 1})

    transport = httpx.MockTransport(handle)
    cases: list[tuple[dict[str, Any], str]] = [
        ({"project": "p\ud800"}, "project"),
        ({"project": "p", "name": "\udc00run"}, "name"),
        ({"project": "p", "tags": ["ok", "t\ud800"]}, "tag"),
        ({"project": "p", "config": {"env": "x\ud800"}}, "config"),
    ]
    for kwargs, needle in cases:
        with pytest.raises(CanaryError, match=needle):
            canary.init(server="http://x.test", spool_dir=tmp_path, transport=transport, **kwargs)
    assert calls == []  # refused here, not answered 500 by the server and retried for init_timeout
