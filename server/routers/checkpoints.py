"""/api/runs/{id}/checkpoints: workers register checkpoints (retention runs here); anyone lists them."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Response, status

from server.auth import require_token
from server.deps import ReadSession, SettingsDep, WriteSession
from server.models import utcnow
from server.schemas import (
    CheckpointCreate,
    CheckpointCreated,
    CheckpointOut,
    RunIdPath,
    errors,
    json_response,
)
from server.services import checkpoints as service

router = APIRouter(
    prefix="/api/runs", tags=["checkpoints"], responses=errors(404, 422, notes={404: "unknown run"})
)


@router.post(
    "/{run_id}/checkpoints",
    status_code=status.HTTP_201_CREATED,
    dependencies=[Depends(require_token)],
    responses=errors(401, 413),
)
def register_checkpoint(
    run_id: RunIdPath, body: CheckpointCreate, settings: SettingsDep, session: WriteSession
) -> CheckpointCreated:
    """Record a checkpoint written to the artifact store, then apply the run's retention."""
    ckpt, deleted = service.register(
        session,
        run_id=run_id,
        step=body.step,
        path=body.path,
        metrics=body.metrics,
        healthy=body.healthy,
        now=utcnow(),
        artifact_root=settings.artifacts,
    )
    return CheckpointCreated(id=ckpt.id, deleted=deleted)


@router.get("/{run_id}/checkpoints", response_model=list[CheckpointOut])
def list_checkpoints(run_id: RunIdPath, session: ReadSession, include_deleted: bool = False) -> Response:
    """A run's checkpoints, oldest first."""
    ckpts = service.list_checkpoints(session, run_id=run_id, include_deleted=include_deleted)
    return json_response([CheckpointOut.model_validate(c) for c in ckpts])
