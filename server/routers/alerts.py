"""/api/alerts and /api/runs/{id}/alerts: collapse alerts with their evidence and advice; /api/alerts/stream live."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import Annotated, Any

from fastapi import APIRouter, Header, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import StreamingResponse

from server.db import Database
from server.deps import CollapseDep, DbDep, ReadSession
from server.schemas import ID_MAX, AlertOut, Offset, RunIdPath, RunIdQuery, errors, json_response
from server.services import alerts as service
from server.services.runs import get_run

router = APIRouter(prefix="/api", tags=["alerts"], responses=errors(404, 422, notes={404: "unknown run"}))

# Checked by the service (which words the 422); the schema says the same.
Severity = Annotated[
    str | None,
    Query(description="only alerts of this severity", json_schema_extra={"enum": list(service.SEVERITIES)}),
]

STREAM_POLL_S = 0.25
KEEPALIVE_S = 15.0


@router.get("/alerts", response_model=list[AlertOut])
def list_alerts(
    session: ReadSession,
    run_id: RunIdQuery = None,
    severity: Severity = None,
    signature: str | None = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 200,
    offset: Offset = 0,
) -> Response:
    """Alerts of every run, newest first, each with its run's name."""
    alerts = service.list_alerts(
        session, run_id=run_id, severity=severity, signature=signature, limit=limit, offset=offset
    )
    return json_response([AlertOut.model_validate(a) for a in alerts])


def _sse(event: str, alert: dict[str, Any]) -> bytes:
    # The JSON GET /api/alerts answers (AlertOut), so a replayed alert and a live one read alike.
    data = AlertOut.model_validate(alert).model_dump_json()
    return f"id: {alert['id']}\nevent: {event}\ndata: {data}\n\n".encode()


# Each event of the stream, as OpenAPI 3.1 describes a text/event-stream body: its fields, and the JSON
# its data holds.
ALERT_EVENT_SCHEMA: dict[str, Any] = {
    "type": "object",
    "required": ["id", "event", "data"],
    "properties": {
        "id": {
            "type": "string",
            "pattern": "^[0-9]+$",
            "description": "the alert's id (send it as Last-Event-ID)",
        },
        "event": {"enum": ["alert.raised", "alert.escalated"]},
        "data": {
            "type": "string",
            "contentMediaType": "application/json",
            "contentSchema": {"$ref": "#/components/schemas/AlertOut"},
        },
    },
}


@router.get(
    "/alerts/stream",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {"schema": ALERT_EVENT_SCHEMA}}}},
)
async def stream_alerts(
    request: Request,
    watch: CollapseDep,
    db: DbDep,
    run_id: RunIdQuery = None,
    after_id: Annotated[
        int | None, Query(ge=0, le=ID_MAX, description="first replay stored alerts with a larger id")
    ] = None,
    max_events: Annotated[
        int | None, Query(ge=1, description="end the stream after this many events")
    ] = None,
    last_event_id: Annotated[str | None, Header()] = None,
) -> StreamingResponse:
    """Server-sent events: `alert.raised` and `alert.escalated`, each with the alert as JSON data.

    With `after_id` (or the Last-Event-ID header a reconnecting client sends) the stored alerts after that
    id come first; then every alert as it is committed.
    """
    resumed = (last_event_id or "").strip()
    if after_id is None and resumed.isascii() and resumed.isdigit():
        after_id = min(int(resumed), ID_MAX) if len(resumed) <= 18 else ID_MAX  # no stored id is larger
    if run_id is not None:
        # Checked before the stream starts: once it has, an error can no longer be a 404.
        await run_in_threadpool(_check_run, db, run_id)

    def stored() -> list[dict[str, Any]]:
        with db.read() as session:
            return service.list_alerts(
                session, run_id=run_id, after_id=after_id, newest_first=False, limit=1000
            )

    async def events() -> AsyncIterator[bytes]:
        sent = 0
        with watch.hub.subscribe() as inbox:
            # Subscribed: nothing committed from here on is missed. Said at once, before the replay's read,
            # so a client (or a proxy) hears from the stream without waiting on the database.
            yield b": connected\n\n"
            seen: set[int] = set()
            if after_id is not None:
                for alert in await run_in_threadpool(stored):
                    seen.add(alert["id"])
                    yield _sse("alert.escalated" if alert.get("updated_at") else "alert.raised", alert)
                    sent += 1
                    if max_events is not None and sent >= max_events:
                        return
            idle = 0.0
            while not await request.is_disconnected():
                batch = watch.hub.drain(inbox)
                for item in batch:
                    alert = item["alert"]
                    if run_id is not None and alert["run_id"] != run_id:
                        continue
                    if item["event"] == "alert.raised" and alert["id"] in seen:
                        continue  # replayed from the database already
                    yield _sse(item["event"], alert)
                    sent += 1
                    if max_events is not None and sent >= max_events:
                        return
                if batch:
                    idle = 0.0
                await asyncio.sleep(STREAM_POLL_S)
                idle += STREAM_POLL_S
                if idle >= KEEPALIVE_S:
                    idle = 0.0
                    yield b": keepalive\n\n"

    headers = {"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
    return StreamingResponse(events(), media_type="text/event-stream", headers=headers)


def _check_run(db: Database, run_id: int) -> None:
    with db.read() as session:
        get_run(session, run_id)


@router.get("/runs/{run_id}/alerts", response_model=list[AlertOut])
def list_run_alerts(
    run_id: RunIdPath,
    session: ReadSession,
    severity: Severity = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 200,
    offset: Offset = 0,
) -> Response:
    """One run's alerts, newest first."""
    alerts = service.list_alerts(session, run_id=run_id, severity=severity, limit=limit, offset=offset)
    return json_response([AlertOut.model_validate(a) for a in alerts])
