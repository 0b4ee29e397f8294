"""Metric ingest and series reads: `/api/runs/{id}/metrics`."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response, status
from starlette.concurrency import run_in_threadpool

from server import nonfinite
from server.auth import require_token
from server.db import Database
from server.deps import AfterStoreDep, DbDep, ReadSession, SettingsDep
from server.metrics import batch as batches
from server.metrics import series
from server.metrics.store import AfterStore, store_in_slices
from server.schemas import RunIdPath, errors

router = APIRouter(tags=["metrics"])

BATCH_SCHEMA: dict[str, Any] = {
    "type": "object",
    "description": (
        "A columnar batch: point i is (keys[key[i]], step[i], value[i], wall_time[i]). Values are numbers, "
        "null (NaN) or the strings 'NaN', 'inf', '-inf', 'Infinity', '-Infinity' in any case; wall_time "
        "(seconds since the epoch; absent or null) defaults to the server's clock. Key names are printable text (no control "
        "characters, no lone surrogates)."
    ),
    "required": ["keys", "key", "step", "value"],
    "additionalProperties": False,
    "properties": {
        "keys": {
            "type": "array",
            "maxItems": batches.MAX_KEYS_PER_BATCH,
            "uniqueItems": True,
            "items": {
                "type": "string",
                "minLength": 1,
                "maxLength": batches.MAX_KEY_LENGTH,
                "pattern": batches.KEY_PATTERN,
            },
        },
        "key": {"type": "array", "items": {"type": "integer", "minimum": 0}},
        "step": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": batches.MAX_STEP}},
        "value": {
            "type": "array",
            "items": {
                "anyOf": [
                    {"type": "number"},
                    {"type": "null"},
                    {"type": "string", "pattern": nonfinite.READ_PATTERN},
                ]
            },
        },
        "wall_time": {"type": ["array", "null"], "items": {"type": "number"}},
    },
    "example": {
        "keys": ["losses/qf_loss", "eval/return"],
        "key": [0, 1, 0],
        "step": [10, 10, 20],
        "value": [0.5, -150.2, "NaN"],
        "wall_time": [1.7e9, 1.7e9, 1.7e9],
    },
}


def _store(
    db: Database, run_id: int, body: bytes, slice_points: int, after_store: Sequence[AfterStore]
) -> int:
    """Parse outside the write lock (so writers parse in parallel), then store under it, a slice at a time."""
    batch = batches.parse_batch(body)
    return store_in_slices(
        db.write, run_id=run_id, batch=batch, slice_points=slice_points, after_store=after_store
    )


@router.post(
    "/api/runs/{run_id}/metrics",
    dependencies=[Depends(require_token)],
    summary="Log a batch of metric points (columnar, idempotent on run, key and step)",
    openapi_extra={
        "requestBody": {"required": True, "content": {"application/json": {"schema": BATCH_SCHEMA}}}
    },
    responses=errors(
        401,
        404,
        413,
        422,
        notes={
            404: "unknown run",
            422: "a bad point; the message names its index and field, and nothing was stored",
        },
    ),
)
async def post_metrics(
    run_id: RunIdPath, request: Request, db: DbDep, settings: SettingsDep, after_store: AfterStoreDep
) -> dict[str, int]:
    """Store a columnar batch of points for a run; answers how many points it accepted."""
    limit = settings.max_request_bytes
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise HTTPException(
            status.HTTP_413_CONTENT_TOO_LARGE, f"request body exceeds the limit of {limit} bytes"
        )
    body = bytearray()
    async for part in request.stream():
        body += part
        # Counted as read, not only as declared: a chunked upload has no Content-Length to trust.
        if len(body) > limit:
            raise HTTPException(
                status.HTTP_413_CONTENT_TOO_LARGE, f"request body exceeds the limit of {limit} bytes"
            )
    accepted = await run_in_threadpool(
        _store, db, run_id, bytes(body), settings.ingest_slice_points, after_store
    )
    return {"accepted": accepted}


def _json(content: Any) -> Response:
    """A JSON response for content whose non-finite numbers are already strings (so no walk is needed)."""
    return Response(nonfinite.dumps(content, separators=(",", ":")), media_type="application/json")


SERIES_EXAMPLE = {
    "run_id": 1,
    "key": "losses/qf_loss",
    "x": "step",
    "points": 3,
    "downsampled": True,
    "max_points": 2,
    "buckets": {
        "x": [10, 30],
        "step": [10, 30],
        "wall_time": [1.7e9, 1.7e9 + 2],
        "min": [0.5, 0.2],
        "max": [0.5, "Infinity"],
        "last": [0.5, 0.2],
        "count": [1, 2],
        "nan": [0, 0],
    },
}


@router.get(
    "/api/runs/{run_id}/metrics",
    summary="One metric series, downsampled to min/max/last buckets",
    response_class=Response,
    responses={
        200: {"content": {"application/json": {"example": SERIES_EXAMPLE}}},
        **errors(404, 422, notes={404: "unknown run or metric"}),
    },
)
def get_metrics(
    run_id: RunIdPath,
    session: ReadSession,
    key: Annotated[str, Query(min_length=1, max_length=batches.MAX_KEY_LENGTH, description="metric name")],
    x: Annotated[
        series.XAxis,
        Query(description="x axis; train_time is cumulative time/rollout_time + time/update_time"),
    ] = "step",
    max_points: Annotated[
        int | None,
        Query(ge=1, le=series.MAX_BUCKETS, description="bucket count; every point when omitted"),
    ] = None,
) -> Response:
    """A series as chart columns {x, step, wall_time, min, max, last, count, nan}, one entry per bucket."""
    return _json(series.series_view(session, run_id=run_id, key=key, x=x, max_points=max_points))


@router.get(
    "/api/runs/{run_id}/metrics/keys",
    summary="The metric series of a run, with their summaries",
    response_class=Response,
    responses=errors(404, 422, notes={404: "unknown run"}),
)
def get_metric_keys(run_id: RunIdPath, session: ReadSession) -> Response:
    """Every series of a run: count, first and last step, last value, extremes."""
    keys = series.list_keys(session, run_id=run_id)
    for entry in keys:
        for field in ("last_value", "min", "max"):
            entry[field] = nonfinite.spell_optional(entry[field])
    return _json({"run_id": run_id, "keys": keys})
