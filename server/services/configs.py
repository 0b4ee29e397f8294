"""Run configs kept as files (the repository's configs/ folder): the Submit page lists them and starts from one.

A config is asked for by its file name alone, and a name is never joined to a path: it is looked up among the
regular files directly inside the folder (a symlink that leads out of it is not one), so no request reads
anything else. A name that cannot be a config file's (`../x`, `.env`, `a/b`) is refused as such.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from rl.yaml_load import YAMLBudgetError, load_yaml
from server.errors import InvalidInputError, NotFoundError

# The folder a checkout of Canary ships its example configs in (README, demo). An installed package has none.
REPO_CONFIGS = Path(__file__).resolve().parent.parent.parent / "configs"
# A file name: no separator, no leading dot, a YAML suffix. The route's OpenAPI pattern says the same, and it
# is read as Python reads it (`$` may stand before a final newline): such a name is simply not found.
CONFIG_NAME = r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,99}\.ya?ml$"
MAX_CONFIG_BYTES = 256 * 1024


def _files(directory: Path) -> dict[str, Path]:
    """The config files directly inside `directory` by name, each resolved to a file that is really there."""
    if not directory.is_dir():
        return {}
    root = directory.resolve()
    found: dict[str, Path] = {}
    for path in sorted(root.iterdir()):
        if not re.fullmatch(CONFIG_NAME, path.name):
            continue  # only names a request can ask for
        real = path.resolve()
        if real.parent == root and real.is_file():
            found[path.name] = real
    return found


def _description(text: str) -> str:
    """The comment block a config file opens with, as one line of prose."""
    lines = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        lines.append(line.lstrip("#").strip())
    return " ".join(line for line in lines if line)


def _parse(name: str, text: str) -> dict[str, Any]:
    try:
        data = load_yaml(text)
    except (YAMLBudgetError, yaml.YAMLError) as exc:
        raise InvalidInputError(f"config {name} is not valid YAML: {exc}", loc=("path", "name")) from exc
    if not isinstance(data, dict):
        raise InvalidInputError(f"config {name} is not a mapping of run-config fields", loc=("path", "name"))
    return data


def _summary(name: str, text: str, config: dict[str, Any]) -> dict[str, Any]:
    env = config.get("env")
    env_id = env.get("id") if isinstance(env, dict) else None
    algo = config.get("algo")
    return {
        "name": name,
        "algo": algo if isinstance(algo, str) else None,
        "env_id": env_id if isinstance(env_id, str) else None,
        "description": _description(text),
    }


def _read(path: Path) -> str:
    if path.stat().st_size > MAX_CONFIG_BYTES:
        raise InvalidInputError(
            f"config {path.name} is over {MAX_CONFIG_BYTES // 1024} KiB, more than a run config needs",
            loc=("path", "name"),
        )
    return path.read_text(encoding="utf-8", errors="replace")


def list_configs(*, directory: Path) -> list[dict[str, Any]]:
    """Every run config in `directory` with its algo, env and opening comment.

    A run config names its `algo`; other YAML kept there (a sweep spec, with `base` and `parameters`) is not
    one to start a run from, and a file that does not parse is left out too (asking for it by name says why).
    """
    out = []
    for name, path in _files(directory).items():
        try:
            text = _read(path)
            config = _parse(name, text)
        except InvalidInputError:
            continue
        if "algo" in config:
            out.append(_summary(name, text, config))
    return out


def read_config(*, directory: Path, name: str) -> dict[str, Any]:
    """One config file: its text as written (comments kept) and the mapping it holds."""
    if not re.match(CONFIG_NAME, name):
        raise InvalidInputError(
            f"{name[:80]!r} is not a config file name: a name like pendulum_sac.yaml, without folders",
            loc=("path", "name"),
        )
    path = _files(directory).get(name)
    if path is None:
        raise NotFoundError("config", name)
    text = _read(path)
    config = _parse(name, text)
    return {**_summary(name, text, config), "text": text, "config": config}
