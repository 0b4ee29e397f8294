"""`canary token [--data DIR]`: print the API token of a data directory; also where other commands find one.

Without --data it is the token of the running `canary up` (see canary/commands/up_state.py), else that of
./canary-data.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from canary.client import CanaryClient
from canary.commands.up_state import DEFAULT_DATA_DIR, find_state, resolve_server
from canary.errors import CanaryError

TOKEN_FILE = "token"


def data_dir(value: str | None) -> Path:
    """The data directory a command means: the flag, else CANARY_DATA_DIR, else ./canary-data."""
    return Path(value or os.environ.get("CANARY_DATA_DIR") or DEFAULT_DATA_DIR).expanduser()


def read_token(directory: Path) -> str | None:
    """The token stored in a data directory, or None when there is none yet."""
    try:
        token = (directory / TOKEN_FILE).read_text().strip()
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise CanaryError(f"cannot read the token in {directory}: {exc}") from exc
    return token or None


def local_token(data: str | None = None) -> str | None:
    """The token in the data directory a command means: the live `canary up`'s, else ./canary-data's."""
    state = find_state(data)
    found = read_token(state.data_dir) if state is not None else None
    return found or read_token(data_dir(data))


def resolve_token(explicit: str | None) -> str | None:
    """The token to send: --token, else CANARY_TOKEN, else the one in the data dir of `canary up`."""
    if explicit:
        return explicit
    if os.environ.get("CANARY_TOKEN"):
        return os.environ["CANARY_TOKEN"]
    return local_token()


def connect(args: argparse.Namespace, *, need_token: bool = True) -> CanaryClient:
    """A client for the command's --server and --token (else what `canary up` left), with a clear error
    when no token can be found."""
    token = resolve_token(getattr(args, "token", None))
    if need_token and not token:
        raise CanaryError(
            "no API token: pass --token, set CANARY_TOKEN, start the server with `canary up`, or run from "
            "the directory holding canary-data (`canary token` prints it)"
        )
    return CanaryClient(resolve_server(getattr(args, "server", None)), token)


def run(args: argparse.Namespace) -> int:
    directory = data_dir(args.data)
    token = os.environ.get("CANARY_TOKEN") if args.data is None and os.environ.get("CANARY_TOKEN") else None
    token = token or local_token(args.data)
    if token is None:
        if not directory.is_dir():
            unnamed = (
                "" if args.data or os.environ.get("CANARY_DATA_DIR") else " and no `canary up` is running"
            )
            raise CanaryError(
                f"no data directory at {directory}{unnamed}: start the server once (canary up) to create it, "
                "or name its directory with --data"
            )
        raise CanaryError(f"no token in {directory}: start the server once (canary up) to create one")
    print(token)
    return 0
