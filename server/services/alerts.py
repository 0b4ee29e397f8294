"""Alert reads: every run's, or one run's, with the run's name (the collapse watch in server/collapse.py writes them)."""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from rl.collapse import INFRASTRUCTURE
from server.errors import InvalidInputError
from server.models import Alert, Run
from server.services.runs import get_run

SEVERITIES = ("info", "warning", "critical")


def _row(alert: Alert, run_name: str | None) -> dict[str, Any]:
    return {
        **{c.key: getattr(alert, c.key) for c in Alert.__table__.columns},
        "run_name": run_name,
        "key": (alert.evidence or {}).get("key"),
        "infrastructure": alert.signature in INFRASTRUCTURE,
    }


def list_alerts(
    session: Session,
    *,
    run_id: int | None = None,
    severity: str | None = None,
    signature: str | None = None,
    after_id: int | None = None,
    newest_first: bool = True,
    limit: int = 200,
    offset: int = 0,
) -> list[dict[str, Any]]:
    """Alerts (newest first, or oldest first after an id), optionally of one run, severity or signature."""
    stmt = select(Alert, Run.name).join(Run, Run.id == Alert.run_id)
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
    if after_id is not None:
        stmt = stmt.where(Alert.id > after_id)
    order = Alert.id.desc() if newest_first else Alert.id
    rows = session.execute(stmt.order_by(order).limit(limit).offset(offset)).all()
    return [_row(alert, name) for alert, name in rows]
