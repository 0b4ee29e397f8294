"""The dashboard's HTML pages and the plotly.js bundle they draw with.

Pages are thin shells: each fetches its JSON twin from the API and draws it with small static JS, so what the
browser shows is exactly what the API computed. Jinja2 autoescapes everything; the scripts build the DOM with
textContent, never innerHTML, so a run named `<img src=x onerror=…>` is shown as text.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any

import plotly
import yaml
from fastapi import APIRouter, Depends, Request
from fastapi import Path as PathParam
from fastapi.responses import FileResponse, HTMLResponse, Response
from fastapi.templating import Jinja2Templates
from pydantic import BaseModel, Field

from rl.yaml_load import YAMLBudgetError, load_yaml, syntax_error_text
from server.auth import require_token
from server.errors import InvalidInputError, NotFoundError
from server.schemas import ID_MAX, RunIdPath

WEB_DIR = Path(__file__).resolve().parent.parent.parent / "web"
TEMPLATES = Jinja2Templates(directory=str(WEB_DIR / "templates"))
PLOTLY_VERSION = plotly.__version__
PLOTLY_URL = f"/vendor/plotly-{PLOTLY_VERSION}.min.js"
# The bundle's URL carries the package version, so it can be cached for good and a new plotly gets a new URL.
IMMUTABLE = "public, max-age=31536000, immutable"
# Pages only talk to this origin; inline scripts are not needed, so none are allowed.
CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
    "connect-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'none'"
)

SweepIdPath = Annotated[int, PathParam(ge=1, le=ID_MAX, description="the sweep's id")]

router = APIRouter(include_in_schema=False)


class ConfigText(BaseModel):
    """A run config as the Submit page's editor holds it: YAML (or JSON, which is YAML too)."""

    text: str = Field(max_length=256 * 1024)


@lru_cache(maxsize=1)
def plotly_bundle_path() -> Path:
    """Where the installed plotly package keeps its bundled plotly.min.js."""
    path = Path(plotly.__file__).resolve().parent / "package_data" / "plotly.min.js"
    if not path.is_file():
        raise FileNotFoundError(f"the installed plotly package has no bundled plotly.min.js at {path.name}")
    return path


def _page(request: Request, template: str, title: str, **context: Any) -> HTMLResponse:
    response = TEMPLATES.TemplateResponse(
        request,
        template,
        {"title": title, "plotly_url": PLOTLY_URL, "page": template.removesuffix(".html"), **context},
    )
    response.headers["Content-Security-Policy"] = CSP
    response.headers["X-Content-Type-Options"] = "nosniff"
    response.headers["Cache-Control"] = "no-cache"
    return response


@router.get("/vendor/plotly-{version}.min.js")
def plotly_js(version: str) -> Response:
    """The plotly.js bundle from the installed plotly package, cached by the browser for a year."""
    if version != PLOTLY_VERSION:
        raise NotFoundError("plotly.js version", version)
    return FileResponse(
        plotly_bundle_path(), media_type="text/javascript", headers={"Cache-Control": IMMUTABLE}
    )


@router.get("/", response_class=HTMLResponse)
def runs_page(request: Request) -> HTMLResponse:
    """Runs: every run with status, progress, latest metrics and alerts; filter, sort, select to compare."""
    return _page(request, "runs.html", "Runs")


@router.get("/runs/{run_id}", response_class=HTMLResponse)
def run_page(request: Request, run_id: RunIdPath) -> HTMLResponse:
    """One run: live charts of every series, config, alerts, checkpoints, job events."""
    return _page(request, "run.html", f"Run {run_id}", run_id=run_id)


@router.get("/compare", response_class=HTMLResponse)
def compare_page(request: Request) -> HTMLResponse:
    """Compare: groups of seeds with their mean (or IQM) and 95% band, n, and time-to-threshold."""
    return _page(request, "compare.html", "Compare")


@router.get("/alerts", response_class=HTMLResponse)
def alerts_page(request: Request) -> HTMLResponse:
    """Alerts: every collapse alert, newest first."""
    return _page(request, "alerts.html", "Alerts")


@router.get("/queue", response_class=HTMLResponse)
def queue_page(request: Request) -> HTMLResponse:
    """Queue: jobs by state and workers with their last heartbeat."""
    return _page(request, "queue.html", "Queue")


@router.get("/sweeps", response_class=HTMLResponse)
def sweeps_page(request: Request) -> HTMLResponse:
    """Sweeps: every sweep with its state, progress and best score."""
    return _page(request, "sweeps.html", "Sweeps")


@router.get("/sweeps/{sweep_id}", response_class=HTMLResponse)
def sweep_page(request: Request, sweep_id: SweepIdPath) -> HTMLResponse:
    """One sweep: its points and trials, parallel coordinates, effects, importance, best point, cancel."""
    return _page(request, "sweep.html", f"Sweep {sweep_id}", sweep_id=sweep_id)


@router.get("/submit", response_class=HTMLResponse)
def submit_page(request: Request) -> HTMLResponse:
    """Submit: a form built from the run-config JSON Schema, or a JSON editor."""
    return _page(request, "submit.html", "Submit")


# Behind the write token like the submission it prepares: parsing costs CPU, and only a user who can submit
# has a reason to ask. The YAML budget bounds what one call can cost.
@router.post("/ui/parse-config", dependencies=[Depends(require_token)])
def parse_config_text(body: ConfigText) -> dict[str, Any]:
    """Parse the Submit editor's YAML into the mapping POST /api/jobs validates (the browser has no YAML parser)."""
    try:
        data = load_yaml(body.text)
    except YAMLBudgetError as exc:
        raise InvalidInputError(f"too much YAML for a run config: {exc}", loc=("body", "text")) from exc
    except yaml.YAMLError as exc:
        raise InvalidInputError(syntax_error_text(exc), loc=("body", "text")) from exc
    if not isinstance(data, dict):
        kind = "nothing" if data is None else type(data).__name__
        raise InvalidInputError(
            f"a run config must be a mapping (key: value lines), got {kind}", loc=("body", "text")
        )
    return data
