"""Seed-aggregated comparisons of runs: `GET /api/compare` (JSON, or CSV with `format=csv`)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Query
from fastapi.responses import Response

from server.compare import CompareInputError
from server.deps import ReadSession, SettingsDep
from server.errors import InvalidInputError
from server.metrics.series import X_AXES
from server.models import utcnow
from server.schemas import ID_MAX, NOT_BLANK, csv_pattern, decimal_at_most, errors
from server.services import compare_service

router = APIRouter(tags=["compare"])

# The values parse_query accepts, stated in the schema; parse_query still checks them, with messages that
# say which values would do (FastAPI's own would not).
RUN_IDS_PATTERN = csv_pattern(f"0+|{decimal_at_most(ID_MAX)}")


def _one_of(*values: str) -> dict[str, Any]:
    return {"enum": list(values)}


@router.get(
    "/api/compare",
    response_model=None,
    responses={
        200: {"content": {"application/json": {}, "text/csv": {"schema": {"type": "string"}}}},
        **errors(404, 422, notes={404: "an unknown run id, or no run matches the filters"}),
    },
)
def get_compare(
    settings: SettingsDep,
    session: ReadSession,
    metric: str | None = Query(
        None,
        description=(
            "the metric to compare, e.g. eval/return; default: one every compared run logs, returns first "
            "(eval/return, rollout/ep_rew_mean, charts/episodic_return, …)"
        ),
        json_schema_extra={"pattern": NOT_BLANK},
    ),
    run_ids: str | None = Query(
        None,
        description="comma-separated run ids; or use the filters below",
        json_schema_extra={"pattern": RUN_IDS_PATTERN},
    ),
    group: str | None = Query(None, description="filter: runs of this group"),
    tag: str | None = Query(None, description="filter: runs with this tag"),
    status: str | None = Query(None, description="filter: comma-separated run statuses"),
    include: str | None = Query(
        None,
        description=(
            "comma-separated statuses compared beside succeeded (stopped, running, …), or all; "
            "by default only succeeded runs are compared and the others are listed as left out"
        ),
    ),
    group_by: str | None = Query(
        None,
        description=(
            "comma-separated config paths (algo, env.id, sac.batch_size); default: the config fields that "
            "differ between the compared runs (seed aside), or the run groups where each holds one config"
        ),
    ),
    x: str = Query(
        "step",
        description="step | train_time (rollout + update seconds) | wall_time",
        json_schema_extra=_one_of(*X_AXES),
    ),
    center: str = Query(
        "mean", description="mean | iqm", json_schema_extra=_one_of(*compare_service.CENTERS)
    ),
    band: str | None = Query(
        None,
        description="t95 | bootstrap95 | none; default (absent or empty) t95 for mean, bootstrap95 for iqm",
        json_schema_extra=_one_of(*compare_service.BANDS, ""),
    ),
    points: int = Query(
        200,
        description="grid points per group",
        json_schema_extra={"minimum": 2, "maximum": compare_service.MAX_POINTS},
    ),
    threshold: float | None = Query(None, description="time-to-threshold: the value the metric must reach"),
    direction: str = Query(
        "above",
        description="above (>= threshold) | below (<= threshold)",
        json_schema_extra=_one_of("above", "below"),
    ),
    traces: bool = Query(False, description="also return each run's curve on its group's grid"),
    resamples: int = Query(
        2000,
        description="bootstrap resamples",
        json_schema_extra={"minimum": 200, "maximum": 50_000},  # the bounds parse_query holds it to
    ),
    format: str = Query("json", description="json | csv", json_schema_extra=_one_of("json", "csv")),
) -> dict[str, Any] | Response:
    """Groups of runs → per group the x grid, centre, 95% band, n per point and the method used.

    A bootstrap over more than the server's compare_max_cost (resamples × runs × points) is refused (422).
    """
    if format not in ("json", "csv"):
        raise InvalidInputError(f"format={format!r} is unknown; use json or csv", loc=("query", "format"))
    query = compare_service.parse_query(
        metric=metric,
        run_ids=run_ids,
        group=group,
        tag=tag,
        status=status,
        group_by=group_by,
        x=x,
        center=center,
        band=band,
        points=points,
        threshold=threshold,
        direction=direction,
        traces=traces,
        resamples=resamples,
        include=include,
    )
    try:
        answer = compare_service.compare_runs(
            session,
            query=query,
            max_cost=settings.compare_max_cost,
            now=utcnow(),
            crashed_after=settings.crashed_after_s,
        )
    except CompareInputError as exc:
        raise InvalidInputError(str(exc), loc=("query",)) from exc
    if format == "csv":
        return Response(
            compare_service.to_csv(answer),
            media_type="text/csv; charset=utf-8",
            headers={"Content-Disposition": 'attachment; filename="compare.csv"'},
        )
    return answer
