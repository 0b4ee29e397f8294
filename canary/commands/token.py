"""`canary token [--data DIR]`: print the API token of a data directory; also where other commands find one."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from canary.client import CanaryClient
from canary.errors import CanaryError

TOKEN_FILE = "token"


def data_dir(value: str | None) -> Path:
    """The data directory a command means: the flag, else CANARY_DATA_DIR, else ./canary-data."""
    return Path(value or os.environ.get("CANARY_DATA_DIR") or "canary-data").expanduser()


def read_token(directory: Path) -> str | None:
    """The token stored in a data directory, or None when there is none yet."""
    try:
        token = (directory / TOKEN_FILE).read_text().strip()
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise CanaryError(f"cannot read the token in {directory}: {exc}") from exc
    return token or None


def resolve_token(explicit: str | None) -> str | None:
    """The token to send: --token, else CANARY_TOKEN, else the one `canary up` left in the local data dir."""
    if explicit:
        return explicit
    if os.environ.get("CANARY_TOKEN"):
        return os.environ["CANARY_TOKEN"]
    return read_token(data_dir(None))


def connect(args: argparse.Namespace, *, need_token: bool = True) -> CanaryClient:
    """A client for the command's --server and --token, with a clear error when no token can be found."""
    token = resolve_token(getattr(args, "token", None))
    if need_token and not token:
        raise CanaryError(
            "no API token: pass --token, set CANARY_TOKEN, or run from the directory holding canary-data "
            "(`canary token` prints it)"
        )
    return CanaryClient(args.server, token)


def run(args: argparse.Namespace) -> int:
    directory = data_dir(args.data)
    token = os.environ.get("CANARY_TOKEN") if args.data is None and os.environ.get("CANARY_TOKEN") else None
    token = token or read_token(directory)
    if token is None:
        if not directory.is_dir():
            raise CanaryError(
                f"no data directory at {directory}: start the server once (canary up) to create it"
            )
        raise CanaryError(f"no token in {directory}: start the server once (canary up) to create one")
    print(token)
    return 0
