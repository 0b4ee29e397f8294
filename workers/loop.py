"""The worker's claim loop: claim a job, supervise its training child, heartbeat, and report how it ended.

Everything the loop touches is passed in (the REST client, the executor that starts children, the clock and
the sleep), so a test drives a whole job's life without a network, a process or a real second going by.

How a job ends, and what the worker tells the server:

| the child …                                   | report                                        |
| --------------------------------------------- | --------------------------------------------- |
| finished training                             | complete `succeeded` with the summary         |
| obeyed a `stop` (collapse policy, or asked)   | complete `stopped`, what it trained is kept   |
| obeyed a `cancel`                             | complete `cancelled`                          |
| obeyed a `rollback`                           | none yet: a new child resumes from the checkpoint the heartbeat named |
| obeyed a `release` (this worker shuts down)   | release: back to the queue, no attempt counted |
| raised, or exited non-zero                    | complete `failed` with the error it reported (its stderr's end if it reported none) |
| was killed by a signal we did not send        | complete `failed` naming the signal           |
| was lost by its executor (Ray node or process gone) | nothing: the lease expires, the job is requeued and resumed |
| anything, after the server said 409           | nothing: the job is someone else's now        |
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import time
import uuid
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from types import FrameType
from typing import Any, Literal, Protocol

from pydantic import ValidationError

from canary.errors import LeaseLost, ServerError, ServerUnavailable
from rl.sink import StopReason
from workers.claimed import ClaimedJob, Resume
from workers.control import ControlFiles

log = logging.getLogger("canary.worker")

ERROR_MAX_CHARS = 4000
# Asked-for actions the heartbeat can answer with; anything else is treated as "continue".
_HEARTBEAT_ACTIONS: tuple[StopReason, ...] = ("cancel", "stop", "rollback")


class WorkerClient(Protocol):
    """The four REST calls a worker makes (canary.client.CanaryClient has them)."""

    def claim(
        self, worker_id: str, name: str | None = None, lease_seconds: float | None = None
    ) -> dict[str, Any] | None: ...

    def heartbeat(
        self, worker_id: str, job_id: int, step: int | None = None, lease_seconds: float | None = None
    ) -> dict[str, Any]: ...

    def complete_job(
        self,
        job_id: int,
        worker_id: str,
        status: str,
        error: str | None = None,
        summary: Mapping[str, Any] | None = None,
    ) -> dict[str, Any]: ...

    def release_job(self, job_id: int, worker_id: str, reason: str) -> dict[str, Any]: ...


@dataclass(frozen=True)
class ChildExit:
    """What is known about a training child once it has exited."""

    returncode: int
    result: dict[str, Any] | None  # what the child wrote on a clean exit: {outcome, step, summary}
    stderr_tail: str
    # The executor lost the child without us killing it (a Ray node or worker process died): nobody can
    # say how training ended, so the job is left to its lease, which requeues it to resume from a checkpoint.
    lost: bool = False


class Execution(Protocol):
    """One running training child, as the executor that started it exposes it."""

    def poll(self) -> int | None:
        """The exit code once the child has exited, else None (never blocks)."""

    def request_stop(self, reason: StopReason) -> None:
        """Ask the child to checkpoint and exit for `reason`."""

    def kill(self) -> None:
        """End the child (and anything it started) at once."""

    def last_step(self) -> int | None:
        """The last env step the child reported, for the heartbeat."""

    def collect(self) -> ChildExit:
        """After poll() returned a code: the exit code, the child's result and its stderr tail."""


class Executor(Protocol):
    """Starts one training child per job."""

    def start(self, job: ClaimedJob) -> Execution: ...


@dataclass(frozen=True)
class Report:
    """What the worker tells the server about a finished child."""

    kind: Literal["complete", "release", "none"]
    status: Literal["succeeded", "stopped", "failed", "cancelled"] | None = None
    error: str | None = None
    summary: dict[str, Any] = field(default_factory=dict)
    reason: str | None = None


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return f"signal {number}"


def _error_text(message: str, tail: str) -> str:
    text = f"{message}\n{tail}" if tail else message
    return text if len(text) <= ERROR_MAX_CHARS else "…" + text[-(ERROR_MAX_CHARS - 1) :]


def _reported_failure(result: Mapping[str, Any] | None) -> str | None:
    """The error a failed child wrote in its result (`{"outcome": "failed", "error": …}`), if it wrote one."""
    if not result or result.get("outcome") != "failed":
        return None
    error = result.get("error")
    return (error.strip() or None) if isinstance(error, str) else None


def decide_report(exit: ChildExit, *, requested: StopReason | None, lease_lost: bool, killed: bool) -> Report:
    """Map how a child ended (and what we had asked of it) to the one report the server gets."""
    if lease_lost:
        return Report("none", reason="lease lost: the server gave the job to another worker")
    if exit.lost and not killed:
        return Report(
            "none",
            reason=f"training was lost ({exit.stderr_tail or 'its process or node died'}); "
            "the lease will expire and requeue it",
        )
    result = exit.result
    if exit.returncode == 0 and result is not None:
        outcome = result.get("outcome")
        summary = dict(result.get("summary") or {})
        if outcome == "finished":
            return Report("complete", status="succeeded", summary=summary)
        if outcome == "stop":
            summary["stopped_early"] = True
            return Report("complete", status="stopped", summary=summary)
        if outcome == "cancel":
            return Report("complete", status="cancelled", summary=summary)
        if outcome in ("rollback", "release"):
            # A rollback only reaches here when the worker is shutting down; the next worker picks it up.
            return Report("release", reason="worker shutting down")
        return Report(
            "complete", status="failed", error=f"training process reported an unknown outcome {outcome!r}"
        )
    if killed and requested is not None:
        # We asked, waited the grace period, then killed it: honour what was asked, minus the final checkpoint.
        if requested in ("release", "rollback"):
            return Report("release", reason="worker shutting down (training did not stop in time)")
        if requested == "cancel":
            return Report("complete", status="cancelled", summary={"killed_after_grace": True})
        return Report(
            "complete", status="stopped", summary={"stopped_early": True, "killed_after_grace": True}
        )
    failure = _reported_failure(result)
    if exit.returncode > 0 and failure is not None:
        # The child said why it failed: that, not whatever a library printed on stderr before it.
        return Report("complete", status="failed", error=_error_text(failure, ""))
    if exit.returncode < 0:
        name = _signal_name(-exit.returncode)
        hint = " (often the kernel's out-of-memory killer)" if -exit.returncode == signal.SIGKILL else ""
        return Report(
            "complete",
            status="failed",
            error=_error_text(f"training process was killed by {name}{hint}", exit.stderr_tail),
        )
    if exit.returncode == 0:
        return Report(
            "complete",
            status="failed",
            error=_error_text("training process exited without reporting a result", exit.stderr_tail),
        )
    # A non-zero exit: the child printed the reason (a traceback, or one line for a config/env error).
    tail = exit.stderr_tail or f"training process exited with code {exit.returncode}"
    return Report("complete", status="failed", error=_error_text(tail, ""))


@dataclass
class _Attempt:
    """One child's life within a job: what was asked of it and how it ended."""

    requested: StopReason | None = None
    lease_lost: bool = False
    killed: bool = False
    rollback_to: Resume | None = None
    exit: ChildExit = field(default_factory=lambda: ChildExit(returncode=0, result=None, stderr_tail=""))

    @property
    def rollback_ready(self) -> bool:
        """The child stopped for a rollback (cleanly, or killed after the grace period)."""
        if self.requested != "rollback" or self.lease_lost:
            return False
        clean = self.exit.returncode == 0 and (self.exit.result or {}).get("outcome") == "rollback"
        return clean or self.killed


def _request_recording(job_id: int, execution: Execution) -> None:
    """Pass the server's after-alert recording request to the child through its control files."""
    files = getattr(execution, "files", None)
    if isinstance(files, ControlFiles):
        log.info("job %d: server asks to record the next evaluation", job_id)
        files.request_recording("after-alert")


def heartbeat_interval_for(job: ClaimedJob, default: float, *, now: datetime | None = None) -> float:
    """How often to heartbeat a job: the default, or faster so that three beats fit in its lease."""
    interval = default
    if job.heartbeat_seconds is not None and job.heartbeat_seconds > 0:
        interval = min(interval, job.heartbeat_seconds)
    if job.lease_expires_at is not None:
        end = job.lease_expires_at
        if end.tzinfo is None:
            end = end.replace(tzinfo=UTC)
        lease = (end - (now or datetime.now(UTC))).total_seconds()
        # A lease read off a skewed clock can be nonsense; only trust a plausible one.
        if 0 < lease < 86_400:
            interval = min(interval, max(lease / 3, 0.2))
    return interval


def _rollback_target(answer: Mapping[str, Any], job_id: int) -> Resume | None:
    """The checkpoint a heartbeat's rollback names (None: back to the start, as when none was healthy)."""
    target = answer.get("rollback_to") or answer.get("resume")
    if not isinstance(target, Mapping):
        return None
    try:
        return Resume.model_validate(dict(target))
    except ValidationError as exc:
        log.warning("job %d: the rollback names no usable checkpoint (%s); starting over", job_id, exc)
        return None


def default_worker_id() -> str:
    """A worker id unique across machines and restarts: host, pid and a random suffix."""
    return f"{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:6]}"


class Worker:
    """Claims jobs one at a time and supervises each in a child process until it ends."""

    def __init__(
        self,
        client: WorkerClient,
        executor: Executor,
        *,
        worker_id: str | None = None,
        name: str | None = None,
        burst: bool = False,
        max_jobs: int | None = None,
        poll_interval: float = 1.0,
        heartbeat_interval: float = 5.0,
        tick: float = 0.2,
        stop_grace: float = 120.0,
        report_retry_seconds: float = 60.0,
        lease_seconds: float | None = None,
        artifact_root: str | Path | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if max_jobs is not None and max_jobs < 1:
            raise ValueError(f"max_jobs must be at least 1, got {max_jobs}")
        for label, value in (
            ("poll_interval", poll_interval),
            ("heartbeat_interval", heartbeat_interval),
            ("tick", tick),
        ):
            if value <= 0:
                raise ValueError(f"{label} must be positive, got {value}")
        self.client = client
        self.executor = executor
        self.worker_id = worker_id or default_worker_id()
        self.name = name
        self.burst = burst
        self.max_jobs = max_jobs
        self.poll_interval = poll_interval
        self.heartbeat_interval = heartbeat_interval
        self.tick = tick
        self.stop_grace = stop_grace
        self.report_retry_seconds = report_retry_seconds
        self.lease_seconds = lease_seconds
        self.artifact_root = artifact_root
        self.clock = clock
        self.sleep = sleep
        self.jobs_done = 0
        self.reports: list[tuple[int, Report]] = []  # (job id, report) in order; what tests and logs look at
        self._shutdown = False
        self._force = False

    # -- shutdown -------------------------------------------------------------------------------------

    def request_shutdown(self) -> None:
        """Stop after the current job: its child checkpoints, the job is released, the loop returns."""
        if self._shutdown:
            # A second request (Ctrl-C twice): do not wait for the child's final checkpoint.
            self._force = True
        self._shutdown = True

    def install_signal_handlers(self) -> Callable[[], None]:
        """Route SIGTERM and SIGINT to request_shutdown; returns a function that restores the old handlers."""

        def handler(signum: int, frame: FrameType | None) -> None:
            log.info(
                "received %s: %s", _signal_name(signum), "stopping now" if self._shutdown else "finishing up"
            )
            self.request_shutdown()

        previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGINT)}

        def restore() -> None:
            for sig, old in previous.items():
                signal.signal(sig, old)

        return restore

    # -- the loop -------------------------------------------------------------------------------------

    def run(self) -> int:
        """Claim and supervise jobs until shut down, the queue is empty (burst) or max_jobs is reached."""
        log.info("worker %s started%s", self.worker_id, " (burst)" if self.burst else "")
        outage_since: float | None = None
        backoff = self.poll_interval
        while not self._shutdown:
            if self.max_jobs is not None and self.jobs_done >= self.max_jobs:
                log.info("done %d job(s), the most asked for; exiting", self.jobs_done)
                break
            try:
                answer = self.client.claim(self.worker_id, name=self.name, lease_seconds=self.lease_seconds)
            except ServerUnavailable as exc:
                if outage_since is None:
                    outage_since = self.clock()
                    log.warning("cannot claim (%s); retrying", exc)
                self.sleep(backoff)
                backoff = min(backoff * 2, 30.0)
                continue
            if outage_since is not None:
                log.info("server reachable again after %.0f s", self.clock() - outage_since)
                outage_since, backoff = None, self.poll_interval
            if answer is None:
                if self.burst:
                    log.info("queue is empty; exiting (burst)")
                    break
                self.sleep(self.poll_interval)
                continue
            self.run_job(ClaimedJob.from_claim(answer))
            self.jobs_done += 1
        return 0

    def run_job(self, job: ClaimedJob) -> Report:
        """Supervise one claimed job from start to report."""
        job = job.under_artifact_root(self.artifact_root)
        job_id = job.id
        log.info(
            "job %d (run %s, attempt %s) claimed%s",
            job_id,
            job.run_id,
            job.attempt,
            f", resuming from step {job.resume.step}" if job.resume else "",
        )
        interval = heartbeat_interval_for(job, self.heartbeat_interval)
        current = job
        rollbacks = 0
        while True:
            attempt = self._supervise(job_id, current, interval)
            if attempt.rollback_ready and not self._shutdown:
                # The server delivered a rollback: same job, same lease, a new child from the healthy checkpoint.
                rollbacks += 1
                target = attempt.rollback_to
                log.info(
                    "job %d: rolling back to %s",
                    job_id,
                    f"the checkpoint at step {target.step}"
                    if target
                    else "the start (no healthy checkpoint)",
                )
                current = job.rolled_back_to(target, rollbacks=rollbacks)
                continue
            report = decide_report(
                attempt.exit,
                requested=attempt.requested,
                lease_lost=attempt.lease_lost,
                killed=attempt.killed,
            )
            self._send(job_id, report)
            self.reports.append((job_id, report))
            return report

    def _supervise(self, job_id: int, job: ClaimedJob, interval: float) -> _Attempt:
        """Run one child for the job until it exits, heartbeating and passing on what the server asks."""
        execution = self.executor.start(job)
        attempt = _Attempt()
        kill_at: float | None = None
        next_beat = self.clock() + interval
        try:
            while execution.poll() is None:
                now = self.clock()
                if self._shutdown and attempt.requested != "release" and not attempt.lease_lost:
                    attempt.requested, kill_at = "release", now + self.stop_grace
                    execution.request_stop("release")
                if not attempt.killed and (self._force or (kill_at is not None and now >= kill_at)):
                    log.warning("job %d: training did not stop in time; killing it", job_id)
                    execution.kill()
                    attempt.killed = True
                if now >= next_beat and not attempt.lease_lost:
                    next_beat = now + interval
                    answer = self._heartbeat(job_id, execution)
                    action = answer.get("action")
                    if answer.get("record_next_eval"):
                        _request_recording(job_id, execution)
                    if action == "lease_lost":
                        attempt.lease_lost = True
                        execution.kill()
                        attempt.killed = True
                    elif (
                        action in _HEARTBEAT_ACTIONS
                        and attempt.requested in (None, "stop")
                        and action != attempt.requested
                    ):
                        # A cancel overrides an earlier stop; a release (shutdown) is never overridden.
                        log.info("job %d: server asks to %s", job_id, action)
                        attempt.requested = action
                        if action == "rollback":
                            attempt.rollback_to = _rollback_target(answer, job_id)
                        kill_at = now + self.stop_grace
                        execution.request_stop(action)
                self.sleep(self.tick)
        except BaseException:
            # The worker itself is failing; never leave its training child behind.
            execution.kill()
            raise
        attempt.exit = execution.collect()
        return attempt

    def _heartbeat(self, job_id: int, execution: Execution) -> dict[str, Any]:
        """Renew the lease; returns the server's answer, with action "lease_lost" when the job is not ours."""
        try:
            # renewed for the length this worker asked for at claim (None: the server's)
            answer = self.client.heartbeat(
                self.worker_id, job_id, step=execution.last_step(), lease_seconds=self.lease_seconds
            )
        except LeaseLost:
            log.warning(
                "job %d: lease lost (the server gave it to another worker); stopping its training", job_id
            )
            return {"action": "lease_lost"}
        except ServerUnavailable as exc:
            # Keep training: the lease may outlive the outage, and a 409 later tells us if it did not.
            log.warning("job %d: heartbeat failed (%s); training goes on", job_id, exc)
            return {"action": "continue"}
        except ServerError as exc:
            if exc.status == 404:
                log.warning("job %d: the server no longer knows this job; stopping its training", job_id)
                return {"action": "lease_lost"}
            raise
        return answer if isinstance(answer, dict) else {"action": "continue"}

    def _send(self, job_id: int, report: Report) -> None:
        """Deliver a report, retrying while the server is unreachable (its lease decides who wins)."""
        if report.kind == "none":
            log.info("job %d: %s; not reporting", job_id, report.reason)
            return
        deadline = self.clock() + self.report_retry_seconds
        delay = 0.5
        while True:
            try:
                if report.kind == "complete":
                    assert report.status is not None
                    self.client.complete_job(
                        job_id,
                        self.worker_id,
                        report.status,
                        error=report.error,
                        summary=report.summary or None,
                    )
                    log.info(
                        "job %d: %s",
                        job_id,
                        report.status + (f": {report.error.splitlines()[0]}" if report.error else ""),
                    )
                else:
                    self.client.release_job(job_id, self.worker_id, report.reason or "released")
                    log.info("job %d: released (%s)", job_id, report.reason)
                return
            except LeaseLost:
                log.warning("job %d: lease lost before the report; the server has requeued it", job_id)
                return
            except ServerUnavailable as exc:
                if self.clock() >= deadline:
                    log.error(
                        "job %d: could not report %s (%s); its lease will expire and requeue it",
                        job_id,
                        report.kind,
                        exc,
                    )
                    return
                self.sleep(delay)
                delay = min(delay * 2, 10.0)
            except ServerError as exc:
                log.error("job %d: the server refused the report: %s", job_id, exc)
                return
