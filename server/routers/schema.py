"""GET /api/schema/run-config: the run config's JSON Schema (the Submit form is built from it)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from rl.config import config_json_schema

router = APIRouter(prefix="/api/schema", tags=["schema"])


@router.get("/run-config")
def run_config_schema() -> dict[str, Any]:
    """The JSON Schema of a run config."""
    return config_json_schema()
