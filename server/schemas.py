"""Request and response bodies of the REST API (pydantic); the OpenAPI document is generated from these."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import Path, Query, Response
from pydantic import BaseModel, ConfigDict, Field, field_validator

from rl.config import INT64_MAX, MAX_TAG_CHARS, MAX_TAGS, SEED_MAX, FreeFormDict, RunConfig


class APIModel(BaseModel):
    """Base of every response body: reads ORM rows, and writes NaN/±Infinity as the strings the API uses."""

    model_config = ConfigDict(from_attributes=True, ser_json_inf_nan="strings")


class RequestModel(BaseModel):
    """Base of every request body: unknown fields are errors that name the field."""

    model_config = ConfigDict(extra="forbid")


WorkerId = Field(min_length=1, max_length=200, description="stable id the worker chose (host:pid:uuid)")

# Ids and steps are 64-bit in every table, so a larger number names nothing and is refused (422 naming the
# field) before it reaches the database, whose driver cannot even bind it.
RowId = Annotated[int, Field(strict=True, ge=1, le=INT64_MAX)]
Step = Annotated[int, Field(strict=True, ge=0, le=INT64_MAX)]
RunIdPath = Annotated[int, Path(ge=1, le=INT64_MAX, description="the run's id")]
JobIdPath = Annotated[int, Path(ge=1, le=INT64_MAX, description="the job's id")]
RunIdQuery = Annotated[int | None, Query(ge=1, le=INT64_MAX, description="only this run's")]
Offset = Annotated[int, Query(ge=0, le=INT64_MAX)]
PID_MAX = 2**31 - 1  # the pid column is 32-bit; Linux pids stay below 2**22


# -- jobs ---------------------------------------------------------------------------------------------


class JobSubmit(RequestModel):
    """POST /api/jobs: one run and one queued job per seed."""

    config: RunConfig
    seeds: list[Annotated[int, Field(le=SEED_MAX)]] | None = Field(
        default=None,
        min_length=1,
        max_length=1000,
        description="one run per seed (default: the config's seed)",
    )
    priority: int = Field(default=0, ge=-1000, le=1000, description="higher is claimed first")
    group: str | None = Field(default=None, max_length=200, description="overrides config.group")

    @field_validator("seeds")
    @classmethod
    def _distinct_seeds(cls, seeds: list[int] | None) -> list[int] | None:
        if seeds is None:
            return None
        negative = [s for s in seeds if s < 0]
        if negative:
            raise ValueError(f"seeds must be >= 0, got {negative[0]}")
        duplicates = sorted({s for s in seeds if seeds.count(s) > 1})
        if duplicates:
            raise ValueError(f"seeds must be distinct, {duplicates[0]} appears twice")
        return seeds


class JobRef(APIModel):
    id: int
    run_id: int
    status: str


class SubmitWarning(APIModel):
    """Something about a submission worth knowing that did not stop it (e.g. a reward change on resume)."""

    code: str
    message: str
    changed: dict[str, Any] = Field(default_factory=dict)


class JobsSubmitted(APIModel):
    jobs: list[JobRef]
    warnings: list[SubmitWarning] = Field(default_factory=list)


class JobEventOut(APIModel):
    id: int
    from_status: str | None
    to_status: str
    reason: str
    at: datetime
    detail: dict[str, Any]


class JobOut(APIModel):
    """A job as the queue sees it, with the few run fields a queue view shows."""

    id: int
    run_id: int
    status: str
    priority: int
    attempts: int
    max_attempts: int
    worker_id: str | None
    lease_expires_at: datetime | None
    requested_action: str | None
    rollbacks: int
    error: str | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    run_name: str | None = None
    algo: str | None = None
    env_id: str | None = None
    seed: int | None = None
    group: str | None = None
    last_step: int | None = None
    total_timesteps: int | None = None


class JobDetail(JobOut):
    """One job with its history and the run's error tail."""

    events: list[JobEventOut]
    error_tail: str | None
    config: dict[str, Any]


class JobList(APIModel):
    jobs: list[JobOut]
    total: int


# -- runs ---------------------------------------------------------------------------------------------


class RunCreate(RequestModel):
    """POST /api/runs: a run logged from outside the queue (the SDK, or an imported log)."""

    project: str = Field(min_length=1, max_length=200)
    name: str | None = Field(default=None, max_length=200)
    group: str | None = Field(default=None, max_length=200)
    config: FreeFormDict = Field(default_factory=dict, description="free-form: whatever the script logs")
    tags: list[str] = Field(default_factory=list, max_length=MAX_TAGS)
    source: Literal["sdk", "import"] = "sdk"

    @field_validator("tags")
    @classmethod
    def _tags_short(cls, tags: list[str]) -> list[str]:
        for index, tag in enumerate(tags):
            if not tag or len(tag) > MAX_TAG_CHARS:
                raise ValueError(f"tag {index} must be 1 to {MAX_TAG_CHARS} characters")
        return tags


class RunCreated(APIModel):
    id: int


class RunFinish(RequestModel):
    """POST /api/runs/{id}/finish: the final status and summary of an SDK run."""

    status: Literal["succeeded", "failed", "cancelled"] = "succeeded"
    summary: FreeFormDict | None = None
    error: str | None = Field(default=None, description="what went wrong, for a failed run")


class RunOut(APIModel):
    """A run with its config, progress, summary, alert count and latest key metrics."""

    id: int
    project: str
    name: str | None
    group: str | None
    tags: list[str]
    config: dict[str, Any]
    algo: str | None
    env_id: str | None
    seed: int | None
    status: str
    source: str
    total_timesteps: int | None
    last_step: int | None
    progress: float | None
    summary: dict[str, Any]
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    last_seen_at: datetime | None = Field(
        default=None, description="when the run last sent anything; a silent script's run shows as crashed"
    )
    error_tail: str | None
    alerts_count: int
    latest: dict[str, Any]
    job_id: int | None


class RunList(APIModel):
    runs: list[RunOut]
    total: int


# -- workers ------------------------------------------------------------------------------------------


class ClaimRequest(RequestModel):
    worker_id: str = WorkerId
    name: str | None = Field(default=None, max_length=200)
    host: str | None = Field(default=None, max_length=200)
    pid: int | None = Field(default=None, strict=True, ge=0, le=PID_MAX)
    lease_seconds: float | None = Field(default=None, gt=0, le=3600, description="default: the server's")


class ResumeOut(APIModel):
    checkpoint_id: int
    path: str
    step: int


class ClaimedJob(APIModel):
    id: int
    run_id: int
    attempt: int
    config: dict[str, Any]
    lease_expires_at: datetime
    heartbeat_seconds: float
    resume: ResumeOut | None
    artifact_dir: str


class ClaimOut(APIModel):
    job: ClaimedJob


class HeartbeatRequest(RequestModel):
    worker_id: str = WorkerId
    job_id: RowId
    step: Step | None = None
    lease_seconds: float | None = Field(
        default=None, gt=0, le=3600, description="the lease this renewal grants; default: the server's"
    )


class HeartbeatOut(APIModel):
    action: Literal["continue", "cancel", "stop", "rollback"]
    lease_expires_at: datetime
    rollback_to: ResumeOut | None = None
    record_next_eval: bool = False


class CompleteRequest(RequestModel):
    worker_id: str = WorkerId
    status: Literal["succeeded", "failed", "cancelled"]
    error: str | None = None
    summary: FreeFormDict | None = None


class ReleaseRequest(RequestModel):
    worker_id: str = WorkerId
    reason: str = Field(default="released", max_length=200)


class WorkerOut(APIModel):
    id: str
    name: str | None
    host: str | None
    pid: int | None
    started_at: datetime
    last_heartbeat: datetime
    current_job_id: int | None
    alive: bool


# -- checkpoints and alerts ---------------------------------------------------------------------------


class CheckpointCreate(RequestModel):
    step: Step
    path: str = Field(min_length=1, max_length=4000)
    metrics: FreeFormDict = Field(default_factory=dict)
    healthy: bool = True


class CheckpointCreated(APIModel):
    id: int
    deleted: list[int] = Field(default_factory=list, description="checkpoints retention removed just now")


class CheckpointOut(APIModel):
    id: int
    run_id: int
    step: int
    path: str
    metrics: dict[str, Any]
    healthy: bool
    created_at: datetime
    deleted_at: datetime | None
    kept_reason: str | None


class AlertOut(APIModel):
    id: int
    run_id: int
    signature: str
    severity: str
    onset_step: int
    detected_step: int
    evidence: dict[str, Any]
    advice: str
    created_at: datetime
    updated_at: datetime | None = None
    run_name: str | None = None
    key: str | None = Field(default=None, description="the metric that tripped the detector")
    infrastructure: bool = False


def json_response(body: APIModel | list[APIModel], *, status_code: int = 200) -> Response:
    """Serialize response models with their own config, so NaN/±Infinity anywhere (even in free-form dicts) become strings.

    FastAPI's fast path serializes a declared return type through a TypeAdapter whose config wins for values
    typed Any, writing non-finite numbers as null; summaries and metrics must keep saying "NaN".
    """
    if isinstance(body, list):
        content = b"[" + b",".join(item.model_dump_json().encode() for item in body) + b"]"
    else:
        content = body.model_dump_json().encode()
    return Response(content=content, status_code=status_code, media_type="application/json")
