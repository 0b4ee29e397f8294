"""The job's states and the only transitions allowed between them: the state machine the queue enforces.

At the bottom of the server beside server.errors, so the models, the services and the collapse policies
name statuses without importing the queue. `server.queue` moves jobs along these transitions (raising
IllegalTransition for any other) and records each one in the append-only job_events table.

    queued   -> running      claimed by a worker (lease starts)
    queued   -> cancelled    cancelled before any worker took it
    running  -> succeeded    the worker reports that training ran to the end
    running  -> stopped      a stop asked before the job was released and claimed again, obeyed on this claim
    running  -> failed       the trainer raised (error tail stored), or the lease expired max_attempts times
    running  -> cancelled    the worker reports it stopped on a cancel
    running  -> queued       the lease expired (attempts + 1), or the worker released it (graceful shutdown)
    running  -> stopping     a cancel or stop was asked; the worker learns it on its next heartbeat
    stopping -> stopped      stopped early on request (a user's stop, a collapse policy's): what was trained is kept
    stopping -> succeeded    training reached its end before the stop was obeyed
    stopping -> cancelled    cancelled on request, what was logged is kept
    stopping -> failed       the trainer raised while stopping
    stopping -> queued       released while a stop (not a cancel) was pending: the next worker stops it
    failed   -> queued       requeued by a user (a fresh attempt budget)
    cancelled -> queued      requeued by a user

succeeded and stopped are final: a stopped run is a result (shorter than asked), not an error to retry.

A run's status is its job's, with one more that only runs have: `crashed`, a run logged from a script (the
SDK, no job, no lease) that went silent; it is never stored, only shown (server.services.runs.shown_status,
whose RUN_STATUSES are these and it), and the run is running again with its next batch. A script finishes
its own run with one of RUN_FINISH_STATUSES.
"""

from __future__ import annotations

from enum import StrEnum

from server.errors import ConflictError


class JobStatus(StrEnum):
    """Where a job is in its life; see the module docstring for the allowed transitions."""

    QUEUED = "queued"
    RUNNING = "running"
    STOPPING = "stopping"
    SUCCEEDED = "succeeded"
    STOPPED = "stopped"
    FAILED = "failed"
    CANCELLED = "cancelled"


TRANSITIONS: dict[JobStatus, frozenset[JobStatus]] = {
    JobStatus.QUEUED: frozenset({JobStatus.RUNNING, JobStatus.CANCELLED}),
    JobStatus.RUNNING: frozenset(
        {
            JobStatus.SUCCEEDED,
            JobStatus.STOPPED,
            JobStatus.FAILED,
            JobStatus.CANCELLED,
            JobStatus.QUEUED,
            JobStatus.STOPPING,
        }
    ),
    JobStatus.STOPPING: frozenset(
        {JobStatus.STOPPED, JobStatus.SUCCEEDED, JobStatus.CANCELLED, JobStatus.FAILED, JobStatus.QUEUED}
    ),
    JobStatus.SUCCEEDED: frozenset(),
    JobStatus.STOPPED: frozenset(),
    JobStatus.FAILED: frozenset({JobStatus.QUEUED}),
    JobStatus.CANCELLED: frozenset({JobStatus.QUEUED}),
}
TERMINAL = frozenset({JobStatus.SUCCEEDED, JobStatus.STOPPED, JobStatus.FAILED, JobStatus.CANCELLED})
LEASED = frozenset({JobStatus.RUNNING, JobStatus.STOPPING})
# What a script may finish its run with (POST /api/runs/{id}/finish): the ends of the job state machine.
RUN_FINISH_STATUSES: tuple[str, ...] = tuple(s.value for s in JobStatus if s in TERMINAL)


class IllegalTransition(ConflictError):
    """A status change the state machine does not allow."""

    def __init__(self, job_id: int, current: str, target: str) -> None:
        super().__init__(f"job {job_id}: cannot go from {current} to {target}")
        self.job_id = job_id
        self.current = current
        self.target = target


def can_transition(current: str, target: str) -> bool:
    """Whether the state machine allows current -> target."""
    return JobStatus(target) in TRANSITIONS[JobStatus(current)]
