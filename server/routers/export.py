"""`GET /api/runs/{id}/export`: a run's series as a CSV or Parquet download (long format)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Response

from server.deps import ReadSession
from server.schemas import RunIdPath, errors
from server.services import export as service

router = APIRouter(prefix="/api/runs", tags=["export"])


@router.get(
    "/{run_id}/export",
    summary="A run's series as one long table: step, wall_time, key, value",
    response_class=Response,
    responses={
        200: {"content": {"text/csv": {}, "application/vnd.apache.parquet": {}}},
        **errors(404, 422, notes={404: "unknown run or metric"}),
    },
)
def export_run(
    run_id: RunIdPath,
    session: ReadSession,
    format: Annotated[
        str, Query(description="csv | parquet", json_schema_extra={"enum": list(service.FORMATS)})
    ] = "csv",
    keys: Annotated[
        str | None, Query(description="comma-separated metric names (default: every series)")
    ] = None,
) -> Response:
    """Every point of the chosen series, ordered by key then step; the CSV spells NaN and infinities as the API does."""
    body, media_type, filename = service.export_run(
        session, run_id=run_id, fmt=format, keys=service.parse_keys(keys)
    )
    return Response(
        body, media_type=media_type, headers={"Content-Disposition": f'attachment; filename="{filename}"'}
    )
