"""A run's artifacts: `/api/runs/{id}/recordings` (evaluation episodes as .rrd), file downloads, Rerun viewers."""

from __future__ import annotations

import atexit
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import APIRouter, FastAPI, Request, Response, status
from fastapi.responses import FileResponse, RedirectResponse

from server.db import ReadSession
from server.schemas import RunIdPath
from server.services import recordings as service
from server.services.runs import get_run


def _viewers(app: FastAPI) -> service.ViewerPool:
    """The app's viewer pool, made on first use (and stopped at shutdown, or at exit without a lifespan)."""
    pool = getattr(app.state, "rerun_viewers", None)
    if pool is None:
        pool = service.ViewerPool()
        app.state.rerun_viewers = pool
        atexit.register(pool.close)
    return pool


@asynccontextmanager
async def _lifespan(app: FastAPI) -> AsyncIterator[None]:
    try:
        yield
    finally:
        pool = getattr(app.state, "rerun_viewers", None)
        if pool is not None:
            pool.close()


router = APIRouter(prefix="/api/runs", tags=["recordings"], lifespan=_lifespan)


@router.get("/{run_id}/recordings", summary="The run's evaluation recordings (Rerun .rrd files)")
def list_recordings(run_id: RunIdPath, request: Request, session: ReadSession) -> dict[str, Any]:
    """Each recording with its size, time, step, and the episode metrics the recorder noted."""
    get_run(session, run_id)
    items = service.list_recordings(request.app.state.settings.artifacts, run_id=run_id)
    for item in items:
        item["download"] = f"/api/runs/{run_id}/artifacts/{item['path']}"
        item["viewer"] = f"/api/runs/{run_id}/recordings/{item['name']}/viewer"
    return {"run_id": run_id, "recordings": items}


@router.get(
    "/{run_id}/artifacts/{relpath:path}",
    summary="Download one file from the run's artifact directory",
    response_class=FileResponse,
    responses={404: {"description": "no such file inside the run's artifact directory"}},
)
def download_artifact(
    run_id: RunIdPath, relpath: str, request: Request, session: ReadSession
) -> FileResponse:
    """The file, as an attachment; paths that leave the artifact directory are refused."""
    get_run(session, run_id)
    path = service.artifact_file(request.app.state.settings.artifacts, run_id=run_id, relpath=relpath)
    return FileResponse(path, filename=path.name, media_type="application/octet-stream")


@router.get(
    "/{run_id}/recordings/{name}/viewer",
    summary="Open a recording in Rerun's web viewer, served on 127.0.0.1 (redirects there)",
    status_code=status.HTTP_303_SEE_OTHER,
    response_class=Response,
    responses={503: {"description": "the Rerun viewer is not available on the server"}},
)
def open_viewer(run_id: RunIdPath, name: str, request: Request, session: ReadSession) -> RedirectResponse:
    """Start (or reuse) a local `rerun --serve-web` for the file and send the browser to it."""
    get_run(session, run_id)
    path = service.recording_file(request.app.state.settings.artifacts, run_id=run_id, name=name)
    return RedirectResponse(_viewers(request.app).open(path), status_code=status.HTTP_303_SEE_OTHER)
