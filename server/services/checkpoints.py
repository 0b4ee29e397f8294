"""Checkpoints: registration, listing, and retention (keep the last N, the best, and the last healthy one)."""

from __future__ import annotations

import logging
import math
from datetime import datetime
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.errors import InvalidInputError
from server.models import Alert, Checkpoint, Run
from server.services.runs import get_run
from server.services.workers import run_artifact_dir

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


def run_dir_of(path: Path, run_id: int) -> Path | None:
    """The `<root>/runs/<run_id>` directory a resolved path lies strictly inside, or None."""
    for parent in path.parents:
        if parent.name == str(run_id) and parent.parent.name == "runs":
            return parent
    return None


def confine_path(path: str, *, run_id: int, artifact_root: Path) -> Path:
    """A checkpoint path resolved (symlinks too) and proven to lie in the run's artifact directory.

    A relative path is taken from the run's directory in this server's artifact store. Inside the store the
    path must stay in `runs/<run_id>/`; a worker writing under its own shared root (`canary worker
    --artifact-dir`) registers paths laid out the same way, `<root>/runs/<run_id>/…`. Anything else, and a
    path the operating system cannot take (a NUL byte), is an InvalidInputError naming the path.
    """
    loc = ("body", "path")
    if "\x00" in path:
        raise InvalidInputError("checkpoint path contains a NUL byte", loc=loc)
    run_dir = run_artifact_dir(artifact_root, run_id)
    candidate = Path(path)
    if not candidate.is_absolute():
        candidate = run_dir / candidate
    try:
        resolved = candidate.resolve()
        store = artifact_root.resolve()
    except (OSError, RuntimeError, ValueError) as exc:  # a symlink loop, a name the system refuses
        raise InvalidInputError(f"checkpoint path {path!r} cannot be resolved: {exc}", loc=loc) from exc
    own = store / "runs" / str(run_id)
    if resolved.is_relative_to(store):
        confined = resolved != own and resolved.is_relative_to(own)
    else:
        confined = run_dir_of(resolved, run_id) is not None
    if not confined:
        raise InvalidInputError(
            f"checkpoint path {path!r} is outside run {run_id}'s artifact directory "
            f"({run_dir.resolve()}/, or <artifact root>/runs/{run_id}/ on a worker's shared root)",
            loc=loc,
        )
    return resolved


def owned_file(path: str, *, run_id: int, artifact_root: Path) -> Path | None:
    """The file a checkpoint row names when it provably belongs to the run, else None.

    Provably: a regular file, after resolving symlinks, strictly inside `runs/<run_id>/` of this server's
    artifact store. Rows registered before paths were checked may name anything; they get None.
    """
    if "\x00" in path:
        return None
    try:
        run_dir = run_artifact_dir(artifact_root, run_id).resolve()
        candidate = Path(path)
        target = (candidate if candidate.is_absolute() else run_dir / candidate).resolve()
    except (OSError, RuntimeError, ValueError):
        return None
    if not target.is_relative_to(run_dir) or target == run_dir or not target.is_file():
        return None
    return target


def _delete_file(target: Path | None, path: str) -> None:
    if target is None:
        # Not provably this run's: the row is marked deleted, whatever the path names is left alone.
        log.warning("checkpoint %r is not a file of its run's artifact directory; file left alone", path)
        return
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
    files = {c.id: owned_file(c.path, run_id=run.id, artifact_root=artifact_root) for c in live}
    kept_files = {files[c.id] for c in live if reasons[c.id]}
    for ckpt in live:
        why = reasons[ckpt.id]
        if why:
            ckpt.kept_reason = ",".join(dict.fromkeys(why))
            continue
        if files[ckpt.id] is None or files[ckpt.id] not in kept_files:
            _delete_file(files[ckpt.id], ckpt.path)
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
    """Record a checkpoint the worker wrote, then apply retention; returns it and the ids retention deleted.

    The path is stored resolved, once confine_path has shown it lies in the run's artifact directory.
    """
    run = get_run(session, run_id)
    confined = confine_path(path, run_id=run.id, artifact_root=artifact_root)
    ckpt = Checkpoint(
        run_id=run.id, step=step, path=str(confined), metrics=metrics, healthy=healthy, created_at=now
    )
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
