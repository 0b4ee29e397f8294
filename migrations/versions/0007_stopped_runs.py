"""stopped runs: a job run stopped early (on request or by a collapse policy) is `stopped`, not `succeeded`

Before this revision a worker reported a stop as success and marked the run's summary `stopped_early: true`.
Those runs and their jobs are moved to `stopped`; each job gets a job_events row saying so (the table is
append-only, so the earlier `stopping -> succeeded` row stays). Summaries are left exactly as they were, so
the downgrade (every stopped run back to `succeeded`, with its own event) loses nothing either.

Revision ID: 0007_stopped_runs
Revises: 0006_run_notes
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from datetime import UTC, datetime
from typing import Any

import sqlalchemy as sa
from alembic import op

revision: str = "0007_stopped_runs"
down_revision: str | None = "0006_run_notes"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

CHUNK = 500  # ids per IN (...), well under SQLite's bound-parameter limit

runs = sa.table(
    "runs",
    sa.column("id", sa.Integer),
    sa.column("status", sa.String),
    sa.column("source", sa.String),
    sa.column("summary", sa.JSON),
)
jobs = sa.table(
    "jobs", sa.column("id", sa.Integer), sa.column("run_id", sa.Integer), sa.column("status", sa.String)
)
job_events = sa.table(
    "job_events",
    sa.column("job_id", sa.Integer),
    sa.column("from_status", sa.String),
    sa.column("to_status", sa.String),
    sa.column("reason", sa.String),
    sa.column("at", sa.DateTime),
    sa.column("detail", sa.JSON),
)


def _stopped_early(summary: Any) -> bool:
    if isinstance(summary, str):  # a driver that hands JSON back as text
        try:
            summary = json.loads(summary)
        except ValueError:
            return False
    return isinstance(summary, dict) and summary.get("stopped_early") is True


def _move(source: str, target: str, reason: str, *, marked_jobs_only: bool) -> None:
    """Move runs (and their jobs) from `source` to `target`: every one, or job runs marked stopped_early."""
    bind = op.get_bind()
    where = [runs.c.status == source] + ([runs.c.source == "job"] if marked_jobs_only else [])
    rows = bind.execute(sa.select(runs.c.id, runs.c.summary).where(*where)).all()
    run_ids = [run_id for run_id, summary in rows if not marked_jobs_only or _stopped_early(summary)]
    now = datetime.now(UTC).replace(tzinfo=None)  # timestamps are stored as naive UTC
    for start in range(0, len(run_ids), CHUNK):
        chunk = run_ids[start : start + CHUNK]
        job_ids = list(
            bind.execute(
                sa.select(jobs.c.id).where(jobs.c.run_id.in_(chunk), jobs.c.status == source)
            ).scalars()
        )
        bind.execute(sa.update(runs).where(runs.c.id.in_(chunk)).values(status=target))
        if not job_ids:
            continue
        bind.execute(sa.update(jobs).where(jobs.c.id.in_(job_ids)).values(status=target))
        bind.execute(
            sa.insert(job_events),
            [
                {
                    "job_id": job_id,
                    "from_status": source,
                    "to_status": target,
                    "reason": reason,
                    "at": now,
                    "detail": {"migration": revision},
                }
                for job_id in job_ids
            ],
        )


def upgrade() -> None:
    _move(
        "succeeded",
        "stopped",
        "recorded as stopped: it stopped early (summary stopped_early)",
        marked_jobs_only=True,
    )


def downgrade() -> None:
    # Every stopped run, a script's included: the older schema knows no such status.
    _move(
        "stopped",
        "succeeded",
        "recorded as succeeded again: this version has no stopped state",
        marked_jobs_only=False,
    )
