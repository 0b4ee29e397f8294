"""The job queue: a documented state machine, an atomic claim, leases, and the reaper.

Plain functions over a Session with the clock passed in (`now=`), so tests drive every path without sleeping.
Callers own the transaction: these functions only flush, and claims must run inside a write transaction
(`Database.write()`; on SQLite that is BEGIN IMMEDIATE, so two claimers can never read the same queued row).

The states and the only transitions allowed between them are `server.job_states` (the table is there);
every change goes through `transition`, which raises IllegalTransition for any other and appends the
job_events row that records it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from server.errors import ConflictError, NotFoundError
from server.job_states import LEASED as LEASED
from server.job_states import TERMINAL as TERMINAL
from server.job_states import TRANSITIONS as TRANSITIONS
from server.job_states import IllegalTransition as IllegalTransition
from server.job_states import JobStatus as JobStatus
from server.job_states import can_transition as can_transition
from server.models import Job, JobEvent, Run, Worker
from server.resume import Resume, latest_checkpoint, resume_of_new_run, rollback_target

ERROR_TAIL_CHARS = 8000

# Called as hook(session, run_id, checkpoint_step) when a rollback is delivered, in the heartbeat's transaction.
OnRollback = Callable[[Session, int, int], None]


class LeaseLost(ConflictError):
    """The worker no longer holds the job's lease (it expired and the job was requeued or reclaimed)."""


def transition(
    session: Session,
    job: Job,
    target: JobStatus,
    *,
    reason: str,
    now: datetime,
    detail: dict[str, Any] | None = None,
) -> JobEvent:
    """Move a job to `target` if allowed, and append the job_events row that records it."""
    current = job.status
    if not can_transition(current, target):
        raise IllegalTransition(job.id, current, target)
    job.status = target.value
    event = JobEvent(
        job_id=job.id, from_status=current, to_status=target.value, reason=reason, at=now, detail=detail or {}
    )
    session.add(event)
    return event


def record_event(
    session: Session, job: Job, *, reason: str, now: datetime, detail: dict[str, Any] | None = None
) -> None:
    """Append an event that changes no status (a rollback asked, a heartbeat-delivered action)."""
    session.add(
        JobEvent(
            job_id=job.id,
            from_status=job.status,
            to_status=job.status,
            reason=reason,
            at=now,
            detail=detail or {},
        )
    )


def error_tail(error: str | None) -> str | None:
    """The end of an error text (a traceback's last lines say what went wrong)."""
    if error is None:
        return None
    return error if len(error) <= ERROR_TAIL_CHARS else "…" + error[-ERROR_TAIL_CHARS:]


@dataclass(frozen=True)
class Claim:
    """A job handed to a worker, with everything it needs to start or resume."""

    job: Job
    run: Run
    resume: Resume | None


@dataclass(frozen=True)
class HeartbeatAnswer:
    """What a heartbeat tells the worker: go on, or the action asked of the job, and the new lease end."""

    action: str
    lease_expires_at: datetime
    rollback_to: Resume | None = None
    record_next_eval: bool = False


def get_job(session: Session, job_id: int) -> Job:
    """The job with this id, or NotFoundError."""
    job = session.get(Job, job_id)
    if job is None:
        raise NotFoundError("job", job_id)
    return job


def job_for_write(session: Session, job_id: int) -> Job:
    """The job with this id, read afresh after locking its run's row and then its own (NotFoundError if none).

    Ingest locks a run's row first and then, when a collapse policy acts, its job's; every path here that changes
    a job and its run takes the two in that same order, so two server processes on one PostgreSQL never wait on
    each other in a cycle (a heartbeat that locked the job before the run could deadlock with a batch of that
    run). SQLite takes one writer at a time, and these locks are no-ops there.
    """
    run_id = session.scalar(select(Job.run_id).where(Job.id == job_id))
    job = _lock_run_then_job(session, job_id, run_id) if run_id is not None else None
    if job is None:
        raise NotFoundError("job", job_id)
    return job


def _lock_run_then_job(
    session: Session, job_id: int, run_id: int, *conditions: Any, skip_locked: bool = False
) -> Job | None:
    """Lock a job's run row and then the job's (the one order every writer takes), and read the job afresh.

    None when the job is gone or no longer meets `conditions`, or, with `skip_locked`, when another transaction
    holds either row.
    """
    run_locked = session.execute(
        select(Run.id).where(Run.id == run_id).with_for_update(skip_locked=skip_locked)
    ).scalar_one_or_none()
    if run_locked is None:
        return None
    return session.scalars(
        select(Job)
        .where(Job.id == job_id, *conditions)
        .with_for_update(skip_locked=skip_locked)
        .execution_options(populate_existing=True)
    ).one_or_none()


def upsert_worker(
    session: Session,
    *,
    worker_id: str,
    now: datetime,
    name: str | None = None,
    host: str | None = None,
    pid: int | None = None,
    current_job_id: int | None = None,
) -> Worker:
    """Record that a worker was seen now (creating its row on first sight)."""
    worker = session.get(Worker, worker_id)
    if worker is None:
        worker = Worker(id=worker_id, name=name, host=host, pid=pid, started_at=now, last_heartbeat=now)
        session.add(worker)
    else:
        worker.last_heartbeat = now
        if name is not None:
            worker.name = name
        if host is not None:
            worker.host = host
        if pid is not None:
            worker.pid = pid
    worker.current_job_id = current_job_id
    return worker


def claim(
    session: Session,
    *,
    worker_id: str,
    now: datetime,
    lease_seconds: float,
    name: str | None = None,
    host: str | None = None,
    pid: int | None = None,
) -> Claim | None:
    """Atomically take the highest-priority queued job (oldest first) for a worker; None when none is queued.

    One UPDATE picks and takes the row, so no two workers can get the same job: on SQLite the transaction
    began with BEGIN IMMEDIATE (the writer lock is held before the SELECT inside runs); on PostgreSQL the
    inner SELECT locks the row with FOR UPDATE SKIP LOCKED, so concurrent claimers skip to the next job.
    """
    lease_until = now + timedelta(seconds=lease_seconds)
    next_id = (
        select(Job.id)
        .where(Job.status == JobStatus.QUEUED.value)
        .order_by(Job.priority.desc(), Job.id)
        .limit(1)
        .with_for_update(skip_locked=True)
        .scalar_subquery()
    )
    stmt = (
        update(Job)
        .where(Job.id == next_id, Job.status == JobStatus.QUEUED.value)
        .values(status=JobStatus.RUNNING.value, worker_id=worker_id, lease_expires_at=lease_until)
        .returning(Job.id)
        .execution_options(synchronize_session=False)
    )
    job_id = session.execute(stmt).scalar_one_or_none()
    if job_id is None:
        upsert_worker(session, worker_id=worker_id, now=now, name=name, host=host, pid=pid)
        session.flush()
        return None
    job = session.get(Job, job_id, populate_existing=True)
    assert job is not None
    if job.started_at is None:
        job.started_at = now
    session.add(
        JobEvent(
            job_id=job.id,
            from_status=JobStatus.QUEUED.value,
            to_status=JobStatus.RUNNING.value,
            reason="claimed",
            at=now,
            detail={"worker_id": worker_id, "attempt": job.attempts + 1},
        )
    )
    run = session.get(Run, job.run_id)
    assert run is not None
    run.status = JobStatus.RUNNING.value
    if run.started_at is None:
        run.started_at = now
    run.finished_at = None
    upsert_worker(session, worker_id=worker_id, now=now, name=name, host=host, pid=pid, current_job_id=job.id)
    session.flush()
    return Claim(
        job=job, run=run, resume=latest_checkpoint(session, run.id) or resume_of_new_run(session, run)
    )


def _leased_job(session: Session, *, job_id: int, worker_id: str) -> Job:
    job = job_for_write(session, job_id)
    if job.status not in LEASED or job.worker_id != worker_id:
        holder = f"held by worker {job.worker_id}" if job.worker_id else "held by no worker"
        raise LeaseLost(f"job {job_id} is {job.status} and {holder}; worker {worker_id} lost its lease")
    return job


def heartbeat(
    session: Session,
    *,
    worker_id: str,
    job_id: int,
    now: datetime,
    lease_seconds: float,
    step: int | None = None,
    on_rollback: Sequence[OnRollback] = (),
) -> HeartbeatAnswer:
    """Renew a worker's lease on its job and tell it what is asked of the job; LeaseLost if it is not its.

    A rollback is delivered here; each `on_rollback` hook hears of it in the same transaction.
    """
    job = _leased_job(session, job_id=job_id, worker_id=worker_id)
    job.lease_expires_at = now + timedelta(seconds=lease_seconds)
    upsert_worker(session, worker_id=worker_id, now=now, current_job_id=job.id)
    run = session.get(Run, job.run_id)
    if run is not None and step is not None and (run.last_step is None or step > run.last_step):
        run.last_step = step
    action = job.requested_action or "continue"
    record_next_eval = bool(job.record_next_eval)
    job.record_next_eval = False
    rollback_to = None
    if action == "rollback":
        # A rollback is delivered once: the worker restarts from the checkpoint and the job goes on running.
        rollback_to = rollback_target(session, job.run_id)
        job.requested_action = None
        job.rollbacks += 1
        record_event(
            session,
            job,
            reason="rollback delivered",
            now=now,
            detail={"rollbacks": job.rollbacks, "checkpoint": rollback_to.as_dict() if rollback_to else None},
        )
        for hook in on_rollback:
            hook(session, job.run_id, rollback_to.step if rollback_to else 0)
    session.flush()
    return HeartbeatAnswer(
        action=action,
        lease_expires_at=job.lease_expires_at,
        rollback_to=rollback_to,
        record_next_eval=record_next_eval,
    )


def _finish_run(
    run: Run, *, status: str, now: datetime, error: str | None, summary: dict[str, Any] | None
) -> None:
    run.status = status
    run.finished_at = now
    if error is not None:
        run.error_tail = error_tail(error)
    if summary:
        run.summary = {**(run.summary or {}), **summary}


def asked_reason(session: Session, job: Job, action: str) -> str | None:
    """Why the job was last asked to `action` (stop or cancel), as its job event says; None if it never was."""
    events = session.scalars(
        select(JobEvent).where(JobEvent.job_id == job.id).order_by(JobEvent.id.desc())
    ).all()
    for event in events:
        if (event.detail or {}).get("action") == action:
            return event.reason
    return None


def _ended_early(session: Session, job: Job, run: Run, status: JobStatus, *, fallback: str) -> None:
    """Record in the run's summary why a stopped or cancelled run ended before its end, as text."""
    action = "stop" if status == JobStatus.STOPPED else "cancel"
    reason = asked_reason(session, job, action) or fallback
    extra: dict[str, Any] = {"stop_reason": reason}
    if status == JobStatus.STOPPED:
        extra["stopped_early"] = True
    run.summary = {**(run.summary or {}), **extra}


def complete(
    session: Session,
    *,
    job_id: int,
    worker_id: str,
    status: str,
    now: datetime,
    error: str | None = None,
    summary: dict[str, Any] | None = None,
) -> Job:
    """The worker's final report on a job it holds: succeeded, stopped, failed (with the error) or cancelled.

    The run's summary says, as text, why a stopped or cancelled run ended early (`stop_reason`).
    """
    target = JobStatus(status)
    if target not in TERMINAL:
        raise ConflictError(
            f"complete takes {', '.join(s.value for s in JobStatus if s in TERMINAL)}, not {status}"
        )
    if target == JobStatus.SUCCEEDED and (summary or {}).get("stopped_early") is True:
        # A worker from before `stopped` existed reports a stop as a success marked stopped_early.
        target = JobStatus.STOPPED
    job = _leased_job(session, job_id=job_id, worker_id=worker_id)
    transition(
        session,
        job,
        target,
        reason=f"worker reported {target.value}",
        now=now,
        detail={"worker_id": worker_id},
    )
    job.finished_at = now
    job.lease_expires_at = None
    job.requested_action = None
    if error is not None:
        job.error = error_tail(error)
    run = session.get(Run, job.run_id)
    assert run is not None
    _finish_run(run, status=target.value, now=now, error=error, summary=summary)
    if target in (JobStatus.STOPPED, JobStatus.CANCELLED):
        _ended_early(session, job, run, target, fallback=f"{target.value} on request")
    worker = session.get(Worker, worker_id)
    if worker is not None and worker.current_job_id == job.id:
        worker.current_job_id = None
        worker.last_heartbeat = now
    session.flush()
    return job


def release(session: Session, *, job_id: int, worker_id: str, reason: str, now: datetime) -> Job:
    """Give a held job back to the queue without counting an attempt (graceful worker shutdown)."""
    job = _leased_job(session, job_id=job_id, worker_id=worker_id)
    run = session.get(Run, job.run_id)
    assert run is not None
    if job.requested_action == "cancel":
        # The user asked to cancel; releasing must not resurrect the job.
        transition(session, job, JobStatus.CANCELLED, reason=f"released while cancelling: {reason}", now=now)
        job.finished_at = now
        job.requested_action = None
        _finish_run(run, status=JobStatus.CANCELLED.value, now=now, error=None, summary=None)
        _ended_early(session, job, run, JobStatus.CANCELLED, fallback="cancelled on request")
    else:
        transition(
            session,
            job,
            JobStatus.QUEUED,
            reason=f"released: {reason}",
            now=now,
            detail={"worker_id": worker_id},
        )
        run.status = JobStatus.QUEUED.value
    job.worker_id = None
    job.lease_expires_at = None
    worker = session.get(Worker, worker_id)
    if worker is not None and worker.current_job_id == job.id:
        worker.current_job_id = None
        worker.last_heartbeat = now
    session.flush()
    return job


def reap_expired(session: Session, *, now: datetime) -> list[Job]:
    """Return every job whose lease has expired to the queue (attempts + 1), or fail it after max_attempts.

    Each job is taken in the order every other writer takes it, its run's row before its own (see
    `job_for_write`), and skipped when either is held by another transaction: a heartbeat or a batch of that run
    arriving now is answered first, and the next pass reaps the job if its lease is still expired.
    """
    is_expired = (Job.status.in_([s.value for s in LEASED]), Job.lease_expires_at < now)
    candidates = session.execute(select(Job.id, Job.run_id).where(*is_expired).order_by(Job.id)).all()
    expired: list[Job] = []
    for job_id, run_id in candidates:
        job = _lock_run_then_job(session, job_id, run_id, *is_expired, skip_locked=True)
        if job is None:  # held elsewhere, or no longer expired (a heartbeat renewed it meanwhile)
            continue
        expired.append(job)
        run = session.get(Run, run_id, populate_existing=True)
        assert run is not None
        lost_worker = job.worker_id
        detail = {
            "worker_id": lost_worker,
            "lease_expired_at": job.lease_expires_at.isoformat() if job.lease_expires_at else None,
        }
        job.attempts += 1
        if job.requested_action == "cancel":
            transition(
                session,
                job,
                JobStatus.CANCELLED,
                reason="lease expired while cancelling",
                now=now,
                detail=detail,
            )
            job.finished_at = now
            job.requested_action = None
            _finish_run(run, status=JobStatus.CANCELLED.value, now=now, error=None, summary=None)
            _ended_early(session, job, run, JobStatus.CANCELLED, fallback="cancelled on request")
        elif job.attempts >= job.max_attempts:
            message = (
                f"lease lost {job.attempts} times (max_attempts={job.max_attempts}); "
                f"last worker {lost_worker} stopped heartbeating"
            )
            transition(
                session,
                job,
                JobStatus.FAILED,
                reason="lease expired, attempts exhausted",
                now=now,
                detail=detail,
            )
            job.finished_at = now
            job.error = message
            _finish_run(run, status=JobStatus.FAILED.value, now=now, error=message, summary=None)
        else:
            transition(
                session,
                job,
                JobStatus.QUEUED,
                reason="lease expired",
                now=now,
                detail={**detail, "attempts": job.attempts},
            )
            run.status = JobStatus.QUEUED.value
        job.worker_id = None
        job.lease_expires_at = None
        if lost_worker is not None:
            worker = session.get(Worker, lost_worker)
            if worker is not None and worker.current_job_id == job.id:
                worker.current_job_id = None
    session.flush()
    return list(expired)


def cancel(session: Session, *, job_id: int, now: datetime, reason: str = "cancelled by user") -> Job:
    """Cancel a job cooperatively: a queued one at once, a running one when its worker next heartbeats."""
    job = job_for_write(session, job_id)
    run = session.get(Run, job.run_id)
    assert run is not None
    if job.status == JobStatus.QUEUED:
        transition(session, job, JobStatus.CANCELLED, reason=reason, now=now)
        job.finished_at = now
        _finish_run(
            run, status=JobStatus.CANCELLED.value, now=now, error=None, summary={"stop_reason": reason}
        )
    elif job.status == JobStatus.RUNNING:
        transition(session, job, JobStatus.STOPPING, reason=reason, now=now, detail={"action": "cancel"})
        job.requested_action = "cancel"
        run.status = JobStatus.STOPPING.value
    elif job.status == JobStatus.STOPPING:
        if job.requested_action != "cancel":
            record_event(
                session, job, reason=reason, now=now, detail={"action": "cancel", "was": job.requested_action}
            )
            job.requested_action = "cancel"
    else:
        raise ConflictError(
            f"job {job_id} is already {job.status}; only queued or running jobs can be cancelled"
        )
    session.flush()
    return job


def request_action(
    session: Session,
    *,
    job_id: int,
    action: str,
    now: datetime,
    reason: str,
    detail: dict[str, Any] | None = None,
) -> Job:
    """Ask a running job to stop (keep what it trained) or roll back to its last healthy checkpoint."""
    if action not in ("stop", "rollback"):
        raise ValueError(f"action must be 'stop' or 'rollback' (cancel has its own call), not {action!r}")
    job = job_for_write(session, job_id)
    if job.status not in LEASED:
        raise ConflictError(f"job {job_id} is {job.status}; only a running job can be asked to {action}")
    if job.requested_action == "cancel":
        return job
    if action == "stop":
        if job.status == JobStatus.RUNNING:
            transition(
                session,
                job,
                JobStatus.STOPPING,
                reason=reason,
                now=now,
                detail={**(detail or {}), "action": "stop"},
            )
            run = session.get(Run, job.run_id)
            if run is not None:
                run.status = JobStatus.STOPPING.value
        job.requested_action = "stop"
    else:
        if job.requested_action is None:
            job.requested_action = "rollback"
            record_event(
                session, job, reason=reason, now=now, detail={**(detail or {}), "action": "rollback"}
            )
    session.flush()
    return job


def requeue(session: Session, *, job_id: int, now: datetime, reason: str = "requeued by user") -> Job:
    """Put a failed or cancelled job back in the queue with a fresh attempt budget."""
    job = job_for_write(session, job_id)
    if job.status not in (JobStatus.FAILED, JobStatus.CANCELLED):
        raise ConflictError(f"job {job_id} is {job.status}; only failed or cancelled jobs can be requeued")
    transition(
        session, job, JobStatus.QUEUED, reason=reason, now=now, detail={"previous_attempts": job.attempts}
    )
    job.attempts = 0
    job.finished_at = None
    job.error = None
    job.worker_id = None
    job.lease_expires_at = None
    job.requested_action = None
    run = session.get(Run, job.run_id)
    assert run is not None
    run.status = JobStatus.QUEUED.value
    run.finished_at = None
    run.error_tail = None
    session.flush()
    return job
