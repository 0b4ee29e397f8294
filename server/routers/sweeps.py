"""/api/sweeps: submit a sweep (JSON or YAML), list them, one with its points and trials, cancel; its schema."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends, Path, Query, Request, Response, status
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError
from sqlalchemy.orm import Session

from rl.sweep_spec import sweep_json_schema
from server.auth import require_token
from server.deps import ReadSession, SettingsDep, WriteSession
from server.models import utcnow
from server.schemas import ID_MAX, Offset, errors, json_response
from server.services import configs as configs_service
from server.services import sweeps as service
from server.sweeps.driver import SweepDriver
from server.sweeps.schemas import SweepDetail, SweepList

router = APIRouter(prefix="/api/sweeps", tags=["sweeps"], responses=errors(422))
schema_router = APIRouter(prefix="/api/schema", tags=["schema"])
Authorized = [Depends(require_token)]
SweepIdPath = Annotated[int, Path(ge=1, le=ID_MAX, description="the sweep's id")]
UNKNOWN_SWEEP = {404: "unknown sweep"}
YAML_TYPES = ("application/yaml", "application/x-yaml", "text/yaml", "text/x-yaml", "text/plain")
SPEC_BODY: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "description": "a sweep spec as JSON, or as YAML text (the file `canary sweep` reads)",
        "content": {
            "application/json": {"schema": {"$ref": "#/components/schemas/SweepSpec"}},
            **{kind: {"schema": {"type": "string"}} for kind in YAML_TYPES},
        },
    }
}


def get_driver(request: Request) -> SweepDriver:
    """The app's sweep driver."""
    driver: SweepDriver = request.app.state.sweeps
    return driver


DriverDep = Annotated[SweepDriver, Depends(get_driver)]


def _refused(exc: ValidationError) -> RequestValidationError:
    """A spec's problems as the API's 422, each located in the body."""
    return RequestValidationError(
        [{**e, "loc": ("body", *e["loc"])} for e in exc.errors(include_url=False, include_context=False)]
    )


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    dependencies=Authorized,
    response_model=SweepDetail,
    responses=errors(401, 413),
    openapi_extra=SPEC_BODY,
)
def create_sweep(
    body: Annotated[Any, Body(include_in_schema=False)],
    settings: SettingsDep,
    session: WriteSession,
    driver: DriverDep,
) -> Response:
    """Check a sweep spec whole (422 naming each bad field, value or budget), store it and queue its first points."""
    data = service.read_spec_text(body) if isinstance(body, bytes) else body
    try:
        sweep = service.create_sweep(
            session,
            driver=driver,
            body=data,
            settings=settings,
            now=utcnow(),
            configs_dir=configs_service.REPO_CONFIGS,
        )
    except ValidationError as exc:
        raise _refused(exc) from exc
    return _detail(session, driver, sweep.id, status_code=status.HTTP_201_CREATED)


@router.get("", response_model=SweepList)
def list_sweeps(
    session: ReadSession,
    driver: DriverDep,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Offset = 0,
) -> Response:
    """Sweeps, newest first, with their counts and best score so far."""
    rows, total = service.list_sweeps(session, driver=driver, limit=limit, offset=offset)
    return json_response(SweepList.model_validate({"sweeps": rows, "total": total}))


@router.get("/{sweep_id}", response_model=SweepDetail, responses=errors(404, notes=UNKNOWN_SWEEP))
def get_sweep(sweep_id: SweepIdPath, session: ReadSession, driver: DriverDep) -> Response:
    """One sweep: spec, state, points with their trials, metric with interval, reasons, best point, importance."""
    return _detail(session, driver, sweep_id)


@router.post(
    "/{sweep_id}/cancel",
    dependencies=Authorized,
    response_model=SweepDetail,
    responses=errors(401, 404, 409, notes={**UNKNOWN_SWEEP, 409: "the sweep has ended already"}),
)
def cancel_sweep(sweep_id: SweepIdPath, session: WriteSession, driver: DriverDep) -> Response:
    """Cancel a running sweep: its unfinished trials are cancelled (what they logged is kept)."""
    service.cancel_sweep(session, driver=driver, sweep_id=sweep_id, now=utcnow())
    return _detail(session, driver, sweep_id)


def _detail(session: Session, driver: SweepDriver, sweep_id: int, *, status_code: int = 200) -> Response:
    answer = SweepDetail.model_validate(service.sweep_detail(session, driver=driver, sweep_id=sweep_id))
    return json_response(answer, status_code=status_code)


@schema_router.get("/sweep-spec")
def sweep_spec_schema() -> dict[str, Any]:
    """The JSON Schema of a sweep spec."""
    return sweep_json_schema()
