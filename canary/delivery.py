"""Delivery: getting batches to the server in order, through outages and crashes, without blocking training.

`Delivery` sends each batch through the columnar ingest endpoint, backs off and retries when the server is
unreachable, keeps every undelivered batch in an append-only spool file (canary/spool.py) so a crash loses
nothing already handed over, and replays the spool in order when the server returns. Every point is
idempotent on (run, key, step) on the server, so a replay never duplicates anything.

A batch the server refuses for good (a 4xx other than a bad token) never holds up the points behind it: the
refused points are cut out (`canary.batch.isolate_refused`) and set aside on disk with the reason, reported
once, and the rest goes on. While it has nothing to send, it tells the server the run is alive every
`keepalive` seconds, so a quiet script is never shown as crashed. `OfflineWriter` stands in for it when
there is no server at all.
"""

from __future__ import annotations

import logging
import random
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from canary.batch import EMPTY_BATCH, Batch, isolate_refused
from canary.errors import CanaryError, ServerError, ServerUnavailable
from canary.spool import KIND_METRICS, Record, RecordFile, SetAside, Spool, orphan_spools

log = logging.getLogger("canary")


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
            self.spill()
            return None
        if now < self.next_try:
            self.spill()  # while we wait, what is in memory is safer on disk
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

    def spill(self) -> None:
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
        self.spill()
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
            self.spill()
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
        self.spill()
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
