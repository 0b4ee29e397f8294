"""/api/workers: claim, heartbeat, and who is working."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Response, status

from server import queue
from server.auth import require_token
from server.deps import OnRollbackDep, ReadSession, SettingsDep, WriteSession
from server.models import utcnow
from server.schemas import (
    ClaimOut,
    ClaimRequest,
    HeartbeatOut,
    HeartbeatRequest,
    ResumeOut,
    WorkerOut,
    errors,
    json_response,
)
from server.services import workers as service

router = APIRouter(prefix="/api/workers", tags=["workers"])


@router.post(
    "/claim",
    dependencies=[Depends(require_token)],
    responses={204: {"description": "the queue is empty"}, **errors(401, 413, 422)},
    response_model=ClaimOut,
)
def claim(body: ClaimRequest, settings: SettingsDep, session: WriteSession) -> Response:
    """Atomically take the next queued job; 204 when there is none."""
    job = service.claim(
        session,
        worker_id=body.worker_id,
        now=utcnow(),
        lease_seconds=body.lease_seconds or settings.lease_seconds,
        heartbeat_seconds=settings.heartbeat_seconds,
        artifact_root=settings.artifacts,
        name=body.name,
        host=body.host,
        pid=body.pid,
    )
    if job is None:
        return Response(status_code=status.HTTP_204_NO_CONTENT)
    return json_response(ClaimOut.model_validate({"job": job}))


@router.post(
    "/heartbeat",
    dependencies=[Depends(require_token)],
    responses=errors(
        401, 404, 409, 413, 422, notes={404: "unknown job", 409: "the lease is not this worker's any more"}
    ),
)
def heartbeat(
    body: HeartbeatRequest, settings: SettingsDep, session: WriteSession, on_rollback: OnRollbackDep
) -> HeartbeatOut:
    """Renew the lease and learn what is asked of the job; 409 when the lease was lost."""
    answer = queue.heartbeat(
        session,
        worker_id=body.worker_id,
        job_id=body.job_id,
        step=body.step,
        now=utcnow(),
        lease_seconds=body.lease_seconds or settings.lease_seconds,
        on_rollback=on_rollback,
    )
    rollback_to = ResumeOut.model_validate(answer.rollback_to.as_dict()) if answer.rollback_to else None
    return HeartbeatOut.model_validate(
        {
            "action": answer.action,
            "lease_expires_at": answer.lease_expires_at,
            "rollback_to": rollback_to,
            "record_next_eval": answer.record_next_eval,
        }
    )


@router.get("")
def list_workers(settings: SettingsDep, session: ReadSession) -> list[WorkerOut]:
    """Every worker the server has heard from."""
    rows = service.list_workers(session, now=utcnow(), lease_seconds=settings.lease_seconds)
    return [WorkerOut.model_validate(row) for row in rows]
