"""/api/runs: list and inspect runs; edit their name, tags and notes; create and finish SDK runs."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query, Response, status

from server.auth import require_token
from server.deps import ReadSession, SettingsDep, WriteSession
from server.errors import InvalidInputError
from server.models import utcnow
from server.routers.jobs import split_csv
from server.schemas import (
    ID_LIST_PATTERN,
    ID_MAX,
    Offset,
    RunCreate,
    RunCreated,
    RunFinish,
    RunIdPath,
    RunList,
    RunOut,
    RunPatch,
    csv_of,
    errors,
    json_response,
)
from server.services import runs as service
from server.settings import Settings

router = APIRouter(prefix="/api/runs", tags=["runs"], responses=errors(422))
UNKNOWN_RUN = {404: "unknown run"}


def _int_list(value: str | None, name: str) -> list[int] | None:
    parts = split_csv(value)
    if parts is None:
        return None
    # Plain decimal digits only, as ID_LIST_PATTERN says: int() would also take "+1", "1_0" and other scripts' digits.
    if not all(p.isascii() and p.isdigit() for p in parts):
        raise InvalidInputError(
            f"{name} must be comma-separated integers, got {value!r}", loc=("query", name)
        )
    ids = [int(p) for p in parts]
    for number in ids:
        if not 1 <= number <= ID_MAX:
            raise InvalidInputError(
                f"{name}: {number} is not an id (ids are 1 to 2**31 - 1)", loc=("query", name)
            )
    return ids


def _liveness(settings: Settings) -> dict[str, Any]:
    """What shows a silent script's run as crashed: the time now and the server's timeout."""
    return {"now": utcnow(), "crashed_after": settings.crashed_after_s}


@router.get("", response_model=RunList)
def list_runs(
    settings: SettingsDep,
    session: ReadSession,
    status: Annotated[
        str | None,
        Query(
            description="comma-separated statuses",
            json_schema_extra={"pattern": csv_of(service.RUN_STATUSES)},
        ),
    ] = None,
    group: str | None = None,
    tag: str | None = None,
    q: Annotated[str | None, Query(description="text searched in name, group, project, env and algo")] = None,
    algo: str | None = None,
    env: str | None = None,
    project: str | None = None,
    ids: Annotated[
        str | None,
        Query(description="comma-separated run ids", json_schema_extra={"pattern": ID_LIST_PATTERN}),
    ] = None,
    sort: Annotated[
        str,
        Query(
            description="field, '-' prefix for descending",
            json_schema_extra={"enum": [*service.SORTS, *(f"-{field}" for field in service.SORTS)]},
        ),
    ] = "-created_at",
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Offset = 0,
    config: Annotated[
        str | None,
        Query(
            description="comma-separated config paths (sac.batch_size): each run's config holds only these; "
            "blank: none of it; left out: all of it"
        ),
    ] = None,
    latest: Annotated[
        str | None,
        Query(
            description="comma-separated metric keys: each run's latest values of only these; blank: none; "
            "left out: every key"
        ),
    ] = None,
) -> Response:
    """Runs matching every given filter."""
    rows, total = service.list_runs(
        session,
        status=split_csv(status),
        group=group,
        tag=tag,
        q=q,
        algo=algo,
        env=env,
        project=project,
        ids=_int_list(ids, "ids"),
        sort=sort,
        limit=limit,
        offset=offset,
        config_paths=None if config is None else split_csv(config) or [],
        latest_keys=None if latest is None else split_csv(latest) or [],
        **_liveness(settings),
    )
    return json_response(RunList.model_validate({"runs": rows, "total": total}))


@router.get("/{run_id}", response_model=RunOut, responses=errors(404, notes=UNKNOWN_RUN))
def get_run(run_id: RunIdPath, settings: SettingsDep, session: ReadSession) -> Response:
    """One run with its config, status, summary and alert count."""
    return json_response(
        RunOut.model_validate(service.run_detail(session, run_id=run_id, **_liveness(settings)))
    )


@router.post(
    "", status_code=status.HTTP_201_CREATED, dependencies=[Depends(require_token)], responses=errors(401, 413)
)
def create_run(body: RunCreate, session: WriteSession) -> RunCreated:
    """Create a run logged from outside the queue."""
    run = service.create_run(
        session,
        project=body.project,
        name=body.name,
        group=body.group,
        config=body.config,
        tags=body.tags,
        source=body.source,
        now=utcnow(),
    )
    return RunCreated(id=run.id)


@router.post(
    "/{run_id}/finish",
    dependencies=[Depends(require_token)],
    response_model=RunOut,
    responses=errors(401, 404, 413, notes=UNKNOWN_RUN),
)
def finish_run(run_id: RunIdPath, body: RunFinish, settings: SettingsDep, session: WriteSession) -> Response:
    """Mark an SDK run finished with its final status and summary."""
    service.finish_run(
        session, run_id=run_id, status=body.status, summary=body.summary, error=body.error, now=utcnow()
    )
    return json_response(
        RunOut.model_validate(service.run_detail(session, run_id=run_id, **_liveness(settings)))
    )


@router.patch(
    "/{run_id}",
    dependencies=[Depends(require_token)],
    response_model=RunOut,
    responses=errors(401, 404, 413, notes=UNKNOWN_RUN),
)
def edit_run(run_id: RunIdPath, body: RunPatch, settings: SettingsDep, session: WriteSession) -> Response:
    """Rename a run, set its tags or write its notes; only the fields sent change."""
    service.edit_run(session, run_id=run_id, changes=body.model_dump(include=body.model_fields_set))
    return json_response(
        RunOut.model_validate(service.run_detail(session, run_id=run_id, **_liveness(settings)))
    )
