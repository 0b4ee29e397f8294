"""/api/jobs: submit, list, inspect, cancel and requeue jobs, and the worker's complete/release calls."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Query, Response, status
from sqlalchemy.orm import Session

from server import queue
from server.auth import require_token
from server.deps import ReadSession, SettingsDep, WriteSession
from server.job_states import JobStatus
from server.models import utcnow
from server.schemas import (
    CompleteRequest,
    JobDetail,
    JobIdPath,
    JobList,
    JobRef,
    JobsSubmitted,
    JobSubmit,
    Offset,
    ReleaseRequest,
    RunIdQuery,
    SubmitWarning,
    csv_of,
    errors,
    json_response,
)
from server.services import jobs as service

router = APIRouter(prefix="/api/jobs", tags=["jobs"], responses=errors(422))
Authorized = [Depends(require_token)]
UNKNOWN_JOB = {404: "unknown job"}


def split_csv(value: str | None) -> list[str] | None:
    """'a,b' -> ['a', 'b']; None or blank -> None."""
    if value is None:
        return None
    parts = [part.strip() for part in value.split(",") if part.strip()]
    return parts or None


@router.post("", status_code=status.HTTP_201_CREATED, dependencies=Authorized, responses=errors(401, 413))
def submit_jobs(body: JobSubmit, settings: SettingsDep, session: WriteSession) -> JobsSubmitted:
    """Queue one run and one job per seed, all or nothing; `warnings` names a reward change on resume."""
    warnings: list[dict[str, object]] = []
    jobs = service.submit(
        session,
        config=body.config,
        seeds=body.seeds,
        priority=body.priority,
        group=body.group,
        max_attempts=settings.max_attempts,
        now=utcnow(),
        warnings=warnings,
        allow_private_webhooks=settings.webhook_allow_private,
        allowed_env_modules=settings.env_modules,
        maniskill_dir=service.maniskill_dir_to_check(
            check=settings.maniskill_asset_check, configured=settings.maniskill_asset_dir
        ),
    )
    return JobsSubmitted(
        jobs=[JobRef.model_validate(ref) for ref in service.job_refs(session, jobs)],
        warnings=[SubmitWarning.model_validate(w) for w in warnings],
    )


@router.get("", response_model=JobList)
def list_jobs(
    session: ReadSession,
    status: Annotated[
        str | None,
        Query(
            description="comma-separated statuses, e.g. queued,running",
            json_schema_extra={"pattern": csv_of(JobStatus)},
        ),
    ] = None,
    run_id: RunIdQuery = None,
    worker_id: str | None = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Offset = 0,
) -> Response:
    """Jobs, newest first."""
    rows, total = service.list_jobs(
        session, status=split_csv(status), run_id=run_id, worker_id=worker_id, limit=limit, offset=offset
    )
    return json_response(JobList.model_validate({"jobs": rows, "total": total}))


@router.get("/{job_id}", response_model=JobDetail, responses=errors(404, notes=UNKNOWN_JOB))
def get_job(job_id: JobIdPath, session: ReadSession) -> Response:
    """One job with its events and error tail."""
    return _detail(session, job_id)


def _detail(session: Session, job_id: int) -> Response:
    return json_response(JobDetail.model_validate(service.job_detail(session, job_id=job_id)))


@router.post(
    "/{job_id}/cancel",
    dependencies=Authorized,
    response_model=JobDetail,
    responses=errors(401, 404, 409, notes={**UNKNOWN_JOB, 409: "the job has ended already"}),
)
def cancel_job(job_id: JobIdPath, session: WriteSession) -> Response:
    """Cancel: a queued job at once; a running one stops at its next heartbeat, keeping what it logged."""
    queue.cancel(session, job_id=job_id, now=utcnow())
    return _detail(session, job_id)


@router.post(
    "/{job_id}/stop",
    dependencies=Authorized,
    response_model=JobDetail,
    responses=errors(401, 404, 409, notes={**UNKNOWN_JOB, 409: "the job is not running"}),
)
def stop_job(job_id: JobIdPath, session: WriteSession) -> Response:
    """Stop a running job cleanly: a final checkpoint, then it ends stopped (what it trained is kept); 409 otherwise."""
    service.stop(session, job_id=job_id, now=utcnow())
    return _detail(session, job_id)


@router.post(
    "/{job_id}/requeue",
    dependencies=Authorized,
    response_model=JobDetail,
    responses=errors(401, 404, 409, notes={**UNKNOWN_JOB, 409: "the job is neither failed nor cancelled"}),
)
def requeue_job(job_id: JobIdPath, session: WriteSession) -> Response:
    """Put a failed or cancelled job back in the queue."""
    queue.requeue(session, job_id=job_id, now=utcnow())
    return _detail(session, job_id)


@router.post(
    "/{job_id}/complete",
    dependencies=Authorized,
    response_model=JobDetail,
    responses=errors(401, 404, 409, 413, notes={**UNKNOWN_JOB, 409: "the lease is not this worker's"}),
)
def complete_job(job_id: JobIdPath, body: CompleteRequest, session: WriteSession) -> Response:
    """The worker's final report; 409 when the lease is not this worker's."""
    queue.complete(
        session,
        job_id=job_id,
        worker_id=body.worker_id,
        status=body.status,
        error=body.error,
        summary=body.summary,
        now=utcnow(),
    )
    return _detail(session, job_id)


@router.post(
    "/{job_id}/release",
    dependencies=Authorized,
    response_model=JobDetail,
    responses=errors(401, 404, 409, 413, notes={**UNKNOWN_JOB, 409: "the lease is not this worker's"}),
)
def release_job(job_id: JobIdPath, body: ReleaseRequest, session: WriteSession) -> Response:
    """Give a held job back to the queue without counting an attempt (graceful shutdown)."""
    queue.release(session, job_id=job_id, worker_id=body.worker_id, reason=body.reason, now=utcnow())
    return _detail(session, job_id)
