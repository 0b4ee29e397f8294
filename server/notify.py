"""Live alert events between server processes that share one PostgreSQL database (LISTEN/NOTIFY).

Each process's `AlertHub` fans events out to the SSE clients connected to that process. The process that
stores an alert publishes it to its own hub after the commit (as with one process) and also sends it with
`pg_notify` inside the same transaction, which PostgreSQL delivers to every listening connection when, and
only if, the transaction commits. Every process runs one `AlertRelay`: a thread on a connection of its own
that LISTENs on the channel and publishes what other processes sent to its hub (its own notifications carry
its origin and are skipped, since its hub has them already). A payload too long for NOTIFY (8,000 bytes)
is sent as alert ids, which the receiving process reads back from the database.

SQLite has no such channel and serves one process only, so there the hub alone carries the events.
"""

from __future__ import annotations

import json
import logging
import threading
import uuid
from collections.abc import Callable
from typing import Any

import psycopg
from sqlalchemy import text
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session

from server import nonfinite
from server.db import Database

log = logging.getLogger("canary.notify")

CHANNEL = "canary_alerts"
MAX_PAYLOAD = 7_900  # PostgreSQL refuses a NOTIFY payload of 8,000 bytes or more
RECONNECT_S = 2.0
POLL_S = 0.5

Publish = Callable[[list[dict[str, Any]]], None]
Events = Callable[[Session, list[tuple[str, int]]], list[dict[str, Any]]]


def libpq_url(database_url: str) -> str:
    """A SQLAlchemy PostgreSQL URL (`postgresql+psycopg://…`) as psycopg connects to it."""
    return make_url(database_url).set(drivername="postgresql").render_as_string(hide_password=False)


def payloads(origin: str, events: list[dict[str, Any]]) -> list[str]:
    """The NOTIFY payloads that carry `events`: each event whole, or as (event, alert id) when too long."""
    out: list[str] = []
    for item in events:
        whole = nonfinite.dumps({"origin": origin, "events": [item]}, separators=(",", ":"))
        if len(whole.encode()) <= MAX_PAYLOAD:
            out.append(whole)
        else:
            ref = [[item["event"], int(item["alert"]["id"])]]
            out.append(json.dumps({"origin": origin, "ids": ref}, separators=(",", ":")))
    return out


class AlertRelay:
    """Sends this process's committed alert events to the other processes, and theirs to this process's hub.

    `publish` is the hub's publish; `load` turns (event, alert id) pairs back into events (for a payload
    sent as ids); `on_event` runs after each delivery (the app wakes the webhook sender with it).
    """

    def __init__(
        self, db: Database, *, publish: Publish, load: Events, on_event: Callable[[], None] | None = None
    ) -> None:
        self.db = db
        self.publish = publish
        self.load = load
        self.on_event = on_event
        self.origin = uuid.uuid4().hex
        self._stop = threading.Event()
        self._listening = threading.Event()
        self._thread: threading.Thread | None = None

    # -- sending (inside the storing transaction) ---------------------------------------------------------

    def send(self, session: Session, events: list[dict[str, Any]]) -> None:
        """Queue `events` for the other processes; PostgreSQL delivers them when the transaction commits."""
        for payload in payloads(self.origin, events):
            session.execute(
                text("SELECT pg_notify(:channel, :payload)"), {"channel": CHANNEL, "payload": payload}
            )

    # -- receiving (the listening thread) -----------------------------------------------------------------

    def start(self, wait_s: float = 10.0) -> None:
        """Start listening; waits (up to `wait_s`) until LISTEN is in place, so no event sent after is missed."""
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="canary-alert-relay", daemon=True)
        self._thread.start()
        if not self._listening.wait(wait_s):
            log.warning("alert relay: not listening after %.0f s; retrying in the background", wait_s)

    def stop(self) -> None:
        """Stop listening and close the connection."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=POLL_S + 5)
            self._thread = None

    @property
    def listening(self) -> bool:
        """Whether the relay's connection is listening now."""
        return self._listening.is_set()

    def _loop(self) -> None:
        url = libpq_url(self.db.url)
        while not self._stop.is_set():
            try:
                with psycopg.connect(url, autocommit=True) as conn:
                    conn.execute(f"LISTEN {CHANNEL}")
                    self._listening.set()
                    while not self._stop.is_set():
                        for note in conn.notifies(timeout=POLL_S):
                            self._deliver_logged(note.payload)
            except (
                Exception
            ):  # the database went away: events sent meanwhile are lost to this process's stream
                log.exception("alert relay: listening connection failed; reconnecting")
            self._listening.clear()
            self._stop.wait(RECONNECT_S)

    def _deliver_logged(self, payload: str) -> None:
        try:
            self.deliver(payload)
        except Exception:  # one event that cannot be delivered must not close the channel for the rest
            log.exception("alert relay: could not deliver %.200r", payload)

    def deliver(self, payload: str) -> int:
        """Publish one received payload to this process's hub; returns how many events it held."""
        try:
            message = json.loads(payload)
        except ValueError:
            log.warning("alert relay: ignored a payload that is not JSON: %.200r", payload)
            return 0
        if not isinstance(message, dict) or message.get("origin") == self.origin:
            return 0
        events = message.get("events")
        if not isinstance(events, list):
            refs = [(str(event), int(alert_id)) for event, alert_id in message.get("ids") or []]
            with self.db.read() as session:
                events = self.load(session, refs)
        if events:
            self.publish(events)
            if self.on_event is not None:
                self.on_event()
        return len(events)
