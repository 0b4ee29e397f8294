"""Alert reads: every run's, or one run's (the collapse detectors write the rows)."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.models import Alert
from server.services.errors import InvalidInputError
from server.services.runs import get_run

SEVERITIES = ("info", "warning", "critical")


def list_alerts(
    session: Session,
    *,
    run_id: int | None = None,
    severity: str | None = None,
    signature: str | None = None,
    limit: int = 200,
    offset: int = 0,
) -> list[Alert]:
    """Alerts, newest first, optionally of one run, one severity or one signature."""
    stmt = select(Alert)
    if run_id is not None:
        get_run(session, run_id)
        stmt = stmt.where(Alert.run_id == run_id)
    if severity is not None:
        if severity not in SEVERITIES:
            raise InvalidInputError(
                f"unknown severity '{severity}': expected one of {', '.join(SEVERITIES)}",
                loc=("query", "severity"),
            )
        stmt = stmt.where(Alert.severity == severity)
    if signature is not None:
        stmt = stmt.where(Alert.signature == signature)
    return list(session.scalars(stmt.order_by(Alert.id.desc()).limit(limit).offset(offset)).all())
