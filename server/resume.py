"""Where a run picks up: its newest checkpoint, a rollback's target, or the checkpoint `resume_from` names.

The one place that chooses a checkpoint to start from. The queue asks it when a job is claimed (resume) and
when a rollback is delivered; the job service asks it what a submitted `resume_from` refers to. It reads only
the models, so both sit above it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.models import Alert, Checkpoint, Run

# Signatures about the machine, not learning: they never choose where a rollback returns to.
INFRASTRUCTURE_SIGNATURES = ("throughput_drop",)


@dataclass(frozen=True)
class Resume:
    """Where a claimed job picks up: a stored checkpoint."""

    checkpoint_id: int
    path: str
    step: int

    def as_dict(self) -> dict[str, Any]:
        return {"checkpoint_id": self.checkpoint_id, "path": self.path, "step": self.step}


def _resume_at(ckpt: Checkpoint | None) -> Resume | None:
    return None if ckpt is None else Resume(ckpt.id, ckpt.path, ckpt.step)


def newest_checkpoint(
    session: Session, run_id: int, *, healthy_only: bool = False, before_step: int | None = None
) -> Checkpoint | None:
    """The run's newest checkpoint still on disk (optionally healthy, optionally before a step)."""
    stmt = select(Checkpoint).where(Checkpoint.run_id == run_id, Checkpoint.deleted_at.is_(None))
    if healthy_only:
        stmt = stmt.where(Checkpoint.healthy.is_(True))
    if before_step is not None:
        stmt = stmt.where(Checkpoint.step < before_step)
    return session.scalars(stmt.order_by(Checkpoint.step.desc(), Checkpoint.id.desc()).limit(1)).first()


def latest_checkpoint(
    session: Session, run_id: int, *, healthy_only: bool = False, before_step: int | None = None
) -> Resume | None:
    """Where to resume the run from: its newest checkpoint still on disk (see newest_checkpoint)."""
    return _resume_at(newest_checkpoint(session, run_id, healthy_only=healthy_only, before_step=before_step))


def rollback_target(session: Session, run_id: int) -> Resume | None:
    """The last healthy checkpoint before the run's latest alert onset (or the last healthy one)."""
    onset = session.scalar(
        select(Alert.onset_step)
        .where(Alert.run_id == run_id, Alert.signature.not_in(INFRASTRUCTURE_SIGNATURES))
        .order_by(Alert.id.desc())
        .limit(1)
    )
    target = latest_checkpoint(session, run_id, healthy_only=True, before_step=onset)
    return target or latest_checkpoint(session, run_id, healthy_only=True)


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
        return newest_checkpoint(session, run.id, healthy_only=True), run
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


def resume_of_new_run(session: Session, run: Run) -> Resume | None:
    """Where a run with no checkpoint of its own starts: the checkpoint its config's resume_from names."""
    spec = (run.config or {}).get("resume_from")
    if not spec:
        return None
    ckpt, _source = resolve_resume_from(session, str(spec))
    return _resume_at(ckpt)
