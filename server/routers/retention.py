"""Metric retention on request: `POST /api/retention` runs one thinning pass now."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends
from pydantic import BaseModel, ConfigDict, Field
from starlette.concurrency import run_in_threadpool

from server.auth import require_token
from server.deps import DbDep, SettingsDep
from server.schemas import errors
from server.services import retention

router = APIRouter(prefix="/api/retention", tags=["retention"])


class RetentionRequest(BaseModel):
    """Which runs to thin: those finished longer ago than this (default: the server's retention policy)."""

    model_config = ConfigDict(extra="forbid")

    # strict: a JSON true/false or "3" is not a number of days
    older_than_days: float | None = Field(
        default=None,
        ge=0,
        le=retention.MAX_DAYS,
        strict=True,
        allow_inf_nan=False,
        description="default: CANARY_RETENTION_DAYS",
    )


@router.post("", dependencies=[Depends(require_token)], responses=errors(401, 422))
async def thin_now(db: DbDep, settings: SettingsDep, body: RetentionRequest | None = None) -> dict[str, Any]:
    """Thin the raw points of finished runs older than the age given (or the policy's), now; says what it did."""
    days = retention.check_age(None if body is None else body.older_than_days, policy=settings.retention_days)
    # The pass takes one short write per window of points, so it runs beside other requests, not before them.
    report = await run_in_threadpool(retention.run_pass, db, older_than_days=days)
    return report.as_dict()
