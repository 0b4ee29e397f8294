"""What workers ask of the server: claim, heartbeat, complete, release, and the workers list."""

from __future__ import annotations

from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from server import queue
from server.models import Worker
from server.sweeps.driver import trial_heartbeat_seconds


def run_artifact_dir(artifact_root: Path, run_id: int) -> Path:
    """Where a run's checkpoints and other artifacts go."""
    return artifact_root / "runs" / str(run_id)


def claim(
    session: Session,
    *,
    worker_id: str,
    now: datetime,
    lease_seconds: float,
    heartbeat_seconds: float,
    artifact_root: Path,
    name: str | None = None,
    host: str | None = None,
    pid: int | None = None,
) -> dict[str, Any] | None:
    """Take the next job for a worker, with its config, resume point and artifact dir; None when none waits."""
    claimed = queue.claim(
        session, worker_id=worker_id, now=now, lease_seconds=lease_seconds, name=name, host=host, pid=pid
    )
    if claimed is None:
        return None
    artifact_dir = run_artifact_dir(artifact_root, claimed.run.id)
    artifact_dir.mkdir(parents=True, exist_ok=True)
    return {
        "id": claimed.job.id,
        "run_id": claimed.run.id,
        "attempt": claimed.job.attempts + 1,
        "config": claimed.run.config,
        "lease_expires_at": claimed.job.lease_expires_at,
        "heartbeat_seconds": trial_heartbeat_seconds(
            session, run_id=claimed.run.id, default=heartbeat_seconds
        ),
        "resume": claimed.resume.as_dict() if claimed.resume else None,
        "artifact_dir": str(artifact_dir.resolve()),
    }


def list_workers(session: Session, *, now: datetime, lease_seconds: float) -> list[dict[str, Any]]:
    """Every worker the server has heard from, most recently seen first; alive = seen within a lease."""
    workers = session.scalars(select(Worker).order_by(Worker.last_heartbeat.desc())).all()
    horizon = now - timedelta(seconds=lease_seconds)
    return [
        {**{c.key: getattr(w, c.key) for c in Worker.__table__.columns}, "alive": w.last_heartbeat >= horizon}
        for w in workers
    ]
