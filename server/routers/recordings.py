"""A run's artifacts: `/api/runs/{id}/recordings` (evaluation episodes as .rrd), file downloads, Rerun viewers."""

from __future__ import annotations

import math
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Path, status
from fastapi.responses import FileResponse, JSONResponse

from server.auth import require_token
from server.deps import ReadSession, SettingsDep, ViewersDep
from server.schemas import RunIdPath, errors
from server.services import recordings as service
from server.services.runs import get_run

# The viewer pool is the app's (server.deps), stopped by the app's lifespan.
router = APIRouter(
    prefix="/api/runs",
    tags=["recordings"],
    responses=errors(404, 422, notes={404: "unknown run, or no such file in the run's artifact directory"}),
)
# What recording_file accepts (it words the 422): a bare file name ending in .rrd.
RecordingName = Annotated[
    str,
    Path(description="a recording's file name (NAME.rrd)", json_schema_extra={"pattern": r"^[^/\\]*\.rrd$"}),
]


@router.get("/{run_id}/recordings", summary="The run's evaluation recordings (Rerun .rrd files)")
def list_recordings(run_id: RunIdPath, settings: SettingsDep, session: ReadSession) -> dict[str, Any]:
    """Each recording with its size, time, step, and the episode metrics the recorder noted."""
    get_run(session, run_id)
    items = service.list_recordings(settings.artifacts, run_id=run_id)
    for item in items:
        item["download"] = f"/api/runs/{run_id}/artifacts/{item['path']}"
        item["viewer"] = f"/api/runs/{run_id}/recordings/{item['name']}/viewer"
    return {"run_id": run_id, "recordings": items}


@router.get(
    "/{run_id}/artifacts/{relpath:path}",
    summary="Download one file from the run's artifact directory",
    response_class=FileResponse,
    responses={
        200: {"content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}}}
    },
)
def download_artifact(
    run_id: RunIdPath, relpath: str, settings: SettingsDep, session: ReadSession
) -> FileResponse:
    """The file, as an attachment; paths that leave the artifact directory are refused."""
    get_run(session, run_id)
    path = service.artifact_file(settings.artifacts, run_id=run_id, relpath=relpath)
    return FileResponse(path, filename=path.name, media_type="application/octet-stream")


@router.post(
    "/{run_id}/recordings/{name}/viewer",
    summary="Start (or reuse) Rerun's web viewer for a recording, served on 127.0.0.1; answers its URL",
    dependencies=[Depends(require_token)],
    responses=errors(
        401,
        429,
        503,
        notes={
            429: "every viewer slot holds a viewer opened too recently to replace; Retry-After says when one frees",
            503: "the Rerun viewer is not available on the server",
        },
    ),
)
def open_viewer(
    run_id: RunIdPath,
    name: RecordingName,
    settings: SettingsDep,
    session: ReadSession,
    viewers: ViewersDep,
) -> Any:
    """A viewer costs a process and CPU while it runs, so only an authorized POST starts one (never a GET)."""
    get_run(session, run_id)
    path = service.recording_file(settings.artifacts, run_id=run_id, name=name)
    try:
        url = viewers.open(path)
    except service.ViewersBusy as exc:
        return JSONResponse(
            status_code=status.HTTP_429_TOO_MANY_REQUESTS,
            content={"detail": str(exc)},
            headers={"Retry-After": str(max(1, math.ceil(exc.retry_after_s)))},
        )
    return {"run_id": run_id, "name": name, "url": url}
