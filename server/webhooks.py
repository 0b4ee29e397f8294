"""Alert webhooks: one delivery row per (alert, URL), sent by a background thread with retries and backoff.

Ingest only inserts `webhook_deliveries` rows (status `pending`) inside its transaction and wakes the thread
after the commit, so a slow or failing receiver never holds up ingest. The thread posts each due delivery,
records the attempt (`attempts`, `last_error`) and either marks it `delivered`, schedules a retry
(`backoff_s * 2**(attempts - 1)`, capped), or gives up as `failed` after `max_attempts`. Pending rows left by
a stopped server are picked up again when the next one starts.

A URL is sent a generic JSON body, or Slack's `{"text": …}` when it is written `slack+https://…` (the prefix
is dropped before posting).

Address policy: only http(s) URLs, and only to public addresses. A host that is, or resolves to, a loopback,
link-local, private or otherwise non-global address is refused (at submission, `check_webhook_url`, and again
before every post, since DNS can change), unless the server's `webhook_allow_private` setting allows it. A
post goes to the address that was checked (the name is kept for the Host header and TLS), so a name cannot
resolve to a public address for the check and a private one for the connection.
"""

from __future__ import annotations

import ipaddress
import logging
import socket
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any
from urllib.parse import urlsplit, urlunsplit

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
Resolver = Callable[[str, int], list[str]]
ALLOW_SETTING = "CANARY_WEBHOOK_ALLOW_PRIVATE"


class WebhookURLError(ValueError):
    """A webhook URL the address policy refuses; the message says why."""


def resolve_host(host: str, port: int) -> list[str]:
    """Every address `host` resolves to for a TCP connection, in the resolver's order."""
    infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    return list(dict.fromkeys(str(info[4][0]) for info in infos))


def _internal(address: str) -> bool:
    ip = ipaddress.ip_address(address.split("%", 1)[0])  # an IPv6 zone ("fe80::1%eth0") is not part of it
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return not ip.is_global or ip.is_multicast


def check_webhook_url(
    url: str, *, allow_private: bool, resolve: Resolver = resolve_host, must_resolve: bool = True
) -> list[str]:
    """The addresses a webhook URL may be posted to, or WebhookURLError saying why the policy refuses it.

    Only http(s) with a host. Unless `allow_private`, every address the host is or resolves to must be
    public. A name that does not resolve is refused when `must_resolve` (sending), accepted otherwise
    (submission: it is checked again before every post). With `allow_private` no lookup is made ([]).
    """
    target, _kind = target_of(url)
    try:
        parts = urlsplit(target)
        port = parts.port
    except ValueError as exc:
        raise WebhookURLError(f"webhook {url!r} is not a valid URL: {exc}") from None
    if parts.scheme not in ("http", "https"):
        raise WebhookURLError(
            f"webhook {url!r}: only http:// and https:// URLs are allowed, not {parts.scheme or 'no scheme'}"
        )
    host = parts.hostname
    if not host:
        raise WebhookURLError(f"webhook {url!r} has no host")
    if allow_private:
        return []
    try:
        ipaddress.ip_address(host.split("%", 1)[0])
        addresses, literal = [host], True
    except ValueError:
        literal = False
        try:
            addresses = resolve(host, port or (443 if parts.scheme == "https" else 80))
        except (OSError, UnicodeError) as exc:
            if must_resolve:
                raise WebhookURLError(f"webhook host {host!r} does not resolve: {exc}") from None
            return []
    internal = [a for a in addresses if _internal(a)]
    if internal:
        via = "is" if literal else f"resolves to {internal[0]},"
        raise WebhookURLError(
            f"webhook {url!r}: {host} {via} a loopback, link-local or private address; webhooks go only "
            f"to public addresses unless the server allows private ones ({ALLOW_SETTING}=1)"
        )
    return addresses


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


def pinned_url(url: str, address: str) -> tuple[str, dict[str, str], dict[str, Any]]:
    """`url` rewritten to connect to `address`, with the Host header and TLS name of the original host."""
    parts = urlsplit(url)
    host = parts.hostname or ""
    netloc = f"[{address}]" if ":" in address else address
    if parts.port is not None:
        netloc += f":{parts.port}"
    headers = {"Host": parts.netloc.rsplit("@", 1)[-1]}
    extensions: dict[str, Any] = {"sni_hostname": host} if parts.scheme == "https" else {}
    return urlunsplit(parts._replace(netloc=netloc)), headers, extensions


def _post_to(address: str, url: str, body: dict[str, Any], timeout: float) -> None:
    pinned, headers, extensions = pinned_url(url, address)
    # No proxy from the environment: the connection must go to the address that was checked.
    with httpx.Client(timeout=timeout, trust_env=False) as client:
        response = client.post(pinned, json=body, headers=headers, extensions=extensions)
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
        post: Poster | None = None,
        clock: Callable[[], float] = time.monotonic,
        allow_private: bool = False,
        resolve: Resolver = resolve_host,
    ) -> None:
        """`post` replaces the HTTP call (tests); `allow_private` lifts the address policy (the setting)."""
        self.db = db
        self.max_attempts = max_attempts
        self.backoff_s = backoff_s
        self.max_backoff_s = max_backoff_s
        self.timeout_s = timeout_s
        self.poll_s = poll_s
        self.post = post or self._post_checked
        self.clock = clock
        self.allow_private = allow_private
        self.resolve = resolve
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

    def _post_checked(self, url: str, body: dict[str, Any], timeout: float) -> None:
        """Post under the address policy: checked now, and sent to the checked address only."""
        addresses = check_webhook_url(url, allow_private=self.allow_private, resolve=self.resolve)
        if not addresses:  # private addresses allowed: nothing to pin
            _post(url, body, timeout)
            return
        _post_to(addresses[0], url, body, timeout)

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
