"""Where `canary up` says it runs, so `canary token`, `submit`, `status` and the rest find it without flags.

`canary up` writes a small JSON file, `{"url", "data_dir", "pid"}`, into its data directory (`server.json`)
and into the user's config directory (`up.json`), and removes both when it stops. A command given no
`--server` or `--data` (nor CANARY_SERVER, CANARY_DATA_DIR) looks for a live one: the default data
directory's first (`./canary-data`), then the user's. Flags and environment variables always win. The token
is never written here: it stays in the data directory's `token` file, where `canary token` reads it.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

DEFAULT_SERVER = "http://127.0.0.1:8000"
DEFAULT_DATA_DIR = "canary-data"
STATE_FILE = "server.json"  # in the data directory
USER_STATE_FILE = "up.json"  # in the user's config directory


def user_config_dir() -> Path:
    """Canary's directory in the user's config: CANARY_CONFIG_DIR, else $XDG_CONFIG_HOME/canary, else ~/.config."""
    if os.environ.get("CANARY_CONFIG_DIR"):
        return Path(os.environ["CANARY_CONFIG_DIR"]).expanduser()
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path("~/.config").expanduser())
    return Path(base) / "canary"


@dataclass(frozen=True)
class UpState:
    """A running `canary up`: its dashboard and API URL, its data directory and its process id."""

    url: str
    data_dir: Path
    pid: int

    def alive(self) -> bool:
        """Whether the process that wrote this is still running (a kill -9 leaves its file behind)."""
        try:
            os.kill(self.pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:  # someone else's process by that id: still running
            return True
        return True

    def paths(self) -> list[Path]:
        """The files this state is written to."""
        return [self.data_dir / STATE_FILE, user_config_dir() / USER_STATE_FILE]


def read_state(path: Path) -> UpState | None:
    """The state in one file, or None when it is missing or not one we wrote."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        state = UpState(url=str(data["url"]), data_dir=Path(data["data_dir"]), pid=int(data["pid"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return state


def write_state(state: UpState) -> list[str]:
    """Write the state where the other commands look; returns a warning per place it could not be written."""
    text = json.dumps({"url": state.url, "data_dir": str(state.data_dir), "pid": state.pid}) + "\n"
    problems = []
    for path in state.paths():
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            partial = path.with_name(f".{path.name}.{state.pid}")
            partial.write_text(text, encoding="utf-8")
            partial.replace(path)  # readers never see half a file
        except OSError as exc:
            problems.append(f"could not record where Canary runs in {path}: {exc}")
    return problems


def clear_state(state: UpState) -> None:
    """Remove the state files that still name this process (a later `canary up` may have replaced one)."""
    for path in state.paths():
        found = read_state(path)
        if found is not None and found.pid == state.pid:
            path.unlink(missing_ok=True)


def find_state(data: str | None = None) -> UpState | None:
    """The live `canary up` a command means: the one on `data` (or CANARY_DATA_DIR) when given, else the one
    on ./canary-data, else the user's latest; None when none is running."""
    named = data or os.environ.get("CANARY_DATA_DIR")
    places = (
        [Path(named).expanduser() / STATE_FILE]
        if named
        else [Path(DEFAULT_DATA_DIR) / STATE_FILE, user_config_dir() / USER_STATE_FILE]
    )
    for path in places:
        state = read_state(path)
        if state is not None and state.alive():
            return state
    return None


def resolve_server(explicit: str | None) -> str:
    """The server a command talks to: --server, else CANARY_SERVER, else the live `canary up`'s, else the default."""
    if explicit:
        return explicit
    if os.environ.get("CANARY_SERVER"):
        return os.environ["CANARY_SERVER"]
    state = find_state()
    return state.url if state is not None else DEFAULT_SERVER
