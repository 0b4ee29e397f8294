"""Metric retention: old finished runs' raw points thinned to what their rollups record, by policy or on request.

A store that keeps every point of every run grows without bound. With a policy (`retention_days`), the
server's retention loop (`RetentionLoop`, every `retention_interval_s`) thins the runs finished longer ago
than that; `POST /api/retention` runs one pass now, with the policy or an age given in the request.

What thinning keeps and what reads see afterwards is in server/metrics/thinning.py: per finest rollup chunk
(8 to 16 points) the smallest, the largest and the last point, and every rollup, summary and series
unchanged. Only runs in a final status are thinned (succeeded, stopped; failed and cancelled too unless the
run is a queued job's, which may be retried and resume logging into it): a running run, or one that may
run again, is never touched. Series too short to have rollups are left whole. Each series is thinned in its
own write transactions of a window of points each, so the pass never holds the write lock for long; a run is
marked done after its last series, and a pass that stopped midway picks the run up again next time
(thinning is idempotent).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timedelta

from sqlalchemy import and_, or_, select, update
from sqlalchemy.orm import Session

from server.db import Database
from server.errors import InvalidInputError
from server.job_states import JobStatus
from server.metrics.thinning import thin_window
from server.models import MetricKey, Run, utcnow
from server.periodic import Periodic

log = logging.getLogger("canary.retention")

# Final whatever made the run; failed and cancelled are final only for runs no job can retry.
FINAL = (JobStatus.SUCCEEDED.value, JobStatus.STOPPED.value)
FINAL_UNLESS_JOB = (JobStatus.FAILED.value, JobStatus.CANCELLED.value)
# Runs looked up per query of a pass; a pass goes on until none is left.
RUNS_PER_PASS_QUERY = 100
# The oldest age a pass can be asked for (a century): the cutoff date must stay a date the database can hold.
MAX_DAYS = 36_525


@dataclass
class RetentionReport:
    """What one pass did."""

    older_than_days: float
    runs: int = 0
    series: int = 0
    points_before: int = 0
    points_after: int = 0

    def as_dict(self) -> dict[str, float | int]:
        """The JSON answer of POST /api/retention."""
        return {
            "older_than_days": self.older_than_days,
            "runs": self.runs,
            "series": self.series,
            "points_before": self.points_before,
            "points_after": self.points_after,
        }


def check_age(days: float | None, *, policy: float | None) -> float:
    """The age a pass thins at: the one asked for, else the policy's; InvalidInputError when neither is valid."""
    chosen = policy if days is None else days
    if chosen is None:
        raise InvalidInputError(
            "no retention policy is set (CANARY_RETENTION_DAYS): give older_than_days",
            loc=("body", "older_than_days"),
        )
    if not 0 <= chosen <= MAX_DAYS:
        raise InvalidInputError(
            f"older_than_days must be a number of days from 0 to {MAX_DAYS}, got {chosen}",
            loc=("body", "older_than_days"),
        )
    return float(chosen)


def due_runs(db: Database, *, cutoff: datetime, limit: int) -> list[int]:
    """Ids of runs finished before `cutoff`, in a final status, not yet thinned; oldest first."""
    with db.read() as session:
        final = or_(
            Run.status.in_(FINAL),
            and_(Run.status.in_(FINAL_UNLESS_JOB), Run.source != "job"),
        )
        query = (
            select(Run.id)
            .where(
                final,
                Run.finished_at.is_not(None),
                Run.finished_at < cutoff,
                Run.metrics_thinned_at.is_(None),
            )
            .order_by(Run.finished_at, Run.id)
            .limit(limit)
        )
        return list(session.scalars(query))


def thin_run(db: Database, run_id: int, *, now: Callable[[], datetime] = utcnow) -> tuple[int, int, int]:
    """Thin every series of one run that has rollups; returns (series, points before, points after).

    One write transaction per window of a series (a few tens of thousands of points), each checking again
    that the run is still final, so a run retried meanwhile is left alone and no write waits long.
    """
    with db.read() as session:
        series = session.execute(
            select(MetricKey.id, MetricKey.chunk_shift, MetricKey.first_step).where(
                MetricKey.run_id == run_id,
                MetricKey.chunk_shift.is_not(None),
                MetricKey.first_step.is_not(None),
            )
        ).all()
    done = before = after = 0
    for key_id, shift, first in series:
        assert shift is not None
        assert first is not None
        start: int | None = first
        while start is not None:
            with db.write() as session:
                if not _still_final(session, run_id):
                    return done, before, after
                # Marked before its first window: from then on its reads go through the rollups alone.
                session.execute(update(MetricKey).where(MetricKey.id == key_id).values(thinned=True))
                window = thin_window(session.connection(), key_id, shift, first, start)
            before += window.before
            after += window.after
            start = window.next_start
        done += 1
    with db.write() as session:
        if _still_final(session, run_id):
            session.execute(update(Run).where(Run.id == run_id).values(metrics_thinned_at=now()))
    return done, before, after


def _still_final(session: Session, run_id: int) -> bool:
    """Whether the run is still in a status that thinning may touch."""
    # The row lock makes two server processes (PostgreSQL) thin one run's windows one after the other.
    row = session.execute(
        select(Run.status, Run.source).where(Run.id == run_id).with_for_update()
    ).one_or_none()
    if row is None:
        return False
    status, source = row
    return status in FINAL or (status in FINAL_UNLESS_JOB and source != "job")


def run_pass(
    db: Database, *, older_than_days: float, now: Callable[[], datetime] = utcnow
) -> RetentionReport:
    """Thin every run due at this age; returns what was done.

    A run thinned (or found no longer final) drops out of `due_runs`, so each query finds new ones; one
    seen twice means something else keeps it due, and the pass stops there rather than loop.
    """
    report = RetentionReport(older_than_days=older_than_days)
    cutoff = now() - timedelta(days=older_than_days)
    seen: set[int] = set()
    while due := due_runs(db, cutoff=cutoff, limit=RUNS_PER_PASS_QUERY):
        if seen.intersection(due):
            log.warning("retention: runs %s stay due after thinning; pass stopped", sorted(seen & set(due)))
            break
        for run_id in due:
            seen.add(run_id)
            series, before, after = thin_run(db, run_id, now=now)
            report.runs += 1
            report.series += series
            report.points_before += before
            report.points_after += after
    return report


class RetentionLoop:
    """The retention pass every `interval_s` seconds on a background thread, while a policy is set."""

    def __init__(self, db: Database, *, days: float, interval_s: float) -> None:
        self.db = db
        self.days = days
        self._periodic = Periodic(
            "canary-retention", interval_s, self._pass, log=log, what="retention pass", join_s=30.0
        )

    def start(self) -> None:
        self._periodic.start()

    def stop(self) -> None:
        self._periodic.stop()

    def run_once(self) -> RetentionReport:
        """One pass now."""
        return run_pass(self.db, older_than_days=self.days)

    def _pass(self) -> None:
        report = self.run_once()
        if report.runs:
            log.info("retention thinned %s", report.as_dict())
