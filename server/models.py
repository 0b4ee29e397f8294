"""The schema: typed SQLAlchemy 2.0 models. Every change here comes with an Alembic revision in migrations/."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
)
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

# Named constraints let Alembic's SQLite batch mode find (and rebuild) them.
NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def utcnow() -> datetime:
    """The current time, timezone-aware, in UTC."""
    return datetime.now(UTC)


class UTCDateTime(TypeDecorator[datetime]):
    """A timestamp stored as naive UTC and always read back timezone-aware (SQLite keeps no zone)."""

    impl = DateTime
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError(f"naive datetime {value!r}: pass a timezone-aware time")
        return value.astimezone(UTC).replace(tzinfo=None)

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


class Base(DeclarativeBase):
    """The one declarative base; its metadata is what the migrations describe."""

    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map = {datetime: UTCDateTime(), dict[str, Any]: JSON, list[str]: JSON}  # noqa: RUF012 (read once by SQLAlchemy)


class Run(Base):
    """One training run: submitted as a job, logged from outside by the SDK, or imported from a log."""

    __tablename__ = "runs"
    # The Runs list's default order (newest first, read backwards), so a page of it is an index range.
    __table_args__ = (Index("ix_runs_created_at_id", "created_at", "id"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    project: Mapped[str] = mapped_column(String(200), default="default", index=True)
    name: Mapped[str | None] = mapped_column(String(200))
    group: Mapped[str | None] = mapped_column("group", String(200), index=True)
    tags: Mapped[list[str]] = mapped_column(JSON, default=list)
    config: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    algo: Mapped[str | None] = mapped_column(String(32), index=True)
    env_id: Mapped[str | None] = mapped_column(String(200), index=True)
    seed: Mapped[int | None] = mapped_column(Integer)
    status: Mapped[str] = mapped_column(String(16), default="queued", index=True)
    source: Mapped[str] = mapped_column(String(16), default="job")
    total_timesteps: Mapped[int | None] = mapped_column(BigInteger)
    last_step: Mapped[int | None] = mapped_column(BigInteger)
    summary: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column()
    finished_at: Mapped[datetime | None] = mapped_column()
    error_tail: Mapped[str | None] = mapped_column(Text)
    # When the run last sent anything (created, a metric batch, a finish). A run logged from a script has no
    # lease, so this is how a dead script's run is told apart from a quiet one (shown as crashed).
    last_seen_at: Mapped[datetime | None] = mapped_column()
    # What a person wrote about the run on its page (free text); the run's name and tags are edited alike.
    notes: Mapped[str | None] = mapped_column(Text)
    # When the retention pass thinned this run's metric points (server/services/retention.py); NULL: never.
    metrics_thinned_at: Mapped[datetime | None] = mapped_column()

    jobs: Mapped[list[Job]] = relationship(back_populates="run", lazy="raise")


class Job(Base):
    """A queued unit of work that trains one run; its status follows server.job_states.JobStatus."""

    __tablename__ = "jobs"
    __table_args__ = (Index("ix_jobs_claim_order", "status", "priority", "id"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), index=True)
    status: Mapped[str] = mapped_column(String(16), default="queued")
    priority: Mapped[int] = mapped_column(Integer, default=0)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    max_attempts: Mapped[int] = mapped_column(Integer, default=3)
    worker_id: Mapped[str | None] = mapped_column(String(200))
    lease_expires_at: Mapped[datetime | None] = mapped_column()
    requested_action: Mapped[str | None] = mapped_column(String(16))
    rollbacks: Mapped[int] = mapped_column(Integer, default=0)
    # Set by a collapse alert; the next heartbeat tells the worker to record the next evaluation.
    record_next_eval: Mapped[bool] = mapped_column(Boolean, default=False)
    error: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column()
    finished_at: Mapped[datetime | None] = mapped_column()

    run: Mapped[Run] = relationship(back_populates="jobs", lazy="raise")
    events: Mapped[list[JobEvent]] = relationship(back_populates="job", lazy="raise", order_by="JobEvent.id")


class JobEvent(Base):
    """One job status transition; rows are only ever appended."""

    __tablename__ = "job_events"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), index=True)
    from_status: Mapped[str | None] = mapped_column(String(16))
    to_status: Mapped[str] = mapped_column(String(16))
    reason: Mapped[str] = mapped_column(String(200), default="")
    at: Mapped[datetime] = mapped_column(default=utcnow)
    detail: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)

    job: Mapped[Job] = relationship(back_populates="events", lazy="raise")


class Worker(Base):
    """A worker process as last seen by the server."""

    __tablename__ = "workers"

    id: Mapped[str] = mapped_column(String(200), primary_key=True)
    name: Mapped[str | None] = mapped_column(String(200))
    host: Mapped[str | None] = mapped_column(String(200))
    pid: Mapped[int | None] = mapped_column(Integer)
    started_at: Mapped[datetime] = mapped_column(default=utcnow)
    last_heartbeat: Mapped[datetime] = mapped_column(default=utcnow)
    current_job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id", ondelete="SET NULL"))


class Checkpoint(Base):
    """A checkpoint file in the artifact store; retention sets deleted_at instead of removing the row."""

    __tablename__ = "checkpoints"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), index=True)
    step: Mapped[int] = mapped_column(BigInteger)
    path: Mapped[str] = mapped_column(Text)
    metrics: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    healthy: Mapped[bool] = mapped_column(Boolean, default=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    deleted_at: Mapped[datetime | None] = mapped_column()
    kept_reason: Mapped[str | None] = mapped_column(String(64))


class Alert(Base):
    """A collapse detection on a run; unique per (run, signature, onset step, rollback generation)."""

    __tablename__ = "alerts"
    __table_args__ = (UniqueConstraint("run_id", "signature", "onset_step", "generation"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), index=True)
    signature: Mapped[str] = mapped_column(String(100))
    severity: Mapped[str] = mapped_column(String(16))
    onset_step: Mapped[int] = mapped_column(BigInteger)
    detected_step: Mapped[int] = mapped_column(BigInteger)
    evidence: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    advice: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[datetime] = mapped_column(default=utcnow, index=True)
    updated_at: Mapped[datetime | None] = mapped_column()  # set when a warning escalates to critical
    generation: Mapped[int] = mapped_column(Integer, default=0)  # rollbacks of the run before this alert


class DetectorState(Base):
    """The collapse detectors' incremental state for one run, so detection resumes across restarts."""

    __tablename__ = "detector_state"

    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True)
    state: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)


class WebhookDelivery(Base):
    """One alert sent (or being retried) to one webhook URL."""

    __tablename__ = "webhook_deliveries"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    alert_id: Mapped[int] = mapped_column(ForeignKey("alerts.id", ondelete="CASCADE"), index=True)
    url: Mapped[str] = mapped_column(Text)
    status: Mapped[str] = mapped_column(String(16), default="pending")
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    last_error: Mapped[str | None] = mapped_column(Text)
    delivered_at: Mapped[datetime | None] = mapped_column()


# --- metric storage ---
# Owned by the metric store (server/ingest.py, server/series.py). Imported here, not at the top, so this
# section can change without touching the rest of the file.
from sqlalchemy import Double, PrimaryKeyConstraint, SmallInteger, false  # noqa: E402


class MetricKey(Base):
    """One metric series of a run, with a summary kept current by every ingest (count, extremes, last point)."""

    __tablename__ = "metric_keys"
    __table_args__ = (UniqueConstraint("run_id", "key"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    # No separate run_id index: UNIQUE(run_id, key) already serves lookups by run.
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    key: Mapped[str] = mapped_column(String(256))
    count: Mapped[int] = mapped_column(BigInteger, default=0)
    nan_count: Mapped[int] = mapped_column(BigInteger, default=0)
    first_step: Mapped[int | None] = mapped_column(BigInteger)
    last_step: Mapped[int | None] = mapped_column(BigInteger)
    # NULL stands for NaN in every value column: SQLite cannot store a NaN (it turns it into NULL itself).
    last_value: Mapped[float | None] = mapped_column(Double)
    last_wall_time: Mapped[float | None] = mapped_column(Double)
    min_value: Mapped[float | None] = mapped_column(Double)
    max_value: Mapped[float | None] = mapped_column(Double)
    # log2 of the step width of this series' finest rollup chunk; NULL until the series is long enough to need one.
    chunk_shift: Mapped[int | None] = mapped_column(SmallInteger)
    # Retention thinned the raw points to each finest chunk's extremes and last point: read through the rollups.
    thinned: Mapped[bool] = mapped_column(Boolean, default=False, server_default=false())


class MetricPoint(Base):
    """One (series, step) point; clustered by series so a series reads as one contiguous range."""

    __tablename__ = "metric_points"
    __table_args__ = (PrimaryKeyConstraint("key_id", "step"), {"sqlite_with_rowid": False})

    # On PostgreSQL migration 0010 replaces this key (and metric_rollups') by a trigger that cascades deletes.
    key_id: Mapped[int] = mapped_column(ForeignKey("metric_keys.id", ondelete="CASCADE"))
    step: Mapped[int] = mapped_column(BigInteger)
    wall_time: Mapped[float] = mapped_column(Double)
    value: Mapped[float | None] = mapped_column(Double)


class MetricRollup(Base):
    """Min/max/last summaries of a series over aligned step chunks, several resolutions, for fast downsampling.

    Level L of a series with `chunk_shift` S groups its points by `step >> (S + 2 L)`.
    """

    __tablename__ = "metric_rollups"
    __table_args__ = (PrimaryKeyConstraint("key_id", "level", "chunk"), {"sqlite_with_rowid": False})

    key_id: Mapped[int] = mapped_column(ForeignKey("metric_keys.id", ondelete="CASCADE"))
    level: Mapped[int] = mapped_column(SmallInteger)
    chunk: Mapped[int] = mapped_column(BigInteger)
    n: Mapped[int] = mapped_column(BigInteger)
    nan_n: Mapped[int] = mapped_column(BigInteger)
    step_hi: Mapped[int] = mapped_column(BigInteger)
    vmin: Mapped[float | None] = mapped_column(Double)
    vmax: Mapped[float | None] = mapped_column(Double)
    last_value: Mapped[float | None] = mapped_column(Double)
    last_wall: Mapped[float] = mapped_column(Double)
    wall_lo: Mapped[float] = mapped_column(Double)
    wall_hi: Mapped[float] = mapped_column(Double)
