"""Collapse detection on ingest: every stored batch feeds its run's detectors, and what they find is acted on.

`create_app` builds one `CollapseWatch` and hands `on_ingest` to metric ingest as an after-store hook and
`note_rollback` to the heartbeat as its rollback hook. For each stored batch the watch

1. loads the run's `rl.collapse.Monitor` under a per-run lock held to the end of the transaction
   (`lock_detectors`), so two processes storing batches for one run feed its Monitor one batch after the
   other. The Monitor is kept in memory between batches; each batch moves the stored
   `detector_state.updated_at` on from the value this process last saw, and when another process moved it
   (or the process restarted) the Monitor is read from the database instead and caught up (below),
2. feeds it only the keys a detector reads, by step and `names.feed_order` as `canary doctor` does (a key
   watched only for NaN/Inf costs nothing per point unless the batch has a non-finite value or such an
   episode is open),
3. stores the alerts in the ingest transaction: one row per (run, signature) episode; a warning that
   escalates to critical updates its row; a replayed or duplicated point is ignored by the Monitor, and an
   alert whose (run, signature, onset) row exists is never inserted twice. The Monitor's state (~90 KiB) is
   written with the batch that loaded it and then once per `STATE_EVERY_POINTS` fed points or
   `STATE_EVERY_S` seconds, not with every batch; a Monitor read from the database is caught up by feeding
   it the run's stored points after each key's last fed step (they were stored in the transactions that
   fed them, so none is missing), and what that raises again is already stored. Runs that were rolled back
   store their state with every batch: their stored points past a rollback belong to two timelines,
4. for each new or escalated alert: queues webhooks (settings and the job's `collapse.webhooks`), publishes
   it to the live stream once the transaction commits (and, on PostgreSQL, to the other server processes'
   streams: server.notify), asks the job's worker to record its next evaluation,
   and applies the job's `collapse.on_collapse` policy (notify | stop | rollback), each as a job event.

After a rollback is delivered to the worker, the run's Monitor is rebuilt from the stored points up to the
checkpoint's step as soon as the new training child's first points arrive (points the old child sent after
the rollback was asked are fed to the old Monitor, and no policy acts on them).
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import numpy as np
from sqlalchemy import event as orm_event
from sqlalchemy import select, text, update
from sqlalchemy.orm import Session

from rl.collapse import INFRASTRUCTURE, Monitor, RunContext, names
from rl.collapse import alerts as sig
from rl.collapse.alerts import SEVERITY_RANK
from rl.collapse.alerts import Alert as Finding
from rl.config import RunConfig
from server import queue
from server.db import Database
from server.job_states import LEASED, JobStatus
from server.metrics.batch import MAX_STEP
from server.metrics.points import points_by_step, read_points
from server.metrics.store import SeriesBatch
from server.models import Alert, DetectorState, Job, MetricKey, Run, utcnow
from server.notify import AlertRelay
from server.services import checkpoints as checkpoint_service
from server.settings import Settings
from server.webhooks import WebhookDispatcher

log = logging.getLogger("canary.collapse")

IGNORED, NON_FINITE_ONLY, SIGNAL = 0, 1, 2
_kinds: dict[str, int] = {}


def watch_kind(key: str) -> int:
    """Whether a detector reads this key: not at all, only for NaN/Inf, or as a signal (memoized per key)."""
    kind = _kinds.get(key)
    if kind is None:
        if names.signal_for(key) is not None:
            kind = SIGNAL
        elif names.watched_for_non_finite(key):
            kind = NON_FINITE_ONLY
        else:
            kind = IGNORED
        if len(_kinds) < 100_000:
            _kinds[key] = kind
    return kind


# -- run context -----------------------------------------------------------------------------------------

_action_spaces: dict[str, tuple[int | None, bool | None]] = {}
_action_lock = threading.Lock()


def action_space_of(config: RunConfig) -> tuple[int | None, bool | None]:
    """(action dimension, discrete) of a Gymnasium env id, made once per process; (None, None) when unknown."""
    from rl.env_catalog import is_maniskill

    env = config.env
    if env.backend == "maniskill" or (env.backend == "auto" and is_maniskill(env.id)):
        return None, None  # building a ManiSkill env here would need its simulator; the detectors do without
    cache_key = json.dumps([env.id, env.kwargs], sort_keys=True, default=str)
    with _action_lock:
        if cache_key in _action_spaces:
            return _action_spaces[cache_key]
        found: tuple[int | None, bool | None] = (None, None)
        try:
            import gymnasium
            from gymnasium import spaces

            made = gymnasium.make(env.id, **env.kwargs)
            try:
                space = made.action_space
                if isinstance(space, spaces.Discrete):
                    found = (int(space.n), True)
                elif isinstance(space, spaces.Box):
                    found = (int(np.prod(space.shape)), False)
            finally:
                made.close()
        except Exception as exc:  # an env the server cannot build: the context simply lacks the action space
            log.info("action space of %s unknown to the server (%s)", env.id, exc)
        _action_spaces[cache_key] = found
        return found


def run_config_of(run: Run) -> RunConfig | None:
    """The run's validated RunConfig for runs Canary trains; None for SDK and imported runs."""
    if run.source != "job" or not run.config:
        return None
    try:
        return RunConfig.model_validate(run.config)
    except ValueError:
        return None


def context_for(run: Run) -> RunContext:
    """What the detectors know before any point: from the run config for job runs; for SDK and imported runs,
    what their logged config says (algo, total_timesteps, gamma), as `canary doctor` and `canary import` read it."""
    config = run_config_of(run)
    if config is None:
        return RunContext.from_logged_config(run.config)
    action_dim, discrete = action_space_of(config)
    return RunContext.from_run_config(config, action_dim=action_dim, discrete=discrete)


# -- the live stream -------------------------------------------------------------------------------------


class AlertHub:
    """Fans committed alert events out to the live stream's subscribers (each a bounded list it drains)."""

    def __init__(self, max_backlog: int = 1000) -> None:
        self.max_backlog = max_backlog
        self._lock = threading.Lock()
        self._subscribers: list[list[dict[str, Any]]] = []

    @contextmanager
    def subscribe(self) -> Iterator[list[dict[str, Any]]]:
        """A list that receives every event published while the context is open."""
        inbox: list[dict[str, Any]] = []
        with self._lock:
            self._subscribers.append(inbox)
        try:
            yield inbox
        finally:
            with self._lock:
                self._subscribers.remove(inbox)

    def publish(self, events: list[dict[str, Any]]) -> None:
        """Hand events to every subscriber (a subscriber that stopped reading loses the oldest)."""
        with self._lock:
            for inbox in self._subscribers:
                inbox.extend(events)
                del inbox[: max(0, len(inbox) - self.max_backlog)]

    def drain(self, inbox: list[dict[str, Any]]) -> list[dict[str, Any]]:
        """Take what a subscriber's inbox holds."""
        with self._lock:
            taken = list(inbox)
            inbox.clear()
        return taken


def stored_events(session: Session, refs: list[tuple[str, int]]) -> list[dict[str, Any]]:
    """(event, alert id) pairs as live-stream events, read from the database (an id no longer stored is skipped).

    The alert relay's way back from a notification that carried only ids (see server.notify)."""
    out: list[dict[str, Any]] = []
    for event, alert_id in refs:
        row = session.get(Alert, alert_id)
        if row is not None:
            out.append({"event": event, "alert": alert_event(row, session.get(Run, row.run_id))})
    return out


# -- the per-run lock ------------------------------------------------------------------------------------

# The first key of PostgreSQL's two-key advisory locks that guard a run's detector state (the second is the
# run id); any other per-run lock picks another first key.
DETECTOR_LOCK = 0x43414E31


def lock_detectors(session: Session, run_id: int) -> None:
    """Hold the run's detector state until the transaction ends, so batches for one run are fed one at a time.

    Two server processes may store batches for the same run at once; each loads the stored Monitor, feeds
    its batch and stores the result, and without the lock the later store would drop what the other fed (and
    both could insert the same alert). On SQLite every write transaction holds the whole database already.
    """
    if session.get_bind().dialect.name == "postgresql":
        session.execute(
            text("SELECT pg_advisory_xact_lock(:kind, :run_id)"), {"kind": DETECTOR_LOCK, "run_id": run_id}
        )


# -- the watch ----------------------------------------------------------------------------------------


# How often a run's detector state is written when nothing else asks for it: before this many points are
# fed since it was last written, or once this many seconds have passed. Between writes, a process that reads
# the state from the database feeds it the stored points it lacks (fewer than this many).
STATE_EVERY_POINTS = 20_000
STATE_EVERY_S = 30.0


@dataclass
class _Loaded:
    """A run's Monitor as this process holds it, and the rollback (if any) whose rebuild is pending."""

    version: datetime | None  # detector_state.updated_at as this process last wrote or read it
    monitor: Monitor
    rebuild_to: int | None = None
    generation: int = 0  # rollbacks this run's Monitor was rebuilt after
    fresh: bool = True  # read from the database (or new) in this batch: its state is written with it
    unsaved: int = 0  # points fed since the state was last written
    saved_at: float = 0.0  # time.monotonic() of that write

    def defers(self, fed: int) -> bool:
        """Whether a batch of `fed` points may leave the stored state behind the Monitor (the module's step 3)."""
        return (
            not self.fresh
            and self.rebuild_to is None
            and self.generation == 0
            and self.unsaved + fed < STATE_EVERY_POINTS
            and time.monotonic() - self.saved_at < STATE_EVERY_S
        )

    def stored(self) -> dict[str, Any]:
        """What detector_state.state holds for it."""
        return {
            "monitor": self.monitor.state_dict(),
            "rebuild_to": self.rebuild_to,
            "generation": self.generation,
        }


@dataclass
class _Raised:
    """One stored alert row that is new or escalated, to notify and act on after storing."""

    row: Alert
    event: str  # "alert.raised" | "alert.escalated"
    infrastructure: bool


class CollapseWatch:
    """The detectors of every run this server ingests for, their alerts, notifications and policies."""

    def __init__(
        self,
        db: Database,
        settings: Settings,
        dispatcher: WebhookDispatcher,
        hub: AlertHub,
        relay: AlertRelay | None = None,
    ) -> None:
        """`relay` carries alert events to the other server processes (PostgreSQL); None with one process."""
        self.db = db
        self.settings = settings
        self.dispatcher = dispatcher
        self.hub = hub
        self.relay = relay
        self._cache: dict[int, _Loaded] = {}

    # -- loading and storing state --------------------------------------------------------------------

    def _load(self, session: Session, run_id: int) -> tuple[_Loaded, list[tuple[Finding, bool]]]:
        """The run's Monitor, current with every point stored before this batch, and what catching it up raised.

        The cached Monitor serves when the stored version is still the one this process saw: the same
        statement moves the version on, so a later batch in another process knows to read the database."""
        cached = self._cache.get(run_id)
        if cached is not None and self._move_on(session, run_id, cached):
            return cached, []
        self._cache.pop(run_id, None)
        row = session.execute(
            select(DetectorState.updated_at, DetectorState.state).where(DetectorState.run_id == run_id)
        ).first()
        if row is None:
            run = session.get(Run, run_id)
            return _Loaded(None, Monitor(context_for(run) if run is not None else None)), []
        state = row.state or {}
        loaded = _Loaded(
            row.updated_at,
            Monitor.from_state(state["monitor"]),
            state.get("rebuild_to"),
            int(state.get("generation", 0)),
        )
        if loaded.rebuild_to is not None or loaded.generation:
            return loaded, []  # stored with every batch (the module's step 3): nothing to catch up
        try:
            return loaded, self._catch_up(session, run_id, loaded.monitor)
        except Exception:
            # A stored point a detector fails on must not fail every later batch: go on without the points
            # since the last write (the state is written with this batch, so they are not fed again).
            log.exception(
                "run %d: catching the detectors up on stored points failed; going on without", run_id
            )
            loaded.monitor = Monitor.from_state(state["monitor"])
            return loaded, []

    def _catch_up(self, session: Session, run_id: int, monitor: Monitor) -> list[tuple[Finding, bool]]:
        """Feed a Monitor read from the database the run's stored points after each key's last fed step.

        Those points were fed, in the transactions that stored them, to a Monitor whose state was not
        written then. Fed again here by step and `names.feed_order` (the order of one batch), they bring
        the Monitor to where that one was; the alerts they raise are stored already (`_save_alert` keeps
        one row per episode), except those of this batch's own points, stored with it just before."""
        keys = session.execute(select(MetricKey.id, MetricKey.key).where(MetricKey.run_id == run_id)).all()
        conn = session.connection()
        behind: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        watched: list[tuple[str, int]] = []
        for key_id, key in keys:
            kind = watch_kind(key)
            if kind == IGNORED:
                continue
            after = monitor.last_step.get(key)
            points = read_points(conn, key_id, 0 if after is None else after + 1, MAX_STEP)
            if points[0].size:
                behind[key] = points
                watched.append((key, kind))
        return self._feed(monitor, behind, watched)

    def flush(self) -> int:
        """Write every state this process left behind its Monitor (at shutdown); returns how many it wrote.

        A state another process moved on since is left as that process stored it (it caught up on these
        points from the stored ones). Not writing is never a loss: a later load catches up (step 3)."""
        written = 0
        for run_id, loaded in list(self._cache.items()):
            if loaded.unsaved == 0:
                continue
            try:
                with self.db.write() as session:
                    lock_detectors(session, run_id)
                    if self._move_on(session, run_id, loaded, state=loaded.stored()):
                        loaded.unsaved, written = 0, written + 1
            except Exception:
                log.exception("run %d: writing the detector state at shutdown failed", run_id)
                self._cache.pop(run_id, None)
        return written

    @staticmethod
    def _move_on(session: Session, run_id: int, loaded: _Loaded, **values: Any) -> bool:
        """Move the stored version on from the one `loaded` holds, with `values` written beside it; whether it
        was still that one (no other process has fed the run since)."""
        if loaded.version is None:
            return False
        now = utcnow()
        moved = session.execute(
            update(DetectorState)
            .where(DetectorState.run_id == run_id, DetectorState.updated_at == loaded.version)
            .values(updated_at=now, **values)
        )
        if moved.rowcount != 1:  # type: ignore[attr-defined]
            return False
        loaded.version = now
        return True

    def _store(self, session: Session, run_id: int, loaded: _Loaded, fed: int) -> None:
        """Write the Monitor's state when this batch must (`_Loaded.defers`); keep the Monitor either way."""
        if loaded.defers(fed):
            loaded.unsaved += fed
            self._cache[run_id] = loaded
            return
        now = utcnow()
        state = loaded.stored()
        if loaded.version is None:
            session.add(DetectorState(run_id=run_id, state=state, updated_at=now))
            session.flush()
        else:
            session.execute(
                update(DetectorState)
                .where(DetectorState.run_id == run_id)
                .values(state=state, updated_at=now)
            )
        loaded.version, loaded.fresh, loaded.unsaved = now, False, 0
        loaded.saved_at = time.monotonic()
        self._cache[run_id] = loaded

    # -- ingest ---------------------------------------------------------------------------------------

    def on_ingest(self, session: Session, run_id: int, points: SeriesBatch) -> None:
        """The after-store hook: feed the batch's watched keys to the run's Monitor and act on what it finds."""
        watched = [(key, kind) for key in points if (kind := watch_kind(key)) != IGNORED]
        if not watched:
            return
        try:
            lock_detectors(session, run_id)
            loaded, found = self._load(session, run_id)
            if loaded.rebuild_to is not None and self._new_child(loaded.monitor, points, watched):
                loaded.monitor = self._rebuilt(session, run_id, loaded.rebuild_to)
                loaded.rebuild_to = None
                loaded.generation += 1
            found += self._feed(loaded.monitor, points, watched)
            self._store(session, run_id, loaded, sum(points[key][0].size for key, _kind in watched))
            self._raise(session, run_id, loaded, found, acting=loaded.rebuild_to is None)
        except Exception:
            self._cache.pop(run_id, None)  # the savepoint rolls back; reload what the database holds
            raise

    @staticmethod
    def _new_child(monitor: Monitor, points: SeriesBatch, watched: list[tuple[str, int]]) -> bool:
        """Whether a batch comes from the child restarted by a rollback: it logs steps the old one already did."""
        for key, _kind in watched:
            last = monitor.last_step.get(key)
            steps = points[key][0]  # (steps, values, wall times)
            if last is not None and steps.size and int(steps[0]) <= last:
                return True
        return False

    @staticmethod
    def _feed(
        monitor: Monitor, points: SeriesBatch, watched: list[tuple[str, int]]
    ) -> list[tuple[Finding, bool]]:
        """Feed the watched points in step order; returns each alert and whether it escalates an open warning."""
        nonfinite_open = monitor.episodes.get(sig.NON_FINITE, {})
        open_keys = set(nonfinite_open.get("keys", [])) if nonfinite_open.get("open") else set()
        fed: list[str] = []
        parts_steps: list[np.ndarray] = []
        parts_values: list[np.ndarray] = []
        parts_walls: list[np.ndarray] = []
        for key, kind in watched:
            steps, values, walls = points[key]
            if steps.size == 0:
                continue
            if kind == NON_FINITE_ONLY and key not in open_keys and bool(np.isfinite(values).all()):
                # Feeding these finite points would only move the key's replay mark: move it directly.
                top = int(steps[-1])
                if top > monitor.last_step.get(key, -(2**62)):
                    monitor.last_step[key] = top
                continue
            fed.append(key)
            parts_steps.append(steps)
            parts_values.append(values)
            parts_walls.append(walls)
        if not fed:
            return []
        sizes = [s.size for s in parts_steps]
        all_steps = np.concatenate(parts_steps)
        all_values = np.concatenate(parts_values)
        all_walls = np.concatenate(parts_walls)
        key_index = np.repeat(np.arange(len(fed)), sizes)
        # by step, then names.feed_order: the order `canary doctor` replays a log in, so both raise the same alerts
        rank = np.empty(len(fed), dtype=np.int64)
        rank[sorted(range(len(fed)), key=lambda i: names.feed_order(fed[i]))] = np.arange(len(fed))
        order = np.lexsort((rank[key_index], all_steps))
        found: list[tuple[Finding, bool]] = []
        warnings_open = _open_warnings(monitor)
        feed = monitor.feed
        for i, step, value, wall in zip(
            key_index[order].tolist(),
            all_steps[order].tolist(),
            all_values[order].tolist(),
            all_walls[order].tolist(),
            strict=True,
        ):
            was_open = {s for s in warnings_open if monitor.episodes[s]["open"]} if warnings_open else set()
            alerts = feed(fed[i], step, value, wall)
            if alerts:
                for alert in alerts:
                    found.append((alert, alert.severity == "critical" and alert.signature in was_open))
                warnings_open = _open_warnings(monitor)
        return found

    def _rebuilt(self, session: Session, run_id: int, up_to: int) -> Monitor:
        """A fresh Monitor fed the run's stored points up to `up_to` (its alerts are already stored)."""
        run = session.get(Run, run_id)
        monitor = Monitor(context_for(run) if run is not None else None)
        keys = session.execute(select(MetricKey.id, MetricKey.key).where(MetricKey.run_id == run_id)).all()
        wanted = {kid: key for kid, key in keys if watch_kind(key) != IGNORED}
        if wanted and up_to > 0:
            for kid, step, value in points_by_step(session, list(wanted), up_to):
                monitor.feed(wanted[kid], int(step), math.nan if value is None else float(value))
        log.info("run %d: detectors rebuilt from stored points up to step %d after a rollback", run_id, up_to)
        return monitor

    def note_rollback(self, session: Session, run_id: int, step: int) -> None:
        """A rollback to `step` was delivered: rebuild the Monitor when the restarted child's points arrive."""
        lock_detectors(session, run_id)
        loaded, caught_up = self._load(session, run_id)
        self._raise(session, run_id, loaded, caught_up, acting=False)
        loaded.rebuild_to = int(step)
        self._store(session, run_id, loaded, 0)
        # Everything after the checkpoint rolled back to belongs to the abandoned timeline.
        checkpoint_service.mark_unhealthy_from(session, run_id=run_id, step=int(step) + 1)

    # -- alerts ---------------------------------------------------------------------------------------

    def _raise(
        self,
        session: Session,
        run_id: int,
        loaded: _Loaded,
        found: list[tuple[Finding, bool]],
        *,
        acting: bool,
    ) -> None:
        """Store what the Monitor found (an episode stored already is skipped) and notify and act on the rest."""
        raised = [
            r
            for f, esc in found
            if (r := self._save_alert(session, run_id, f, esc, generation=loaded.generation)) is not None
        ]
        if raised:
            self._after_alerts(session, run_id, raised, acting=acting)

    def _save_alert(
        self, session: Session, run_id: int, found: Finding, escalates: bool, *, generation: int = 0
    ) -> _Raised | None:
        """Store one Monitor alert as a new row or as the escalation of its episode's row; None if stored already."""
        infrastructure = found.signature in INFRASTRUCTURE
        evidence = {**found.evidence, "key": found.key}
        now = utcnow()
        row = None
        if escalates:
            row = session.scalars(
                select(Alert)
                .where(
                    Alert.run_id == run_id, Alert.signature == found.signature, Alert.generation == generation
                )
                .order_by(Alert.id.desc())
                .limit(1)
            ).first()
        if row is None:
            row = session.scalars(
                select(Alert).where(
                    Alert.run_id == run_id,
                    Alert.signature == found.signature,
                    Alert.onset_step == found.onset_step,
                    Alert.generation == generation,
                )
            ).first()
            escalates = row is not None
        if row is not None:
            if SEVERITY_RANK.get(found.severity, 0) <= SEVERITY_RANK.get(row.severity, 0):
                return None
            row.severity = found.severity
            row.detected_step = found.detected_step
            row.evidence = {**evidence, "escalated_from": "warning"}
            row.advice = found.advice
            row.updated_at = now
            session.flush()
            return _Raised(row, "alert.escalated", infrastructure)
        row = Alert(
            run_id=run_id,
            signature=found.signature,
            severity=found.severity,
            onset_step=found.onset_step,
            detected_step=found.detected_step,
            evidence=evidence,
            advice=found.advice,
            created_at=now,
            generation=generation,
        )
        session.add(row)
        session.flush()
        return _Raised(row, "alert.raised", infrastructure)

    def _after_alerts(self, session: Session, run_id: int, raised: list[_Raised], *, acting: bool) -> None:
        run = session.get(Run, run_id)
        config = run_config_of(run) if run is not None else None
        job = session.scalars(
            select(Job).where(Job.run_id == run_id).order_by(Job.id.desc()).limit(1)
        ).first()
        urls = list(self.settings.webhooks) + (list(config.collapse.webhooks) if config else [])
        events: list[dict[str, Any]] = []
        queued = False
        for item in raised:
            if urls:
                queued = bool(self.dispatcher.enqueue(session, item.row, urls, event=item.event)) or queued
            events.append({"event": item.event, "alert": alert_event(item.row, run)})
            if job is not None and config is not None and acting and not item.infrastructure:
                apply_policy(session, job=job, config=config, alert=item.row, event=item.event)
        if self.relay is not None:
            self.relay.send(session, events)  # delivered to the other processes when this transaction commits
        hub, dispatcher = self.hub, self.dispatcher

        def committed(_session: Session) -> None:
            hub.publish(events)
            if queued:
                dispatcher.wake()

        orm_event.listen(session, "after_commit", committed, once=True)


def alert_event(row: Alert, run: Run | None) -> dict[str, Any]:
    """An alert as the live stream and the list endpoints show it."""
    return {
        "id": row.id,
        "run_id": row.run_id,
        "run_name": run.name if run is not None else None,
        "key": (row.evidence or {}).get("key"),
        "signature": row.signature,
        "severity": row.severity,
        "onset_step": row.onset_step,
        "detected_step": row.detected_step,
        "evidence": row.evidence,
        "advice": row.advice,
        "infrastructure": row.signature in INFRASTRUCTURE,
        "created_at": row.created_at.isoformat() if row.created_at else None,
        "updated_at": row.updated_at.isoformat() if row.updated_at else None,
    }


def _open_warnings(monitor: Monitor) -> set[str]:
    return {s for s, ep in monitor.episodes.items() if ep.get("open") and ep.get("severity") == "warning"}


# -- policies --------------------------------------------------------------------------------------------


def apply_policy(session: Session, *, job: Job, config: RunConfig, alert: Alert, event: str) -> str:
    """Act on a learning alert per the job's collapse policy; returns what was done (also a job event)."""
    now = utcnow()
    policy = config.collapse
    detail = {
        "alert_id": alert.id,
        "signature": alert.signature,
        "severity": alert.severity,
        "onset_step": alert.onset_step,
        "detected_step": alert.detected_step,
        "policy": policy.on_collapse,
        "escalation": event == "alert.escalated",
    }
    if job.status not in LEASED:
        return "none"
    if job.status == JobStatus.RUNNING:
        job.record_next_eval = True
    below = SEVERITY_RANK[alert.severity] < SEVERITY_RANK[policy.min_severity]
    if policy.on_collapse == "notify" or below:
        why = (
            f"below min_severity {policy.min_severity}"
            if below and policy.on_collapse != "notify"
            else "notify"
        )
        queue.record_event(
            session, job, reason=f"collapse alert: {alert.signature} ({why})", now=now, detail=detail
        )
        return "notify"
    if job.requested_action is not None or job.status != JobStatus.RUNNING:
        queue.record_event(
            session,
            job,
            reason=f"collapse alert: {alert.signature} (a {job.requested_action or job.status} is already under way)",
            now=now,
            detail=detail,
        )
        return "none"
    action = policy.on_collapse
    if action == "rollback" and job.rollbacks >= policy.max_rollbacks:
        detail["max_rollbacks"] = policy.max_rollbacks
        action = "stop"
        reason = (
            f"collapse policy: {alert.signature}; max_rollbacks ({policy.max_rollbacks}) reached, stopping"
        )
    elif action == "rollback":
        marked = checkpoint_service.mark_unhealthy_from(session, run_id=job.run_id, step=alert.onset_step)
        detail.update(
            rollback=job.rollbacks + 1, max_rollbacks=policy.max_rollbacks, unhealthy_checkpoints=marked
        )
        reason = f"collapse policy: {alert.signature} at step {alert.onset_step}; rolling back"
    else:
        reason = f"collapse policy: {alert.signature}; stopping with a final checkpoint"
    queue.request_action(session, job_id=job.id, action=action, now=now, reason=reason, detail=detail)
    return action
