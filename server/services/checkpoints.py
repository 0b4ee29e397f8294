"""Checkpoints: registration, listing, and retention (keep the last N, the best, and the last healthy one)."""

from __future__ import annotations

import logging
import math
import shutil
from datetime import datetime
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.models import Alert, Checkpoint, Run
from server.services.runs import get_run

log = logging.getLogger("canary.server")

DEFAULT_KEEP_LAST = 3
# The eval metric that says which checkpoint is best, in order of preference (success beats return).
BEST_METRICS = ("eval/success_once", "eval/success_at_end", "eval/return")


def keep_last_of(run: Run) -> int:
    """How many recent checkpoints the run's config keeps (checkpoint.keep_last; SDK runs get the default)."""
    section = (run.config or {}).get("checkpoint")
    value = section.get("keep_last") if isinstance(section, dict) else None
    return (
        value if isinstance(value, int) and not isinstance(value, bool) and value >= 1 else DEFAULT_KEEP_LAST
    )


def _finite(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    number = float(value)
    return number if math.isfinite(number) else None


def best_checkpoint(checkpoints: list[Checkpoint]) -> tuple[Checkpoint, str] | None:
    """The checkpoint with the best eval metric (the first of BEST_METRICS any of them carries), and that metric."""
    for key in BEST_METRICS:
        scored = [
            (v, c.step, c.id, c)
            for c in checkpoints
            if (v := _finite((c.metrics or {}).get(key))) is not None
        ]
        if scored:
            return max(scored, key=lambda t: (t[0], t[1], t[2]))[3], key
    return None


def resolve_path(path: str, artifact_root: Path) -> Path:
    """A checkpoint path as the server sees it (relative paths are under the artifact store)."""
    candidate = Path(path)
    return candidate if candidate.is_absolute() else artifact_root / candidate


def _delete_file(path: str, artifact_root: Path) -> None:
    target = resolve_path(path, artifact_root).resolve()
    root = artifact_root.resolve()
    # Only files inside the artifact store are ours to delete; a path elsewhere is only marked deleted.
    if not target.is_relative_to(root) or target == root:
        log.warning("checkpoint %s is outside the artifact store; marked deleted, file left alone", path)
        return
    if target.is_dir():
        shutil.rmtree(target, ignore_errors=True)
    else:
        target.unlink(missing_ok=True)


def apply_retention(session: Session, *, run: Run, now: datetime, artifact_root: Path) -> list[int]:
    """Delete the run's checkpoints that no rule keeps; returns the ids deleted.

    Kept: the newest keep_last, the best by eval metric, and for every alert the last healthy checkpoint
    before its onset (the one a rollback returns to).
    """
    live = list(
        session.scalars(
            select(Checkpoint)
            .where(Checkpoint.run_id == run.id, Checkpoint.deleted_at.is_(None))
            .order_by(Checkpoint.step, Checkpoint.id)
        ).all()
    )
    reasons: dict[int, list[str]] = {c.id: [] for c in live}
    for ckpt in live[-keep_last_of(run) :]:
        reasons[ckpt.id].append("latest")
    best = best_checkpoint(live)
    if best is not None:
        reasons[best[0].id].append("best")
    onsets = session.scalars(select(Alert.onset_step).where(Alert.run_id == run.id).distinct()).all()
    for onset in onsets:
        before = [c for c in live if c.healthy and c.step < onset]
        if before:
            reasons[before[-1].id].append("before_collapse")
    deleted = []
    # A rolled-back run writes its checkpoints again under the same names: a row being dropped may share its
    # file with a newer row that is kept, and that file must stay.
    kept_paths = {c.path for c in live if reasons[c.id]}
    for ckpt in live:
        why = reasons[ckpt.id]
        if why:
            ckpt.kept_reason = ",".join(dict.fromkeys(why))
            continue
        if ckpt.path not in kept_paths:
            _delete_file(ckpt.path, artifact_root)
        ckpt.deleted_at = now
        ckpt.kept_reason = None
        deleted.append(ckpt.id)
    session.flush()
    return deleted


def register(
    session: Session,
    *,
    run_id: int,
    step: int,
    path: str,
    metrics: dict[str, Any],
    healthy: bool,
    now: datetime,
    artifact_root: Path,
) -> tuple[Checkpoint, list[int]]:
    """Record a checkpoint the worker wrote, then apply retention; returns it and the ids retention deleted."""
    run = get_run(session, run_id)
    ckpt = Checkpoint(run_id=run.id, step=step, path=path, metrics=metrics, healthy=healthy, created_at=now)
    session.add(ckpt)
    session.flush()
    deleted = apply_retention(session, run=run, now=now, artifact_root=artifact_root)
    return ckpt, deleted


def mark_unhealthy_from(session: Session, *, run_id: int, step: int) -> int:
    """Flag the run's checkpoints at or after `step` (a collapse onset) as unhealthy; returns how many."""
    ckpts = session.scalars(
        select(Checkpoint).where(Checkpoint.run_id == run_id, Checkpoint.step >= step)
    ).all()
    for ckpt in ckpts:
        ckpt.healthy = False
    session.flush()
    return len(ckpts)


def list_checkpoints(session: Session, *, run_id: int, include_deleted: bool = False) -> list[Checkpoint]:
    """A run's checkpoints, oldest first (those retention deleted only when asked)."""
    get_run(session, run_id)
    stmt = select(Checkpoint).where(Checkpoint.run_id == run_id)
    if not include_deleted:
        stmt = stmt.where(Checkpoint.deleted_at.is_(None))
    return list(session.scalars(stmt.order_by(Checkpoint.step, Checkpoint.id)).all())


def resolve_resume_from(session: Session, spec: str) -> tuple[Checkpoint | None, Run | None]:
    """The checkpoint a `resume_from` names, and the run that wrote it.

    `spec` is a run id (`12`: that run's newest healthy checkpoint), `checkpoint:<id>`, or a checkpoint path
    the server registered. A run with no checkpoint gives (None, run); an unknown path gives (None, None).
    """
    text = spec.strip()
    if text.isdigit():
        run = session.get(Run, int(text))
        if run is None:
            return None, None
        ckpt = session.scalars(
            select(Checkpoint)
            .where(Checkpoint.run_id == run.id, Checkpoint.deleted_at.is_(None), Checkpoint.healthy.is_(True))
            .order_by(Checkpoint.step.desc(), Checkpoint.id.desc())
            .limit(1)
        ).first()
        return ckpt, run
    prefix, _, number = text.partition(":")
    if prefix in ("checkpoint", "ckpt") and number.isdigit():
        found = session.get(Checkpoint, int(number))
    else:
        found = session.scalars(
            select(Checkpoint).where(Checkpoint.path == text).order_by(Checkpoint.id.desc()).limit(1)
        ).first()
    if found is None or found.deleted_at is not None:
        return None, None
    return found, session.get(Run, found.run_id)
