"""The sweep driver: advances every running sweep, and prunes points as their metrics arrive.

One `SweepDriver` per app (built in `create_app`). Its background thread (started and stopped by the app's
lifespan, like the lease reaper) calls `run_once` every few seconds; each pass takes one sweep at a time in
its own write transaction, with the sweep's row locked (`FOR UPDATE` on PostgreSQL; on SQLite the
transaction's `BEGIN IMMEDIATE` holds the whole database), so several server processes never advance the
same sweep at once. A pass is idempotent, and reconciles Canary's rows with the Optuna study both ways:

1. an Optuna trial that is running but has no point (asked, then the server died before its jobs were
   committed) gets its point and jobs now, with the params Optuna gave it;
2. a point whose trials (jobs) have all ended is told to Optuna: its score, or pruned, or failed (a tell
   that Optuna already has, from a pass whose commit was lost, is skipped);
3. new points are asked of Optuna while fewer than `max_parallel` points run and the plan is not used up;
4. once every planned point has ended, the sweep is finished.

So a restart loses nothing: the next pass picks up where the last committed one stopped.

Pruning runs on ingest: `on_ingest` is an after-store hook (beside the collapse watch). When a trial of a
point under a pruner logs its metric, the point's next rung is checked: once every live seed has logged up
to it, the seeds' mean there is reported to the Optuna trial and `should_prune` asked. A pruned point's
trials are stopped through the queue's stop path (a final checkpoint, then `stopped`), queued ones
cancelled, each with the reason. A seed that reaches the pending rung before the point's other seeds is
paused there: its job is cancelled (a final checkpoint; its worker takes other work) and its trial's reason
says so (`paused at rung …`, which is what a restart reads the pause from); once the rung is decided it is
requeued if the point goes on, and its claim resumes it from that checkpoint, or it ends there, pruned, if
the point is cut. A collapse stop comes from the collapse watch itself (the trial's config
has `collapse.on_collapse: stop`); the driver records it as the trial's reason and, with
`early_stop.collapse: point`, stops the point's other seeds too.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import numpy as np
import optuna
from optuna.storages import RDBStorage
from optuna.study import Study
from optuna.trial import TrialState
from pydantic import ValidationError
from sqlalchemy import select
from sqlalchemy.orm import Session

from rl.sweep_spec import PathError, SweepSpec
from server import queue
from server.db import Database
from server.errors import ConflictError, InvalidInputError
from server.job_states import TERMINAL, JobStatus
from server.metrics.series import TRAIN_TIME_KEYS
from server.metrics.store import SeriesBatch
from server.models import Job, JobEvent, Run, utcnow
from server.periodic import Periodic
from server.services import jobs as jobs_service
from server.settings import Settings
from server.sweeps import scoring, study
from server.sweeps.tables import POINT_ENDED, Sweep, SweepPoint, SweepTrial

log = logging.getLogger("canary.sweeps")

ACTIVE = ("running", "pruning")
ENDED_STATUSES = frozenset(s.value for s in TERMINAL)
SCORED_STATUSES = (JobStatus.SUCCEEDED.value, JobStatus.STOPPED.value)
DROPPED_STATUSES = (JobStatus.FAILED.value, JobStatus.CANCELLED.value)
EVENT_REASON_CHARS = 200  # job_events.reason
CACHE_LIMIT = 100_000
MIN_IMPORTANCE_POINTS = 4
PRUNED_TRIAL_HEARTBEAT_S = 1.0  # a trial that may be stopped early heartbeats at least this often
PAUSED = "paused at rung"  # how a paused trial's reason starts (the mark a restart reads the pause from)


@dataclass(frozen=True)
class TrialRef:
    """Which sweep and point a run is a trial of."""

    sweep_id: int
    point_id: int


@dataclass(frozen=True)
class Seat:
    """One trial of a point, with its job and run as stored now."""

    trial: SweepTrial
    job: Job
    run: Run


def point_group(sweep_id: int, number: int) -> str:
    """The run group of a point's seeds (Compare's `group` filter shows them together)."""
    return f"sweep-{sweep_id}-point-{number}"


def sweep_tag(sweep_id: int) -> str:
    """The tag every trial of a sweep carries (Compare's `tag` filter shows the whole sweep)."""
    return f"sweep-{sweep_id}"


def collapse_text(signature: str) -> str:
    """A collapse signature as a reason says it: `sac_entropy_collapse` -> `entropy collapse`."""
    if signature == "non_finite":
        return "non-finite values"
    words = signature.split("_")
    if words and words[0] in ("sac", "ppo"):
        words = words[1:]
    return " ".join(words)


def resource_text(spec: SweepSpec, resource: float) -> str:
    """`8,000 env steps` or `12.5 s of training`."""
    if spec.early_stop.resource == "env_steps":
        return f"{resource:,.0f} env steps"
    return f"{resource:g} s of training"


def seats_of(session: Session, point_id: int) -> list[Seat]:
    """A point's trials with their jobs and runs, by seed."""
    rows = session.execute(
        select(SweepTrial, Job, Run)
        .join(Job, Job.id == SweepTrial.job_id)
        .join(Run, Run.id == SweepTrial.run_id)
        .where(SweepTrial.point_id == point_id)
        .order_by(SweepTrial.seed)
    ).all()
    return [Seat(trial, job, run) for trial, job, run in rows]


def is_paused(seat: Seat) -> bool:
    """A seed held at its point's pending rung: its job cancelled (or being cancelled) for the pause, its
    trial's reason saying so. It is requeued, to resume from its final checkpoint, if the point goes on."""
    paused = (seat.trial.reason or "").startswith(PAUSED)
    return paused and seat.job.status in (JobStatus.CANCELLED.value, JobStatus.STOPPING.value)


def trained_until_cut(seat: Seat) -> bool:
    """A paused seed whose point was then cut: cancelled, but what it trained up to the rung is a result."""
    cut = (seat.trial.reason or "").startswith("pruned")
    return cut and seat.job.status == JobStatus.CANCELLED.value and bool(seat.run.last_step)


def is_dropped(seat: Seat) -> bool:
    """A seed whose job failed or was cancelled for good: its point is judged without it."""
    if seat.job.status not in DROPPED_STATUSES:
        return False
    return not (is_paused(seat) or trained_until_cut(seat))


def _short(reason: str) -> str:
    return reason if len(reason) <= EVENT_REASON_CHARS else reason[: EVENT_REASON_CHARS - 1] + "…"


def _last_line(text: str | None) -> str:
    lines = [line for line in (text or "").strip().splitlines() if line.strip()]
    return lines[-1].strip() if lines else "no error text"


class SweepDriver:
    """Every sweep's advance (the background loop) and pruning (the after-store hook), over one Optuna store."""

    def __init__(self, db: Database, settings: Settings, *, interval: float | None = None) -> None:
        self.db = db
        self.settings = settings
        self.interval = interval if interval is not None else settings.reaper_interval_s
        self._storage: RDBStorage | None = None
        self._storage_lock = threading.Lock()
        self._specs: dict[int, SweepSpec] = {}
        self._studies: dict[str, Study] = {}
        self._trials: dict[int, TrialRef | None] = {}
        self._importance: dict[tuple[str, int], dict[str, Any]] = {}
        self._periodic: Periodic | None = None

    # -- the store and the studies ----------------------------------------------------------------------

    @property
    def storage(self) -> RDBStorage:
        """The Optuna storage beside Canary's database, opened on first use."""
        with self._storage_lock:
            if self._storage is None:
                self._storage = study.open_storage(self.settings.db_url, self.settings.data_dir)
            return self._storage

    def spec_of(self, sweep: Sweep) -> SweepSpec:
        """A sweep's spec as a model (stored already checked, so only its shape is read again)."""
        spec = self._specs.get(sweep.id)
        if spec is None:
            spec = SweepSpec.model_validate(sweep.spec)
            if len(self._specs) < CACHE_LIMIT:
                self._specs[sweep.id] = spec
        return spec

    def study_of(self, sweep: Sweep, spec: SweepSpec) -> Study:
        """A sweep's Optuna study, with the pruner its spec names."""
        found = self._studies.get(sweep.study_name)
        if found is None:
            found = study.load(self.storage, spec, sweep.study_name)
            if len(self._studies) < CACHE_LIMIT:
                self._studies[sweep.study_name] = found
        return found

    def create_study(self, sweep: Sweep, spec: SweepSpec) -> None:
        """Make a new sweep's study (before its first advance)."""
        self._studies[sweep.study_name] = study.create(self.storage, spec, sweep.study_name)
        self._specs[sweep.id] = spec

    def _trial_id(self, sweep: Sweep, number: int) -> int:
        study_id = self.storage.get_study_id_from_name(sweep.study_name)
        return self.storage.get_trial_id_from_study_id_trial_number(study_id, number)

    # -- the background loop ----------------------------------------------------------------------------

    def start(self) -> None:
        """Start the background loop (once per app start)."""
        self._periodic = Periodic(
            "canary-sweeps", self.interval, self.run_once, log=log, what="sweep driver pass"
        )
        self._periodic.start()

    def stop(self) -> None:
        """Stop the background loop and wait for its pass to end."""
        if self._periodic is not None:
            self._periodic.stop()
            self._periodic = None

    def run_once(self, now: datetime | None = None) -> int:
        """Advance every running sweep once, each in its own write transaction; returns how many were looked at."""
        with self.db.read() as session:
            ids = list(session.scalars(select(Sweep.id).where(Sweep.state == "running").order_by(Sweep.id)))
        for sweep_id in ids:
            try:
                with self.db.write() as session:
                    self.advance(session, sweep_id=sweep_id, now=now or utcnow())
            except Exception:  # one broken sweep must not hold up the others
                log.exception("sweep %d: advance failed; retried next pass", sweep_id)
        return len(ids)

    # -- one pass over one sweep ------------------------------------------------------------------------

    def advance(self, session: Session, *, sweep_id: int, now: datetime) -> None:
        """Reconcile a sweep with its study, tell ended points, ask new ones, finish it when all ended."""
        sweep = session.scalars(select(Sweep).where(Sweep.id == sweep_id).with_for_update()).one_or_none()
        if sweep is None or sweep.state != "running":
            return
        spec = self.spec_of(sweep)
        st = self.study_of(sweep, spec)
        trials = {t.number: t for t in st.get_trials(deepcopy=False)}
        points = {
            p.number: p for p in session.scalars(select(SweepPoint).where(SweepPoint.sweep_id == sweep.id))
        }
        for number, frozen in sorted(trials.items()):
            if number not in points and frozen.state == TrialState.RUNNING:
                log.info("sweep %d: point %d was asked but never queued; queuing it now", sweep.id, number)
                points[number] = self._start_point(session, sweep, spec, st, number, frozen.params, now)
        for point in points.values():
            if point.state in ACTIVE:
                self._settle(session, sweep, spec, st, point, now)
        active = sum(p.state in ACTIVE for p in points.values())
        asked = max(len(trials), len(points))
        while active < spec.max_parallel and len(points) < sweep.planned_points:
            st.sampler = study.sampler_for(spec, asked=asked)
            trial = st.ask(study.distributions(spec))
            asked += 1
            point = self._start_point(session, sweep, spec, st, trial.number, trial.params, now)
            points[trial.number] = point
            active += point.state in ACTIVE
        if len(points) >= sweep.planned_points and all(p.state in POINT_ENDED for p in points.values()):
            ended = [p.state for p in points.values()]
            counts = ", ".join(f"{ended.count(s)} {s}" for s in POINT_ENDED if ended.count(s))
            sweep.state = "finished"
            sweep.finished_at = now
            sweep.reason = f"all {len(points)} points ended ({counts})"
        session.flush()

    def _start_point(
        self,
        session: Session,
        sweep: Sweep,
        spec: SweepSpec,
        st: Study,
        number: int,
        raw_params: dict[str, Any],
        now: datetime,
    ) -> SweepPoint:
        """Record a point for an asked trial and queue one job per seed (or fail it, saying why)."""
        params = study.decode_params(spec, raw_params)
        point = SweepPoint(
            sweep_id=sweep.id, number=number, state="running", params=params, rungs=[], created_at=now
        )
        session.add(point)
        session.flush()
        try:
            config = spec.point_config(params)
        except (ValidationError, PathError) as exc:
            return self._fail_point(st, point, f"not a valid run config: {exc}", now)
        tags = list(dict.fromkeys([*config.tags, sweep_tag(sweep.id)]))
        try:
            with session.begin_nested():
                for seed in spec.seed_list():
                    named = config.model_copy(
                        update={"name": f"sweep{sweep.id}-p{number}-s{seed}", "tags": tags}
                    )
                    (job,) = jobs_service.submit(
                        session,
                        config=named,
                        seeds=[seed],
                        priority=0,
                        group=point_group(sweep.id, number),
                        max_attempts=self.settings.max_attempts,
                        now=now,
                        allow_private_webhooks=self.settings.webhook_allow_private,
                        allowed_env_modules=self.settings.env_modules,
                        maniskill_dir=jobs_service.maniskill_dir_to_check(
                            check=self.settings.maniskill_asset_check,
                            configured=self.settings.maniskill_asset_dir,
                        ),
                    )
                    session.add(
                        SweepTrial(
                            point_id=point.id, sweep_id=sweep.id, run_id=job.run_id, job_id=job.id, seed=seed
                        )
                    )
                session.flush()
        except InvalidInputError as exc:
            return self._fail_point(st, point, f"could not be queued: {exc}", now)
        return point

    def _fail_point(self, st: Study, point: SweepPoint, reason: str, now: datetime) -> SweepPoint:
        point.state = "failed"
        point.reason = reason
        point.finished_at = now
        st.tell(point.number, state=TrialState.FAIL, skip_if_finished=True)
        return point

    def _settle(
        self, session: Session, sweep: Sweep, spec: SweepSpec, st: Study, point: SweepPoint, now: datetime
    ) -> None:
        """Note collapse stops, and tell Optuna about a point once all its trials ended."""
        seats = seats_of(session, point.id)
        self._note_collapses(session, spec, point, seats, now)
        for seat in seats:
            if (seat.trial.reason or "").startswith(PAUSED) and not is_paused(seat):
                seat.trial.reason = None  # it ended (reached its end, failed) before its pause was obeyed
        if point.state == "running" and any(is_paused(s) for s in seats):
            # A paused seed's cancel may have landed after its point went on (the ingest that decided the
            # rung could not requeue a job still stopping), or before a restart: resume it now. The point's
            # row is locked first, as on ingest, so another server's ingest cannot decide the same rung.
            session.scalars(
                select(SweepPoint)
                .where(SweepPoint.id == point.id)
                .with_for_update()
                .execution_options(populate_existing=True)
            ).one()
            if point.state == "running":
                self.check_rungs(session, sweep, spec, point, now=now)
        if any(s.job.status not in ENDED_STATUSES or is_paused(s) for s in seats):
            return
        for seat in seats:
            if seat.job.status == JobStatus.FAILED.value and seat.trial.reason is None:
                seat.trial.reason = f"failed: {_last_line(seat.job.error or seat.run.error_tail)}"
        point.finished_at = now
        if point.state == "pruning":
            st.tell(point.number, state=TrialState.PRUNED, skip_if_finished=True)
            point.state = "pruned"
            return
        scored = [s for s in seats if s.job.status in SCORED_STATUSES]
        axis = scoring.score_axis(spec.metric)
        curves = [scoring.read_curve(session, s.run.id, spec.metric.name, axis) for s in scored]
        value = scoring.objective(curves, spec.metric)
        if value is None or not math.isfinite(value):
            if not scored:
                what = ", ".join(sorted({s.job.status for s in seats}))
                reason = f"no seed ended with a result (every trial {what})"
            else:
                reason = f"no seed logged a finite {spec.metric.name}"
            self._fail_point(st, point, reason, now)
            return
        st.tell(point.number, value, skip_if_finished=True)
        point.state = "done"
        point.score = value

    def _note_collapses(
        self, session: Session, spec: SweepSpec, point: SweepPoint, seats: Sequence[Seat], now: datetime
    ) -> None:
        """Record a collapse policy's stop as the trial's reason; in point mode, stop the point's other seeds."""
        stopped = [s for s in seats if s.job.status in (JobStatus.STOPPING.value, JobStatus.STOPPED.value)]
        if not stopped:
            return
        events = session.scalars(
            select(JobEvent).where(JobEvent.job_id.in_([s.job.id for s in stopped])).order_by(JobEvent.id)
        ).all()
        collapsed: dict[int, dict[str, Any]] = {}
        for event in events:
            asked = event.detail or {}
            if asked.get("action") == "stop" and asked.get("signature"):
                collapsed.setdefault(event.job_id, asked)
        for seat in stopped:
            found = collapsed.get(seat.job.id)
            if found is not None and seat.trial.reason is None:
                onset = found.get("onset_step")
                at = f", from step {onset:,}" if isinstance(onset, int) else ""
                seat.trial.reason = (
                    f"stopped: {collapse_text(str(found['signature']))} ({found['signature']}, "
                    f"{found.get('severity', 'critical')}{at})"
                )
        if spec.early_stop.collapse != "point" or point.state != "running" or not collapsed:
            return
        first = next(s for s in seats if s.job.id in collapsed)
        signature = str(collapsed[first.job.id]["signature"])
        reason = f"stopped: seed {first.trial.seed}'s {collapse_text(signature)} ({signature}); early_stop.collapse: point stops its other seeds"
        point.reason = reason
        self._stop_seats(session, [s for s in seats if s is not first], reason, now)

    def _stop_seats(self, session: Session, seats: Sequence[Seat], reason: str, now: datetime) -> None:
        """Stop each unfinished trial through the queue: a running one with a final checkpoint, a queued one cancelled."""
        for seat in seats:
            status = seat.job.status
            if is_paused(seat):
                # Held at the rung already (its final checkpoint written, or being written): it ends there,
                # cut with its point; its job stays cancelled, its trial says why.
                seat.trial.reason = reason
                if status == JobStatus.CANCELLED.value:
                    seat.run.summary = {**(seat.run.summary or {}), "stop_reason": _short(reason)}
                continue
            if status in ENDED_STATUSES or status == JobStatus.STOPPING.value:
                continue
            seat.trial.reason = reason
            try:
                if status == JobStatus.QUEUED.value:
                    queue.cancel(session, job_id=seat.job.id, now=now, reason=_short(reason))
                else:
                    queue.request_action(
                        session,
                        job_id=seat.job.id,
                        action="stop",
                        now=now,
                        reason=_short(reason),
                        detail={"sweep_id": seat.trial.sweep_id, "point_id": seat.trial.point_id},
                    )
            except ConflictError:  # it ended between the read and now: nothing left to stop
                continue

    # -- cancel -----------------------------------------------------------------------------------------

    def cancel(
        self, session: Session, *, sweep: Sweep, now: datetime, reason: str = "cancelled by user"
    ) -> None:
        """End a running sweep: cancel its unfinished trials and tell Optuna its open points failed."""
        spec = self.spec_of(sweep)
        st = self.study_of(sweep, spec)
        for point in session.scalars(select(SweepPoint).where(SweepPoint.sweep_id == sweep.id)):
            if point.state not in ACTIVE:
                continue
            for seat in seats_of(session, point.id):
                if is_paused(seat):
                    seat.trial.reason = f"sweep {reason} while its seed was paused at a rung"
                if seat.job.status in ENDED_STATUSES:
                    continue
                seat.trial.reason = seat.trial.reason or f"sweep {reason}"
                try:
                    queue.cancel(
                        session, job_id=seat.job.id, now=now, reason=_short(f"sweep {sweep.id} {reason}")
                    )
                except ConflictError:
                    continue
            point.state = "cancelled"
            point.reason = point.reason or f"sweep {reason}"
            point.finished_at = now
        for frozen in st.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
            st.tell(frozen.number, state=TrialState.FAIL, skip_if_finished=True)
        sweep.state = "cancelled"
        sweep.reason = reason
        sweep.finished_at = now
        session.flush()

    # -- pruning on ingest ------------------------------------------------------------------------------

    def _trial_ref(self, session: Session, run_id: int) -> TrialRef | None:
        if run_id in self._trials:
            return self._trials[run_id]
        row = session.execute(
            select(SweepTrial.sweep_id, SweepTrial.point_id).where(SweepTrial.run_id == run_id)
        ).first()
        # A run's trial row is made in the transaction that makes the run, before any point of it can arrive,
        # so "not a trial" is as final as "a trial of point p".
        ref = TrialRef(int(row[0]), int(row[1])) if row is not None else None
        if len(self._trials) < CACHE_LIMIT:
            self._trials[run_id] = ref
        return ref

    def on_ingest(self, session: Session, run_id: int, points: SeriesBatch) -> None:
        """The after-store hook: a trial of a pruned sweep logged its metric; check its point's next rungs."""
        ref = self._trial_ref(session, run_id)
        if ref is None:
            return
        sweep = session.get(Sweep, ref.sweep_id)
        if sweep is None or sweep.state != "running":
            return
        spec = self.spec_of(sweep)
        if spec.early_stop.pruner == "none":
            return
        keys = {spec.metric.name, *(TRAIN_TIME_KEYS if spec.early_stop.resource == "train_time" else ())}
        if not keys.intersection(points):
            return
        point = session.scalars(
            select(SweepPoint).where(SweepPoint.id == ref.point_id).with_for_update()
        ).one()
        if point.state == "running":
            self.check_rungs(session, sweep, spec, point, now=utcnow())

    def check_rungs(
        self, session: Session, sweep: Sweep, spec: SweepSpec, point: SweepPoint, *, now: datetime
    ) -> None:
        """Report every rung all of the point's live seeds have logged up to; prune the point if Optuna says so.

        A seed that has logged past the pending rung while another has not is paused there (its job
        cancelled: a final checkpoint, its worker freed) rather than left training past the rung on a point
        that may be cut; once the rung is decided and the point goes on, the paused seeds are requeued and
        resume from that checkpoint.
        """
        seats = seats_of(session, point.id)
        live = [s for s in seats if not is_dropped(s)]
        if not live:
            return
        early = spec.early_stop
        curves = {
            s.trial.id: scoring.read_curve(session, s.run.id, spec.metric.name, early.resource) for s in live
        }
        if early.resource == "env_steps":
            end = float(min(planned_steps(s) for s in live))
        else:
            end = early.max_resource if early.max_resource is not None else math.inf
        st = self.study_of(sweep, spec)
        while True:
            k = len(point.rungs)
            resource = early.rung(k)
            if resource >= end:
                break
            past = {s.trial.id: _logged_past(curves[s.trial.id].x, resource) for s in live}
            # A paused seed has ended only for now: it has reached this rung if it logged past it.
            if not all(
                past[s.trial.id] or (s.job.status in ENDED_STATUSES and not is_paused(s)) for s in live
            ):
                waiting = [s for s in live if not past[s.trial.id]]
                if early.pause_at_rungs:
                    self._pause_seats(
                        session, spec, [s for s in live if past[s.trial.id]], waiting, k, resource, now
                    )
                break
            values = [
                v
                for s in live
                if (v := scoring.value_at(curves[s.trial.id], resource, spec.metric)) is not None
            ]
            mean = float(np.mean(values)) if values else None
            point.rungs = [
                *point.rungs,
                {"rung": k + 1, "resource": resource, "value": mean, "seeds": len(values)},
            ]
            if mean is None:
                continue  # nothing logged at or before this rung: nothing to compare there
            trial = optuna.trial.Trial(st, self._trial_id(sweep, point.number))
            trial.report(mean, study.to_units(spec, resource))
            if trial.should_prune():
                reason = self._prune_reason(sweep, spec, st, point, k, resource, mean, len(values))
                point.state = "pruning"
                point.reason = reason
                self._stop_seats(session, seats, reason, now)
                return
        pending = early.rung(len(point.rungs))
        for seat in live:
            # Paused at a rung that is now decided (the point went on), or past the last rung: train on.
            if is_paused(seat) and (pending >= end or not _logged_past(curves[seat.trial.id].x, pending)):
                self._resume(session, point, seat, now)

    def _pause_seats(
        self,
        session: Session,
        spec: SweepSpec,
        arrived: Sequence[Seat],
        waiting: Sequence[Seat],
        k: int,
        resource: float,
        now: datetime,
    ) -> None:
        """Hold the seeds that reached the pending rung until the others have: cancel their running jobs."""
        others = ", ".join(str(s.trial.seed) for s in waiting)
        reason = (
            f"{PAUSED} {k + 1} ({resource_text(spec, resource)}) until its point is decided: "
            f"waiting for seed{'s' if len(waiting) > 1 else ''} {others}"
        )
        for seat in arrived:
            if seat.job.status != JobStatus.RUNNING.value or seat.job.requested_action is not None:
                continue  # queued, ended, or already asked to stop: nothing to pause
            try:
                queue.cancel(session, job_id=seat.job.id, now=now, reason=_short(reason))
            except ConflictError:
                continue
            seat.trial.reason = reason

    def _resume(self, session: Session, point: SweepPoint, seat: Seat, now: datetime) -> None:
        """Requeue a paused seed whose point went on; its claim resumes it from its newest checkpoint."""
        if seat.job.status != JobStatus.CANCELLED.value:
            return  # its cancel has not landed yet; the next pass requeues it
        rungs = len(point.rungs)
        queue.requeue(
            session,
            job_id=seat.job.id,
            now=now,
            reason=_short(f"resumed: point {point.number} went on at rung {rungs}"),
        )
        seat.trial.reason = None
        summary = dict(seat.run.summary or {})
        summary.pop("stop_reason", None)  # it was the pause's; the run goes on
        seat.run.summary = summary

    def _prune_reason(
        self,
        sweep: Sweep,
        spec: SweepSpec,
        st: Study,
        point: SweepPoint,
        k: int,
        resource: float,
        mean: float,
        seeds: int,
    ) -> str:
        """Why the pruner stopped a point, in words: where, on what value, against what."""
        where = f"pruned at rung {k + 1} ({resource_text(spec, resource)})"
        what = f"{scoring.rung_value_name(spec)} {mean:.4g}" + (
            f" (mean of {seeds} seeds)" if seeds > 1 else ""
        )
        rf = spec.early_stop.reduction_factor
        best = "above" if study.direction(spec) == "maximize" else "below"
        if not math.isfinite(mean):
            return f"{where}: {what} is not a number"
        if spec.early_stop.pruner == "hyperband":
            return f"{where} by Hyperband: {what} is not in the best 1/{rf} of its bracket at that rung"
        if spec.early_stop.pruner in ("median", "percentile"):
            return self._percentile_reason(spec, st, point, where, what, resource, best)
        attrs = self.storage.get_trial(self._trial_id(sweep, point.number)).system_attrs
        done = sorted(int(key.rsplit("_", 1)[1]) for key in attrs if key.startswith("completed_rung_"))
        key = f"completed_rung_{done[-1]}" if done else f"completed_rung_{k}"
        competing = sorted(
            float(t.system_attrs[key]) for t in st.get_trials(deepcopy=False) if key in t.system_attrs
        )
        if len(competing) < 2:
            return f"{where}: {what}"
        keep = max(len(competing) // rf, 1)
        cut = competing[-keep] if best == "above" else competing[keep - 1]
        return (
            f"{where}: {what} is not in the best 1/{rf} of the {len(competing)} points that reached it "
            f"(to go on it had to be {best} {cut:.4g})"
        )

    def _percentile_reason(
        self, spec: SweepSpec, st: Study, point: SweepPoint, where: str, what: str, resource: float, best: str
    ) -> str:
        """Why the median or percentile pruner cut a point: its best rung value against the completed points'."""
        step = study.to_units(spec, resource)
        complete = st.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
        theirs = [float(t.intermediate_values[step]) for t in complete if step in t.intermediate_values]
        early = spec.early_stop
        kept = 50.0 if early.pruner == "median" else float(early.percentile or 50.0)
        cut = float(np.nanpercentile(theirs, 100 - kept if best == "above" else kept)) if theirs else math.nan
        mine = [float(r["value"]) for r in point.rungs if r.get("value") is not None]
        pick = max if best == "above" else min
        own = f" (its best rung so far {pick(mine):.4g})" if mine and pick(mine) != mine[-1] else ""
        verdict = "is below the median" if early.pruner == "median" else f"is not in the top {kept:g}%"
        if best == "below" and early.pruner == "median":
            verdict = "is above the median"
        bound = "at least" if best == "above" else "at most"
        return (
            f"{where}: {what}{own} {verdict} of the {len(theirs)} completed points there "
            f"(to go on it had to be {bound} {cut:.4g})"
        )

    # -- importance -------------------------------------------------------------------------------------

    def importance(self, sweep: Sweep, spec: SweepSpec) -> dict[str, Any]:
        """fANOVA importance of each swept field over the completed points (Optuna's evaluator), cached per count."""
        try:
            st = self.study_of(sweep, spec)
            complete = st.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
        except Exception as exc:  # the study store may be unreadable; the rest of the answer still stands
            return {
                "method": "fanova",
                "values": None,
                "n_points": 0,
                "why": f"the Optuna study cannot be read: {exc}",
            }
        n = len(complete)
        if n < MIN_IMPORTANCE_POINTS:
            return {
                "method": "fanova",
                "values": None,
                "n_points": n,
                "why": f"needs at least {MIN_IMPORTANCE_POINTS} points with a score; {n} so far",
            }
        cached = self._importance.get((sweep.study_name, n))
        if cached is not None:
            return cached
        from optuna.importance import (
            FanovaImportanceEvaluator,
            get_param_importances,
        )  # scikit-learn: slow to import

        try:
            values = get_param_importances(st, evaluator=FanovaImportanceEvaluator(seed=0))
            answer: dict[str, Any] = {
                "method": "fanova",
                "values": {path: float(v) for path, v in values.items()},
                "n_points": n,
                "why": None,
            }
        except (ValueError, RuntimeError) as exc:
            answer = {"method": "fanova", "values": None, "n_points": n, "why": str(exc)}
        if len(self._importance) < CACHE_LIMIT:
            self._importance[(sweep.study_name, n)] = answer
        return answer


def trial_heartbeat_seconds(session: Session, *, run_id: int, default: float) -> float:
    """How often a worker is to heartbeat a run's job: at most every PRUNED_TRIAL_HEARTBEAT_S for a trial
    of a sweep that stops trials early (a pruner, or a collapse that stops the point's other seeds).

    Such a trial hears "stop" only at its next heartbeat; at the default 5 s a fast trainer (PPO on
    CartPole trains several thousand env steps a second) would train past its rung for most of that.
    """
    row = session.execute(
        select(Sweep.spec)
        .join(SweepTrial, SweepTrial.sweep_id == Sweep.id)
        .where(SweepTrial.run_id == run_id)
    ).first()
    if row is None:
        return default
    early = (row[0] or {}).get("early_stop") or {}
    stops_others = early.get("pruner", "none") != "none" or early.get("collapse") == "point"
    return min(default, PRUNED_TRIAL_HEARTBEAT_S) if stops_others else default


def planned_steps(seat: Seat) -> int:
    """The env steps a trial's run is to train (its config's total_timesteps)."""
    return int((seat.run.config or {}).get("total_timesteps") or seat.run.total_timesteps or 0)


def _logged_past(xs: np.ndarray, resource: float) -> bool:
    return bool(xs.size) and float(xs[-1]) >= resource
