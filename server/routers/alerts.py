"""/api/alerts and /api/runs/{id}/alerts: collapse alerts with their evidence and advice."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Response

from server.db import ReadSession
from server.schemas import AlertOut, json_response
from server.services import alerts as service

router = APIRouter(prefix="/api", tags=["alerts"])


@router.get("/alerts", response_model=list[AlertOut])
def list_alerts(
    session: ReadSession,
    run_id: int | None = None,
    severity: str | None = None,
    signature: str | None = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 200,
    offset: Annotated[int, Query(ge=0)] = 0,
) -> Response:
    """Alerts of every run, newest first."""
    alerts = service.list_alerts(
        session, run_id=run_id, severity=severity, signature=signature, limit=limit, offset=offset
    )
    return json_response([AlertOut.model_validate(a) for a in alerts])


@router.get("/runs/{run_id}/alerts", response_model=list[AlertOut])
def list_run_alerts(
    run_id: int,
    session: ReadSession,
    severity: str | None = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 200,
    offset: Annotated[int, Query(ge=0)] = 0,
) -> Response:
    """One run's alerts, newest first."""
    alerts = service.list_alerts(session, run_id=run_id, severity=severity, limit=limit, offset=offset)
    return json_response([AlertOut.model_validate(a) for a in alerts])
