"""Alert webhooks: one delivery row per (alert, URL), sent by a background thread with retries and backoff.

Ingest only inserts `webhook_deliveries` rows (status `pending`) inside its transaction and wakes the thread
after the commit, so a slow or failing receiver never holds up ingest. The thread posts each due delivery,
records the attempt (`attempts`, `last_error`) and either marks it `delivered`, schedules a retry
(`backoff_s * 2**(attempts - 1)`, capped), or gives up as `failed` after `max_attempts`. Pending rows left by
a stopped server are picked up again when the next one starts.

A URL is sent a generic JSON body, or Slack's `{"text": …}` when it is written `slack+https://…` (the prefix
is dropped before posting).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

import httpx
from sqlalchemy import select
from sqlalchemy.orm import Session

from rl.collapse import INFRASTRUCTURE, TITLES
from server.db import Database
from server.models import Alert, Run, WebhookDelivery, utcnow

log = logging.getLogger("canary.webhooks")

SLACK_PREFIX = "slack+"
PENDING, DELIVERED, FAILED = "pending", "delivered", "failed"
ERROR_CHARS = 500

Poster = Callable[[str, dict[str, Any], float], None]


def target_of(url: str) -> tuple[str, str]:
    """The URL to post to and the body kind ("slack" or "json") a configured webhook asks for."""
    if url.startswith(SLACK_PREFIX):
        return url[len(SLACK_PREFIX) :], "slack"
    return url, "json"


def alert_payload(alert: Alert, run: Run | None, *, event: str) -> dict[str, Any]:
    """The generic JSON body: what happened, to which run, and what to do about it."""
    return {
        "event": event,
        "alert": {
            "id": alert.id,
            "run_id": alert.run_id,
            "signature": alert.signature,
            "title": TITLES.get(alert.signature, alert.signature),
            "severity": alert.severity,
            "onset_step": alert.onset_step,
            "detected_step": alert.detected_step,
            "evidence": alert.evidence,
            "advice": alert.advice,
            "infrastructure": alert.signature in INFRASTRUCTURE,
        },
        "run": None
        if run is None
        else {
            "id": run.id,
            "name": run.name,
            "project": run.project,
            "group": run.group,
            "source": run.source,
        },
    }


def slack_text(payload: dict[str, Any]) -> str:
    """One Slack message for an alert payload."""
    alert, run = payload["alert"], payload.get("run") or {}
    who = run.get("name") or f"run {alert['run_id']}"
    verb = "escalated to" if payload["event"] == "alert.escalated" else "raised"
    return (
        f"Canary: {alert['title']} {verb} {alert['severity']} on {who} at step {alert['detected_step']} "
        f"(onset {alert['onset_step']}). {alert['advice']}"
    )


def body_for(kind: str, payload: dict[str, Any]) -> dict[str, Any]:
    """The body a webhook of this kind is sent."""
    return {"text": slack_text(payload)} if kind == "slack" else payload


def _post(url: str, body: dict[str, Any], timeout: float) -> None:
    response = httpx.post(url, json=body, timeout=timeout)
    if response.status_code >= 300:
        raise RuntimeError(f"HTTP {response.status_code}: {response.text[:200]}")


class WebhookDispatcher:
    """Queues alert deliveries in the database and sends them from one background thread."""

    def __init__(
        self,
        db: Database,
        *,
        max_attempts: int = 5,
        backoff_s: float = 2.0,
        max_backoff_s: float = 300.0,
        timeout_s: float = 5.0,
        poll_s: float = 5.0,
        post: Poster = _post,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.db = db
        self.max_attempts = max_attempts
        self.backoff_s = backoff_s
        self.max_backoff_s = max_backoff_s
        self.timeout_s = timeout_s
        self.poll_s = poll_s
        self.post = post
        self.clock = clock
        self._due: dict[int, float] = {}  # delivery id -> when its next attempt may run (absent: now)
        self._events: dict[int, str] = {}  # delivery id -> "alert.raised" | "alert.escalated"
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- queueing (inside the ingest transaction) -----------------------------------------------------

    def enqueue(
        self, session: Session, alert: Alert, urls: Iterable[str], *, event: str
    ) -> list[WebhookDelivery]:
        """Add a pending delivery of `alert` to each URL; they are sent once the transaction commits."""
        rows = [
            WebhookDelivery(alert_id=alert.id, url=url, status=PENDING, attempts=0)
            for url in dict.fromkeys(urls)
        ]
        if not rows:
            return []
        session.add_all(rows)
        session.flush()
        for row in rows:
            self._events[row.id] = event
        return rows

    def wake(self) -> None:
        """Look for due deliveries now (called after a commit that queued some)."""
        self._wake.set()

    # -- sending (the background thread) --------------------------------------------------------------

    def start(self) -> None:
        """Start the sending thread (idempotent)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="canary-webhooks", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the thread; deliveries still pending stay in the database for the next start."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=self.timeout_s + 5)
            self._thread = None

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.run_once()
            except Exception:  # a broken sweep is retried on the next wake; the thread stays up
                log.exception("webhook sweep failed")
            wait = self.poll_s
            if self._due:
                wait = max(0.0, min(wait, min(self._due.values()) - self.clock()))
            self._wake.wait(wait)
            self._wake.clear()

    def run_once(self) -> int:
        """Attempt every delivery that is due; returns how many were attempted."""
        now = self.clock()
        with self.db.read() as session:
            pending = session.scalars(
                select(WebhookDelivery.id)
                .where(WebhookDelivery.status == PENDING)
                .order_by(WebhookDelivery.id)
            ).all()
        attempted = 0
        for delivery_id in pending:
            if self._stop.is_set():
                break
            if self._due.get(delivery_id, now) > now:
                continue
            self._attempt(delivery_id)
            attempted += 1
        return attempted

    def _attempt(self, delivery_id: int) -> None:
        with self.db.read() as session:
            delivery = session.get(WebhookDelivery, delivery_id)
            if delivery is None or delivery.status != PENDING:
                self._due.pop(delivery_id, None)
                return
            alert = session.get(Alert, delivery.alert_id)
            run = session.get(Run, alert.run_id) if alert is not None else None
            if alert is None:
                return
            event = self._events.get(delivery_id) or (
                "alert.escalated" if alert.updated_at else "alert.raised"
            )
            url, kind = target_of(delivery.url)
            body = body_for(kind, alert_payload(alert, run, event=event))
        error: str | None = None
        try:
            self.post(url, body, self.timeout_s)
        except Exception as exc:  # any transport or HTTP failure is one failed attempt, retried with backoff
            error = f"{type(exc).__name__}: {exc}"[:ERROR_CHARS]
        with self.db.write() as session:
            delivery = session.get(WebhookDelivery, delivery_id)
            if delivery is None:
                return
            delivery.attempts += 1
            if error is not None:
                delivery.last_error = error  # a later success keeps the last failure's reason
            if error is None:
                delivery.status = DELIVERED
                delivery.delivered_at = utcnow()
            elif delivery.attempts >= self.max_attempts:
                delivery.status = FAILED
                log.warning("webhook %s gave up after %d attempts: %s", url, delivery.attempts, error)
            else:
                delay = min(self.max_backoff_s, self.backoff_s * 2 ** (delivery.attempts - 1))
                self._due[delivery_id] = self.clock() + delay
            if delivery.status != PENDING:
                self._due.pop(delivery_id, None)
                self._events.pop(delivery_id, None)
