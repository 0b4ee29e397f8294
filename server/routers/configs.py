"""/api/configs: the example run configs in the repository's configs/ folder, for the Submit page to start from."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Depends
from fastapi import Path as PathParam

from server.schemas import ConfigFile, ConfigList, errors
from server.services import configs as service

router = APIRouter(prefix="/api/configs", tags=["configs"])


def configs_dir() -> Path:
    """The folder configs are read from (a dependency, so a test can point it elsewhere)."""
    return service.REPO_CONFIGS


ConfigsDir = Annotated[Path, Depends(configs_dir)]


@router.get("", response_model=ConfigList)
def list_configs(directory: ConfigsDir) -> ConfigList:
    """Every config file there, with its algo, env and what its opening comment says."""
    return ConfigList.model_validate({"configs": service.list_configs(directory=directory)})


@router.get(
    "/{name}",
    response_model=ConfigFile,
    responses=errors(404, 422, notes={404: "no config file of that name"}),
)
def get_config(
    name: Annotated[
        str,
        PathParam(
            description="a file name, e.g. pendulum_sac.yaml",
            json_schema_extra={"pattern": service.CONFIG_NAME},
        ),
    ],
    directory: ConfigsDir,
) -> ConfigFile:
    """One config: its YAML as written (comments kept) and the mapping it holds, ready for POST /api/jobs."""
    return ConfigFile.model_validate(service.read_config(directory=directory, name=name))
