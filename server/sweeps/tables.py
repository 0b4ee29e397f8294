"""The sweep tables: a sweep, its points (one Optuna trial each) and its trials (one run and job per seed).

Optuna keeps its own tables (the study) in a store of its own (`server.sweeps.study`); these rows are what
Canary needs beside it: the spec, the sweep's state, which runs belong to which point, why a trial stopped.
A point's `number` is its Optuna trial's number, which is how the driver matches the two after a restart.

Sweep states:     running -> finished (every planned point ended) | cancelled (asked)
Point states:     running -> done (told Optuna its score) | pruned | failed | cancelled
                  running -> pruning (the pruner said stop; its trials are stopping) -> pruned
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import JSON, Float, ForeignKey, Integer, String, Text, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column

from server.models import Base, utcnow

SWEEP_STATES = ("running", "finished", "cancelled")
POINT_STATES = ("running", "pruning", "done", "pruned", "failed", "cancelled")
POINT_ENDED = ("done", "pruned", "failed", "cancelled")


class Sweep(Base):
    """One submitted sweep: its spec (with the base config inline), its state and its Optuna study's name."""

    __tablename__ = "sweeps"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str | None] = mapped_column(String(200))
    state: Mapped[str] = mapped_column(String(16), default="running", index=True)
    spec: Mapped[dict[str, Any]] = mapped_column(JSON)
    base_source: Mapped[str | None] = mapped_column(String(300))  # the configs/ file the base came from
    study_name: Mapped[str] = mapped_column(String(200), unique=True)
    planned_points: Mapped[int] = mapped_column(Integer)
    reason: Mapped[str | None] = mapped_column(Text)  # why it ended
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    finished_at: Mapped[datetime | None] = mapped_column()


class SweepPoint(Base):
    """One sampled setting of the swept fields: an Optuna trial whose seeds are the sweep's trials."""

    __tablename__ = "sweep_points"
    __table_args__ = (UniqueConstraint("sweep_id", "number"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    sweep_id: Mapped[int] = mapped_column(ForeignKey("sweeps.id", ondelete="CASCADE"), index=True)
    number: Mapped[int] = mapped_column(Integer)  # the Optuna trial's number
    state: Mapped[str] = mapped_column(String(16), default="running")
    params: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    # Each rung reported to the pruner: {rung, resource, value, seeds}.
    rungs: Mapped[list[dict[str, Any]]] = mapped_column(JSON, default=list)
    score: Mapped[float | None] = mapped_column(Float)  # what Optuna was told
    reason: Mapped[str | None] = mapped_column(Text)  # why it was pruned, stopped or failed
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    finished_at: Mapped[datetime | None] = mapped_column()


class SweepTrial(Base):
    """One seed of a point: an ordinary run and its job."""

    __tablename__ = "sweep_trials"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    point_id: Mapped[int] = mapped_column(ForeignKey("sweep_points.id", ondelete="CASCADE"), index=True)
    sweep_id: Mapped[int] = mapped_column(ForeignKey("sweeps.id", ondelete="CASCADE"), index=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), unique=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"))
    seed: Mapped[int] = mapped_column(Integer)
    reason: Mapped[str | None] = mapped_column(Text)  # why it stopped before its end, when the sweep knows
