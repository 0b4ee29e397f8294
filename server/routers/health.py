"""GET /api/health: liveness plus a database round trip."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from sqlalchemy import text

from server.deps import DbDep, ReadSession

router = APIRouter(prefix="/api", tags=["health"])


@router.get("/health")
def health(request: Request, session: ReadSession, db: DbDep) -> dict[str, Any]:
    """Whether the server is up and its database answers."""
    session.execute(text("SELECT 1")).scalar_one()
    return {
        "status": "ok",
        "database": "sqlite" if db.sqlite else db.engine.dialect.name,
        "version": request.app.version,
    }
