"""`canary.init()` and `Run`: log metrics from a training process without ever blocking it.

`run.log()` only appends to an in-memory columnar buffer. A background thread turns the buffer into
batches and hands them to a `Delivery`, which sends them through the columnar ingest endpoint, backs off
and retries when the server is unreachable, keeps every undelivered batch in an append-only spool file so a
crash loses nothing already handed over, and replays the spool in order when the server returns. Every
point is idempotent on (run, key, step) on the server, so a replay never duplicates anything.

A batch the server refuses for good (a 4xx other than a bad token) never holds up the points behind it: the
refused points are cut out (exactly the key or point a 422 names, else by halving) and set aside on disk
with the reason, reported once, and the rest goes on. While it has nothing to send, the sender tells the
server the run is alive every `keepalive` seconds, so a quiet script is never shown as crashed.
"""

from __future__ import annotations

import atexit
import json
import logging
import operator
import os
import random
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Protocol

from canary.errors import CanaryError, ServerError, ServerUnavailable
from canary.spool import (
    KIND_FINISH,
    KIND_HEADER,
    KIND_METRICS,
    Record,
    RecordFile,
    SetAside,
    Spool,
    default_spool_dir,
    orphan_spools,
)

if TYPE_CHECKING:
    from canary.client import CanaryClient

log = logging.getLogger("canary")

Mode = Literal["online", "offline", "disabled"]
DEFAULT_SERVER = "http://127.0.0.1:8000"
MAX_KEY_LENGTH = 256  # what the server's ingest accepts
MAX_STEP = 2**53  # likewise: steps stay exact in a float64 (and in the browser that draws them)
# The names the server's ingest accepts (server/ingest.py KEY_PATTERN, the same text; a test holds them
# equal): no control characters, no lone UTF-16 surrogates, no white space at either end. Checked when a name
# is first logged, so a bad name is the script's error at once, not a batch the server refuses later.
_SPACE = "\\t\\n\\v\\f\\r \\x85\\xa0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000\\ufeff"
_CONTROL = "\\x00-\\x1f\\x7f-\\x9f\\ud800-\\udfff"
KEY_PATTERN = f"^[^{_SPACE}{_CONTROL}]([^{_CONTROL}]*[^{_SPACE}{_CONTROL}])?$"
_KEY = re.compile(KEY_PATTERN)
_BAD_KEY_CHAR = re.compile(f"[{_CONTROL}]")
EMPTY_BATCH = b'{"keys":[],"key":[],"step":[],"value":[]}'
# The fields of a refused batch whose index names one point (a 422's loc is ["body", field, index]).
_POINT_FIELDS = ("key", "step", "value", "wall_time")


def key_problem(key: object) -> str | None:
    """Why the server would refuse this metric name, or None when it is fine."""
    if not isinstance(key, str) or not key.strip():
        return f"metric names must be non-empty strings, got {key!r}"
    if len(key) > MAX_KEY_LENGTH:
        return f"metric name {key[:40]!r}… is {len(key)} characters; at most {MAX_KEY_LENGTH}"
    if _KEY.fullmatch(key) is None:
        bad = _BAD_KEY_CHAR.search(key)
        if bad is None:
            return f"metric name {key!r} starts or ends with white space"
        char = bad.group()
        what = "a lone UTF-16 surrogate" if "\ud800" <= char <= "\udfff" else "a control character"
        return (
            f"metric name {key!r} holds {what} (U+{ord(char):04X} at position {bad.start()}); "
            "a metric name must be printable text"
        )
    return None


# -- batches --------------------------------------------------------------------------------------------


class Batch:
    """A columnar batch of points, exactly the body of POST /api/runs/{id}/metrics."""

    __slots__ = ("keys", "key", "step", "value", "wall_time")

    def __init__(
        self, keys: list[str], key: list[int], step: list[int], value: list[float], wall_time: list[float]
    ) -> None:
        self.keys = keys
        self.key = key
        self.step = step
        self.value = value
        self.wall_time = wall_time

    def __len__(self) -> int:
        return len(self.step)

    def body(self) -> dict[str, Any]:
        """The JSON body for the ingest endpoint."""
        return {
            "keys": self.keys,
            "key": self.key,
            "step": self.step,
            "value": self.value,
            "wall_time": self.wall_time,
        }

    def encode(self) -> bytes:
        """Strict JSON bytes, non-finite values spelled as strings."""
        from canary.client import dumps

        return dumps(self.body())

    @classmethod
    def decode(cls, payload: bytes) -> Batch:
        """A batch back from its JSON bytes (non-finite values stay as their strings, which the server takes)."""
        body = json.loads(payload)
        return cls(body["keys"], body["key"], body["step"], body["value"], body["wall_time"])

    def split(self) -> tuple[Batch, Batch]:
        """Two halves, in order: for a batch the server refused as too big, or to isolate a bad point."""
        h = len(self) // 2
        return (
            Batch(self.keys, self.key[:h], self.step[:h], self.value[:h], self.wall_time[:h]),
            Batch(self.keys, self.key[h:], self.step[h:], self.value[h:], self.wall_time[h:]),
        )

    def take(self, rows: Sequence[int], keys: list[str] | None = None) -> Batch:
        """The points at these positions, in order; with `keys`, renumbered to name the same keys in that list."""
        if keys is None:
            return Batch(
                self.keys,
                [self.key[i] for i in rows],
                [self.step[i] for i in rows],
                [self.value[i] for i in rows],
                [self.wall_time[i] for i in rows],
            )
        where = {name: j for j, name in enumerate(keys)}
        renumber = [where.get(name, -1) for name in self.keys]
        return Batch(
            keys,
            [renumber[self.key[i]] for i in rows],
            [self.step[i] for i in rows],
            [self.value[i] for i in rows],
            [self.wall_time[i] for i in rows],
        )

    def compact(self) -> Batch:
        """The same points naming only the keys they use (the server refuses a batch for any bad name listed)."""
        used = sorted(set(self.key))
        if len(used) == len(self.keys):
            return self
        return self.take(range(len(self)), [self.keys[i] for i in used])

    def without_key(self, index: int) -> tuple[Batch, Batch]:
        """(every point of the other keys, which no longer lists keys[index]; the points of keys[index])."""
        name = self.keys[index]
        mine = [i for i, k in enumerate(self.key) if k == index]
        others = [i for i, k in enumerate(self.key) if k != index]
        rest = self.take(others, [k for j, k in enumerate(self.keys) if j != index])
        return rest, self.take(mine, [name])

    def without_point(self, index: int) -> tuple[Batch, Batch]:
        """(every point but the one at `index`; that point alone)."""
        return self.take([i for i in range(len(self)) if i != index]), self.take([index])


def isolate_refused(batch: Batch, exc: ServerError) -> tuple[list[Batch], Batch | None]:
    """After the server refused `batch` for good: what to send instead, in order, and what to set aside.

    A 422 that names a key (keys[i]) or a point (value[j], step[j], ...) sets aside exactly that and sends the
    rest; a 413 or a 422 that names neither is halved until the bad point stands alone; any other refusal
    (a run that is gone, a conflict) sets the whole batch aside.
    """
    field, index = _refused_at(exc)
    if field == "keys" and index is not None and 0 <= index < len(batch.keys):
        rest, refused = batch.without_key(index)
        return ([rest] if len(rest) else []), refused
    if field in _POINT_FIELDS and index is not None and 0 <= index < len(batch):
        rest, refused = batch.without_point(index)
        return ([rest] if len(rest) else []), refused
    if exc.status in (413, 422) and len(batch) > 1:
        return list(batch.split()), None
    return [], batch


def _refused_at(exc: ServerError) -> tuple[str | None, int | None]:
    """The field and index a 422 names first, as ingest's loc ["body", field, index] gives them."""
    detail = exc.detail
    if exc.status != 422 or not isinstance(detail, list) or not detail or not isinstance(detail[0], dict):
        return None, None
    loc = detail[0].get("loc")
    if not isinstance(loc, list) or len(loc) != 3 or loc[0] != "body":
        return None, None
    field, index = loc[1], loc[2]
    if not isinstance(field, str) or type(index) is not int:
        return None, None
    return field, index


# -- retry policy and delivery -------------------------------------------------------------------------


@dataclass(frozen=True)
class RetryPolicy:
    """Exponential back-off with jitter, capped, for as long as `give_up_after` seconds of one outage."""

    base: float = 0.5
    factor: float = 2.0
    cap: float = 30.0
    jitter: float = 0.2  # each delay is scaled by a uniform draw in [1 - jitter, 1]
    give_up_after: float = 12 * 3600.0

    def __post_init__(self) -> None:
        if self.base <= 0 or self.factor < 1 or self.cap < self.base:
            raise CanaryError(f"retry policy needs base > 0, factor >= 1, cap >= base; got {self}")
        if not 0 <= self.jitter < 1:
            raise CanaryError(f"retry jitter must be in [0, 1), got {self.jitter}")
        if self.give_up_after <= 0:
            raise CanaryError(f"retry give_up_after must be positive, got {self.give_up_after}")

    def delay(self, failures: int, rng: Callable[[], float] = random.random) -> float:
        """Seconds to wait after the `failures`-th failure in a row (1-based)."""
        raw = min(self.cap, self.base * self.factor ** (failures - 1))
        return raw * (1 - self.jitter * rng())


class MetricsTransport(Protocol):
    """What a Delivery needs from the HTTP client (CanaryClient has it; tests pass a fake)."""

    def log_metrics_raw(self, run_id: int, content: bytes) -> int: ...


class Delivery:
    """Gets batches to the server in order, exactly once in effect, surviving outages and crashes.

    Plain and single-threaded: the sender thread calls `put()`, `pump()` and `keep_alive()`; tests call them
    with a fake transport and clock. Order of sending: what is left of a refused batch, then spools left by
    earlier processes of this run, then this process's spool, then batches still in memory. What the server
    refuses for good goes to `set_aside` (a `.rejected` file beside the spool), never in front of the rest.
    """

    def __init__(
        self,
        transport: MetricsTransport,
        *,
        run_id: int,
        server: str,
        spool_dir: Path,
        policy: RetryPolicy | None = None,
        clock: Callable[[], float] = time.monotonic,
        rng: Callable[[], float] = random.random,
        fsync: bool = False,
        keepalive: float = 60.0,
    ) -> None:
        self.transport = transport
        self.run_id = run_id
        self.policy = policy or RetryPolicy()
        self.clock = clock
        self.rng = rng
        self.spool = Spool(spool_dir, server=server, run_id=run_id, fsync=fsync)
        self.set_aside = SetAside(spool_dir, server=server, run_id=run_id, fsync=fsync)
        self.keepalive = keepalive
        self.last_contact = clock()
        self.orphans: deque[RecordFile] = deque(orphan_spools(spool_dir, server=server, run_id=run_id))
        self._orphan_cursor = 0
        self.front: deque[Batch] = deque()
        self.queue: deque[Batch] = deque()
        self.failures = 0
        self.outage_since: float | None = None
        self.next_try = 0.0
        self.stalled: str | None = (
            None  # why sending stopped for good (bad token, gave up): data stays spooled
        )
        self.delivered = 0
        self._warned: set[str] = set()
        for orphan in self.orphans:
            log.info("canary: replaying %s left by an earlier process of run %s", orphan.path.name, run_id)

    # -- what the sender thread calls --

    def put(self, batch: Batch) -> None:
        """Take a batch for delivery (kept on disk at once if the server is already known to be away)."""
        if self._offline_now():
            self.spool.append(batch.encode())
        else:
            self.queue.append(batch)

    def retry_now(self) -> None:
        """Try again at the next pump instead of waiting out the back-off (a flush or finish asked for it)."""
        self.next_try = 0.0
        if self.stalled and self.stalled.startswith("gave up"):
            self.stalled = None

    def idle(self) -> bool:
        """Nothing waits to be delivered."""
        return not (self.front or self.queue or self.orphans or self.spool.has_pending())

    def keep_alive(self) -> None:
        """Tell the server the run is alive (an empty batch) when nothing reached it for `keepalive` seconds.

        Only when all is delivered and the server was reachable: otherwise the next real batch says as much.
        """
        now = self.clock()
        if self.stalled or self.failures or not self.idle() or now - self.last_contact < self.keepalive:
            return
        self.last_contact = now
        try:
            self.transport.log_metrics_raw(self.run_id, EMPTY_BATCH)
        except CanaryError as exc:  # a missed keep-alive costs nothing; real batches report real trouble
            log.debug("canary: run %s: keep-alive not delivered: %s", self.run_id, exc)

    def pending_points(self) -> int:
        """Points in memory still waiting (spooled ones are on disk and not counted here)."""
        return sum(len(b) for b in self.front) + sum(len(b) for b in self.queue)

    def pump(self) -> float | None:
        """Deliver everything possible now; return seconds until the next try, or None when nothing waits."""
        now = self.clock()
        if self.stalled:
            self._spill()
            return None
        if now < self.next_try:
            self._spill()  # while we wait, what is in memory is safer on disk
            return self.next_try - now
        while True:
            item = self._next()
            if item is None:
                return None
            source, batch, record = item
            try:
                if record is not None:
                    accepted = self.transport.log_metrics_raw(self.run_id, record.payload)
                else:
                    assert batch is not None
                    accepted = self.transport.log_metrics_raw(self.run_id, batch.encode())
            except ServerUnavailable as exc:
                return self._on_unavailable(now, exc, source)
            except ServerError as exc:
                if not self._on_refused(exc, source, batch, record):
                    return None
                continue
            self.delivered += accepted if accepted else (len(batch) if batch is not None else 0)
            self.last_contact = now
            self._consume(source, record)
            if self.failures:
                log.warning("canary: server reachable again; run %s delivery resumed", self.run_id)
            self.failures = 0
            self.outage_since = None

    # -- inside --

    def _offline_now(self) -> bool:
        return bool(self.stalled) or self.failures > 0 or self.spool.has_pending() or bool(self.orphans)

    def _next(self) -> tuple[str, Batch | None, Record | None] | None:
        if self.front:
            return "front", self.front[0], None
        while self.orphans:
            record = self._orphan_peek()
            if record is not None:
                return "orphan", None, record
            self.orphans.popleft().close(remove=True)
            self._orphan_cursor = 0
        record = self.spool.peek()
        if record is not None:
            return "spool", None, record
        if self.queue:
            return "queue", self.queue[0], None
        return None

    def _orphan_peek(self) -> Record | None:
        orphan = self.orphans[0]
        while True:
            record, next_offset, state = orphan.read(self._orphan_cursor)
            if state in ("eof", "torn"):
                return None
            if record is not None and record.kind == KIND_METRICS:
                return record
            self._orphan_cursor = next_offset

    def _consume(self, source: str, record: Record | None) -> None:
        if source == "front":
            self.front.popleft()
        elif source == "queue":
            self.queue.popleft()
        elif source == "orphan":
            assert record is not None
            self._orphan_cursor = record.end
        else:
            assert record is not None
            self.spool.advance(record)

    def _spill(self) -> None:
        """Move in-memory batches to the spool, in order, so a crash cannot lose them."""
        while self.front:
            self.spool.append(self.front.popleft().encode())
        while self.queue:
            self.spool.append(self.queue.popleft().encode())

    def _on_unavailable(self, now: float, exc: ServerUnavailable, source: str) -> float | None:
        self.failures += 1
        if self.outage_since is None:
            self.outage_since = now
            log.warning("canary: %s; run %s keeps its points on disk and retries", exc, self.run_id)
        self._spill()
        if now - self.outage_since >= self.policy.give_up_after:
            self.stalled = f"gave up after {now - self.outage_since:.0f} s without the server"
            log.warning(
                "canary: %s; the points of run %s stay in %s for `canary sync`",
                self.stalled,
                self.run_id,
                self.spool.path(),
            )
            return None
        delay = self.policy.delay(self.failures, self.rng)
        if exc.retry_after is not None:
            delay = max(delay, min(exc.retry_after, self.policy.cap))
        self.next_try = now + delay
        return delay

    def _on_refused(self, exc: ServerError, source: str, batch: Batch | None, record: Record | None) -> bool:
        """Handle a permanent refusal; return False when sending must stop altogether."""
        if exc.status in (401, 403):
            # A wrong token refuses every batch alike: keep them all on disk for a later `canary sync`.
            self.stalled = f"the server refused the token ({exc})"
            self._spill()
            log.warning(
                "canary: %s; run %s keeps its points in %s", self.stalled, self.run_id, self.spool.path()
            )
            return False
        if batch is None:
            assert record is not None
            batch = Batch.decode(record.payload)
        self._consume(source, record)
        again, refused = isolate_refused(batch, exc)
        self.front.extendleft(reversed(again))
        if refused is not None:
            self._set_aside(refused, exc)
        return True

    def _set_aside(self, refused: Batch, exc: ServerError) -> None:
        """Keep points the server refuses for good on disk with the reason; say so loudly, once per reason."""
        path = self.set_aside.path()
        if len(refused):
            path = self.set_aside.add(
                refused.encode(), points=len(refused), status=exc.status, reason=str(exc)
            )
        if str(exc) in self._warned:
            return
        # Each distinct refusal once: a run deleted on the server would otherwise warn every half second.
        self._warned.add(str(exc))
        level = logging.ERROR if len(self._warned) == 1 else logging.WARNING
        log.log(
            level,
            "canary: run %s: the server refused %d point(s) for good: %s. They are set aside in %s and not sent "
            "again; the run's other points go on. Once the cause is fixed, `canary sync %s` sends them.",
            self.run_id,
            len(refused),
            exc,
            path,
            path,
        )

    def close(self) -> None:
        """Close spool files; whatever is undelivered stays on disk, and so does what was set aside."""
        self._spill()
        self.spool.close()
        if self.set_aside.points:
            log.warning(
                "canary: run %s: %d point(s) the server refused are set aside in %s",
                self.run_id,
                self.set_aside.points,
                self.set_aside.path(),
            )
        self.set_aside.close()
        while self.orphans:
            self.orphans.popleft().close()


class OfflineWriter:
    """Delivery's stand-in for mode="offline": every batch goes to the run's offline log file."""

    def __init__(self, file: RecordFile) -> None:
        self.file = file
        self.delivered = 0
        self.stalled: str | None = None

    def put(self, batch: Batch) -> None:
        self.file.append(KIND_METRICS, batch.encode())
        self.delivered += len(batch)

    def pump(self) -> float | None:
        return None

    def retry_now(self) -> None:
        pass

    def keep_alive(self) -> None:
        pass  # no server to tell

    def idle(self) -> bool:
        return True

    def close(self) -> None:
        self.file.close()


# -- the run --------------------------------------------------------------------------------------------

_live_runs: set[Run] = set()


@atexit.register
def _finish_live_runs() -> None:
    """At interpreter exit, flush (and finish) every run the script forgot to finish."""
    for run in list(_live_runs):
        try:
            run._at_exit()
        except Exception as exc:  # never turn a clean exit into a traceback because the server is away
            log.warning("canary: could not flush run %s at exit: %s", run.id, exc)


class Run:
    """One run being logged: `log()` from the training loop, `finish()` at the end (or use it as a context manager)."""

    def __init__(
        self,
        *,
        mode: Mode,
        run_id: int | None,
        attached: bool,
        client: CanaryClient | None,
        delivery: Delivery | OfflineWriter | None,
        offline_file: RecordFile | None = None,
        flush_interval: float = 0.5,
        batch_points: int = 5000,
        finish_timeout: float = 60.0,
        http_timeout: float = 10.0,
    ) -> None:
        self.mode = mode
        self.id = run_id
        self.attached = attached
        self.path: Path | None = offline_file.path if offline_file is not None else None
        self.finished = False
        self._client = client
        self._delivery = delivery
        self._offline_file = offline_file
        self._flush_interval = flush_interval
        self._batch_points = batch_points
        self._finish_timeout = finish_timeout
        self._http_timeout = http_timeout
        # The buffer: flat columns, one entry per point for keys and values, one per log() call for
        # (step, wall time, count): no per-point objects, so log() stays around a microsecond.
        self._lock = threading.Lock()
        self._keys: list[str] = []
        self._key_index: dict[str, int] = {}
        self._idx: list[int] = []
        self._val: list[float] = []
        self._calls: list[tuple[int, float, int]] = []
        self._pending = 0
        self._step = 0
        self._wake = threading.Event()
        self._cond = threading.Condition()
        self._flush_requested = 0
        self._flush_done = 0
        self._stopping = False
        self._thread: threading.Thread | None = None
        if mode != "disabled":
            self._thread = threading.Thread(target=self._sender, name=f"canary-sender-{run_id}", daemon=True)
            self._thread.start()
            _live_runs.add(self)

    def __repr__(self) -> str:
        where = f"id={self.id}" if self.id is not None else f"path={self.path}"
        return f"<canary.Run {where} mode={self.mode}{' finished' if self.finished else ''}>"

    # -- the training-loop side --

    def log(self, metrics: Mapping[str, Any], step: int | None = None) -> None:
        """Record scalar metrics at `step` (default: one more than the last step logged); never blocks on I/O."""
        wall = time.time()
        if self.finished:
            raise CanaryError(f"run {self.id} is finished; log() after finish() is not kept")
        if step is None:
            step = self._step
        else:
            try:
                step = operator.index(step)
            except TypeError:
                raise CanaryError(f"step must be an integer, got {step!r}") from None
            if step < 0:
                raise CanaryError(f"step must be >= 0, got {step}")
        if step > MAX_STEP:
            raise CanaryError(f"step must be at most 2**53 (exact in a float64), got {step}")
        try:
            values = list(map(float, metrics.values()))
        except (TypeError, ValueError, RuntimeError, OverflowError):
            raise CanaryError(self._bad_value(metrics)) from None
        try:
            idx = list(map(self._key_index.__getitem__, metrics))
        except KeyError:
            idx = self._register_keys(metrics)
        n = len(values)
        self._step = step + 1
        if self.mode == "disabled" or not n:
            return
        with self._lock:
            self._idx.extend(idx)
            self._val.extend(values)
            self._calls.append((step, wall, n))
            self._pending += n
            full = self._pending >= self._batch_points
        if full:
            self._wake.set()

    def _register_keys(self, metrics: Mapping[str, Any]) -> list[int]:
        with self._lock:
            for key in metrics:
                if key in self._key_index:
                    continue
                problem = key_problem(key)
                if problem is not None:
                    raise CanaryError(problem)
                self._key_index[key] = len(self._keys)
                self._keys.append(key)
            return [self._key_index[k] for k in metrics]

    @staticmethod
    def _bad_value(metrics: Mapping[str, Any]) -> str:
        for key, value in metrics.items():
            try:
                float(value)
            except (TypeError, ValueError, RuntimeError, OverflowError):
                return f"metric {key!r} must be a number, got {type(value).__name__} {str(value)[:60]!r}"
        return "metrics must map names to numbers"

    # -- the end --

    def flush(self, timeout: float | None = None) -> bool:
        """Send everything logged so far; True when the server has it all within `timeout` seconds."""
        if self._thread is None or not self._thread.is_alive():
            return self._delivery is None or self._delivery.idle()
        with self._cond:
            self._flush_requested += 1
            target = self._flush_requested
        self._wake.set()
        with self._cond:
            return self._cond.wait_for(lambda: self._flush_done >= target, timeout)

    def finish(
        self,
        status: str | None = None,
        summary: Mapping[str, Any] | None = None,
        timeout: float | None = None,
    ) -> None:
        """Flush, wait for delivery (up to `timeout`, default finish_timeout), then mark the run finished."""
        if self.finished:
            return
        self._end(timeout, finish=True, status=status, summary=summary)

    def close(self, timeout: float | None = None) -> None:
        """Flush and stop without marking the run finished (for a run attached to a job the worker reports)."""
        if self.finished:
            return
        self._end(timeout, finish=False, status=None, summary=None)

    def __enter__(self) -> Run:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        if self.attached:
            self.close()
        else:
            self.finish(status="failed" if exc_type is not None else None)

    def _at_exit(self) -> None:
        # Exiting should not hang on an absent server: what is undelivered is already safe in the spool.
        timeout = min(self._finish_timeout, 10.0)
        if self.attached:
            self.close(timeout=timeout)
        else:
            self.finish(timeout=timeout)

    def _end(
        self, timeout: float | None, *, finish: bool, status: str | None, summary: Mapping[str, Any] | None
    ) -> None:
        timeout = self._finish_timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        delivered = self.flush(timeout)
        self._stopping = True
        self._wake.set()
        if self._thread is not None:
            # Wait out a request in flight (bounded by the HTTP timeout) so the spool is not closed under it.
            self._thread.join(max(deadline - time.monotonic(), self._http_timeout + 1.0))
        self.finished = True
        _live_runs.discard(self)
        end: dict[str, Any] = {}
        if status is not None:
            end["status"] = status
        if summary is not None:
            from canary.client import encode_nonfinite

            end["summary"] = encode_nonfinite(dict(summary))
        try:
            if self.mode == "offline":
                assert self._offline_file is not None
                if finish:
                    self._offline_file.append_json(KIND_FINISH, end)
                log.info(
                    "canary: offline run written to %s; upload it with `canary sync %s`", self.path, self.path
                )
            elif self.mode == "online":
                self._end_online(delivered, deadline, finish=finish, end=end)
        finally:
            if self._delivery is not None:
                self._delivery.close()
            if self._client is not None:
                self._client.close()

    def _end_online(self, delivered: bool, deadline: float, *, finish: bool, end: dict[str, Any]) -> None:
        assert isinstance(self._delivery, Delivery) and self._client is not None
        spool_path = self._delivery.spool.path()
        if not delivered or not self._delivery.idle():
            if finish:
                # Keep the finish with the undelivered points so `canary sync` completes the run later.
                self._delivery.spool.append(json.dumps(end).encode(), kind=KIND_FINISH)
                spool_path = self._delivery.spool.path()
            log.warning(
                "canary: run %s finished with points not yet delivered (%s); they are kept in %s and are sent "
                "by the next process that attaches to the run, or by `canary sync %s`",
                self.id,
                self._delivery.stalled or "server unreachable",
                spool_path,
                spool_path,
            )
            return
        if not finish:
            return
        while True:
            try:
                assert self.id is not None
                self._client.finish_run(self.id, status=end.get("status"), summary=end.get("summary"))
                return
            except ServerUnavailable as exc:
                if time.monotonic() >= deadline:
                    log.warning("canary: could not mark run %s finished: %s", self.id, exc)
                    return
                time.sleep(min(1.0, max(0.0, deadline - time.monotonic())))
            except ServerError as exc:
                log.warning("canary: the server refused to finish run %s: %s", self.id, exc)
                return

    # -- the sender thread --

    def _drain(self) -> list[Batch]:
        with self._lock:
            if not self._calls:
                return []
            idx, val, calls = self._idx, self._val, self._calls
            self._idx, self._val, self._calls = [], [], []
            self._pending = 0
            keys = list(self._keys)
        steps: list[int] = []
        walls: list[float] = []
        for step, wall, n in calls:
            steps += [step] * n
            walls += [wall] * n
        size = self._batch_points
        return [
            Batch(
                keys, idx[i : i + size], steps[i : i + size], val[i : i + size], walls[i : i + size]
            ).compact()
            for i in range(0, len(idx), size)
        ]

    def _sender(self) -> None:
        assert self._delivery is not None
        delivery = self._delivery
        timeout = self._flush_interval
        forced = 0
        while True:
            self._wake.wait(timeout)
            self._wake.clear()
            with self._cond:
                requested = self._flush_requested
            try:
                for batch in self._drain():
                    delivery.put(batch)
                if requested > forced:
                    delivery.retry_now()
                    forced = requested
                delay = delivery.pump()
                delivery.keep_alive()
            except Exception:  # a bug here must not kill the thread silently and lose every later point
                log.exception("canary: run %s: unexpected error while delivering metrics", self.id)
                delay = self._flush_interval
            idle = delivery.idle() and not self._calls
            if idle or delivery.stalled:
                with self._cond:
                    self._flush_done = max(self._flush_done, requested)
                    self._cond.notify_all()
            if self._stopping:
                return
            timeout = self._flush_interval if delay is None else min(self._flush_interval, delay)


# -- init -----------------------------------------------------------------------------------------------


def init(
    project: str,
    name: str | None = None,
    group: str | None = None,
    config: Mapping[str, Any] | Any = None,
    server: str | None = None,
    token: str | None = None,
    mode: Mode = "online",
    run_id: int | None = None,
    tags: Sequence[str] | None = None,
    *,
    spool_dir: str | os.PathLike[str] | None = None,
    flush_interval: float = 0.5,
    batch_points: int = 5000,
    retry: RetryPolicy | None = None,
    init_timeout: float = 30.0,
    finish_timeout: float = 60.0,
    timeout: float = 10.0,
    keepalive: float = 60.0,
    transport: Any = None,
) -> Run:
    """Start (or, with run_id, attach to) a run and return it; see the module docstring for delivery.

    `transport` (an httpx transport) is for tests and custom networking; everything after `tags` is tuning.
    """
    if mode not in ("online", "offline", "disabled"):
        raise CanaryError(f"mode must be 'online', 'offline' or 'disabled', got {mode!r}")
    if not isinstance(project, str) or not project.strip():
        raise CanaryError(f"project must be a non-empty string, got {project!r}")
    if flush_interval <= 0:
        raise CanaryError(f"flush_interval must be positive, got {flush_interval}")
    if batch_points < 1:
        raise CanaryError(f"batch_points must be at least 1, got {batch_points}")
    if keepalive <= 0:
        raise CanaryError(f"keepalive must be positive, got {keepalive}")
    config_dict = _config_dict(config)
    tag_list = _tags(tags)
    for field, text in (
        ("project", project),
        ("name", name),
        ("group", group),
        *(("tag", t) for t in tag_list or ()),
    ):
        _check_text(field, text)
    directory = Path(spool_dir).expanduser() if spool_dir is not None else default_spool_dir()
    options: dict[str, Any] = {
        "flush_interval": flush_interval,
        "batch_points": batch_points,
        "finish_timeout": finish_timeout,
        "http_timeout": timeout,
    }

    if mode == "disabled":
        return Run(
            mode=mode, run_id=run_id, attached=run_id is not None, client=None, delivery=None, **options
        )

    if mode == "offline":
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        offline = RecordFile(directory / f"offline-{stamp}-{os.getpid()}-{os.urandom(3).hex()}.canary")
        offline.append_json(
            KIND_HEADER,
            {
                "format": 1,
                "offline": True,
                "project": project,
                "name": name,
                "group": group,
                "config": config_dict,
                "tags": tag_list,
                "run_id": run_id,
                "created": time.time(),
            },
        )
        return Run(
            mode=mode,
            run_id=None,
            attached=False,
            client=None,
            delivery=OfflineWriter(offline),
            offline_file=offline,
            **options,
        )

    from canary.client import CanaryClient

    server = server or os.environ.get("CANARY_SERVER") or DEFAULT_SERVER
    token = token if token is not None else os.environ.get("CANARY_TOKEN")
    client = CanaryClient(server, token, timeout=timeout, transport=transport)
    policy = retry or RetryPolicy()
    try:
        if run_id is None:
            run_id = _create_run(client, policy, init_timeout, project, name, group, config_dict, tag_list)
            attached = False
        else:
            run_id = _check_run_id(client, run_id)
            attached = True
    except BaseException:
        client.close()
        raise
    delivery = Delivery(
        client, run_id=run_id, server=client.server, spool_dir=directory, policy=policy, keepalive=keepalive
    )
    return Run(mode=mode, run_id=run_id, attached=attached, client=client, delivery=delivery, **options)


def _config_dict(config: Any) -> dict[str, Any] | None:
    """The run config as a JSON-ready dict, from a mapping or a pydantic model."""
    if config is None:
        return None
    if hasattr(config, "model_dump"):
        config = config.model_dump(mode="json")
    if not isinstance(config, Mapping):
        raise CanaryError(f"config must be a mapping (or a pydantic model), got {type(config).__name__}")
    from canary.client import encode_nonfinite

    config = encode_nonfinite(dict(config))
    try:
        # Encoded as UTF-8 too: a lone surrogate passes json.dumps as an escape but no server can store it.
        json.dumps(config, allow_nan=False, ensure_ascii=False).encode()
    except (TypeError, ValueError) as exc:
        raise CanaryError(f"config must be JSON-serializable text: {exc}") from None
    return config


def _check_text(field: str, text: object) -> None:
    """Refuse a string no server can store (a lone UTF-16 surrogate) before it is sent, naming the field."""
    if isinstance(text, str):
        try:
            text.encode()
        except UnicodeEncodeError as exc:
            raise CanaryError(
                f"{field} {text!r} holds a lone UTF-16 surrogate at position {exc.start}; it is not text"
            ) from None


def _tags(tags: Sequence[str] | None) -> list[str] | None:
    if tags is None:
        return None
    if isinstance(tags, str) or not all(isinstance(t, str) and t for t in tags):
        raise CanaryError(f"tags must be a list of non-empty strings, got {tags!r}")
    return list(tags)


def _create_run(
    client: CanaryClient,
    policy: RetryPolicy,
    init_timeout: float,
    project: str,
    name: str | None,
    group: str | None,
    config: dict[str, Any] | None,
    tags: list[str] | None,
) -> int:
    """Create the run, retrying a server that is starting up for up to init_timeout seconds."""
    deadline = time.monotonic() + init_timeout
    failures = 0
    while True:
        try:
            return client.create_run(project, name=name, group=group, config=config, tags=tags)
        except ServerUnavailable as exc:
            failures += 1
            left = deadline - time.monotonic()
            if left <= 0:
                raise CanaryError(
                    f"cannot create the run: {exc}. Start the server, or log with mode='offline' and "
                    "upload later with `canary sync`"
                ) from exc
            time.sleep(min(left, policy.delay(failures)))


def _check_run_id(client: CanaryClient, run_id: int) -> int:
    """Validate the id of a run to attach to; an unreachable server is fine (points get spooled)."""
    try:
        run_id = operator.index(run_id)
    except TypeError:
        raise CanaryError(f"run_id must be an integer, got {run_id!r}") from None
    try:
        client.get_run(run_id)
    except ServerUnavailable:
        log.warning("canary: server unreachable; attaching to run %s anyway (points are spooled)", run_id)
    except ServerError as exc:
        if exc.status == 404:
            raise CanaryError(f"run {run_id} does not exist on {client.server}") from exc
        raise
    return run_id
