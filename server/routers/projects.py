"""/api/projects: the projects runs are filed under (the Runs page's project selector)."""

from __future__ import annotations

from fastapi import APIRouter

from server.deps import ReadSession
from server.schemas import ProjectList
from server.services import runs as service

router = APIRouter(prefix="/api/projects", tags=["runs"])


@router.get("", response_model=ProjectList)
def list_projects(session: ReadSession) -> ProjectList:
    """Every project that holds a run, with its run count; GET /api/runs?project=NAME lists its runs."""
    return ProjectList.model_validate({"projects": service.projects(session)})
