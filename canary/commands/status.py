"""`canary status`: the queue by state and the workers with their last heartbeat."""

from __future__ import annotations

import argparse
from collections import Counter
from datetime import UTC, datetime
from typing import Any

from canary.commands.runs import format_table, print_json
from canary.commands.token import connect

JOB_STATES = ("queued", "running", "stopping", "succeeded", "stopped", "failed", "cancelled")


def ago(timestamp: Any, *, now: datetime | None = None) -> str:
    """'12 s ago' for an ISO timestamp from the API ('-' when missing or unreadable)."""
    if not isinstance(timestamp, str):
        return "-"
    try:
        then = datetime.fromisoformat(timestamp.replace("Z", "+00:00"))
    except ValueError:
        return timestamp
    if then.tzinfo is None:
        then = then.replace(tzinfo=UTC)
    seconds = max(0, int(((now or datetime.now(UTC)) - then).total_seconds()))
    if seconds < 120:
        return f"{seconds} s ago"
    if seconds < 7200:
        return f"{seconds // 60} min ago"
    return f"{seconds // 3600} h ago"


def attempt_text(job: dict[str, Any]) -> str:
    """'1 of 3': the attempt a job is on, from 1 as the worker logs it (older servers send only `attempts`)."""
    attempt = job.get("attempt")
    if not isinstance(attempt, int):
        attempt = int(job.get("attempts") or 0) + 1
    return f"{attempt} of {job.get('max_attempts', '?')}"


def run(args: argparse.Namespace) -> int:
    with connect(args, need_token=False) as client:
        jobs = client.list_jobs()
        workers = client.list_workers()
    counts = Counter(str(job.get("status")) for job in jobs)
    if args.json:
        print_json(
            {
                "jobs": {state: counts.get(state, 0) for state in sorted(set(JOB_STATES) | set(counts))},
                "workers": workers,
            }
        )
        return 0
    states = [s for s in JOB_STATES if counts.get(s)] + sorted(set(counts) - set(JOB_STATES))
    print("jobs: " + (", ".join(f"{counts[s]} {s}" for s in states) if states else "none"))
    active = [
        {**job, "attempt": attempt_text(job)} for job in jobs if job.get("status") in ("running", "stopping")
    ]
    if active:
        print()
        print(
            format_table(
                active,
                [
                    ("job", "id"),
                    ("run", "run_id"),
                    ("status", "status"),
                    ("attempt", "attempt"),
                    ("worker", "worker_id"),
                ],
            )
        )
    print()
    if not workers:
        print("workers: none has been seen (start one with `canary worker`)")
        return 0
    rows = [
        {**w, "name": w.get("name") or w.get("id"), "heartbeat": ago(w.get("last_heartbeat"))}
        for w in workers
    ]
    print(
        format_table(
            rows,
            [("worker", "name"), ("id", "id"), ("job", "current_job_id"), ("last heartbeat", "heartbeat")],
        )
    )
    return 0
