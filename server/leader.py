"""One leader among the server processes that share a PostgreSQL database, for work only one may do.

Work that must not run twice at once (sending webhooks, whose retry schedule lives in the sender's memory)
runs only in the process that holds a PostgreSQL session advisory lock, taken on a connection of its own:
when that process exits or loses its connection, PostgreSQL releases the lock and another process takes it
at its next try (within `retry_s`). Between the old leader losing its connection and noticing it (its next
check, also within `retry_s`) both may run the work, so it must stay safe to repeat (a webhook may then be
sent twice, never lost). On SQLite there is one process, and it always leads.
"""

from __future__ import annotations

import hashlib
import logging
import threading
from collections.abc import Callable

import psycopg

from server.notify import libpq_url

log = logging.getLogger("canary.leader")

RETRY_S = 5.0


def lock_key(name: str) -> int:
    """The advisory lock key (a signed 64-bit integer) for a piece of leader work, stable across processes."""
    digest = hashlib.blake2b(f"canary.leader.{name}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big", signed=True)


class Leader:
    """Runs `on_gain` when this process becomes the leader for `name`, and `on_lose` when it stops being it."""

    def __init__(
        self,
        database_url: str,
        *,
        name: str,
        on_gain: Callable[[], None],
        on_lose: Callable[[], None],
        retry_s: float = RETRY_S,
    ) -> None:
        self.url = libpq_url(database_url)
        self.name = name
        self.key = lock_key(name)
        self.on_gain = on_gain
        self.on_lose = on_lose
        self.retry_s = retry_s
        self._held = threading.Event()
        self._stop = threading.Event()
        self._conn: psycopg.Connection[tuple[object, ...]] | None = None
        self._thread: threading.Thread | None = None

    @property
    def held(self) -> bool:
        """Whether this process leads now."""
        return self._held.is_set()

    def start(self) -> None:
        """Try for the lead now (so a lone process leads from its start), then keep trying in the background."""
        self._stop.clear()
        self.try_once()
        self._thread = threading.Thread(target=self._loop, name=f"canary-leader-{self.name}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the work if this process leads, and give the lead up."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=self.retry_s + 5)
            self._thread = None
        self._step_down()

    def try_once(self) -> bool:
        """Take the lead if it is free, or check that the lead held is still held; returns whether it is."""
        try:
            if self._conn is None:
                self._conn = psycopg.connect(self.url, autocommit=True)
            if self.held:
                self._conn.execute("SELECT 1")  # a dead connection means PostgreSQL has released the lock
                return True
            row = self._conn.execute("SELECT pg_try_advisory_lock(%s)", (self.key,)).fetchone()
        except Exception as exc:  # the database is unreachable: no lead, and another try later
            log.warning("leader %s: %s", self.name, exc)
            self._step_down()
            return False
        if row is not None and row[0]:
            self._held.set()
            log.info("leader %s: this process leads", self.name)
            try:
                self.on_gain()
            except Exception:  # the work did not start: let another process lead, and try again later
                log.exception("leader %s: starting the work failed; giving up the lead", self.name)
                self._step_down()
        return self.held

    def _loop(self) -> None:
        while not self._stop.wait(self.retry_s):
            self.try_once()

    def _step_down(self) -> None:
        held = self._held.is_set()
        if held:
            self._held.clear()
            try:
                self.on_lose()
            except Exception:
                log.exception("leader %s: stopping the work failed", self.name)
        conn, self._conn = self._conn, None
        if conn is not None:
            if held:
                try:  # released now, so another process may lead at once (closing releases it only later)
                    conn.execute("SELECT pg_advisory_unlock(%s)", (self.key,))
                except Exception:
                    log.debug("leader %s: unlocking failed", self.name, exc_info=True)
            try:
                conn.close()  # closing the session releases the advisory lock
            except Exception:
                log.debug("leader %s: closing the connection failed", self.name, exc_info=True)
