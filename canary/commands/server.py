"""`canary server`: the server alone, in the foreground."""

from __future__ import annotations

import argparse
import errno
import socket
from pathlib import Path

from canary.commands.token import data_dir
from canary.errors import CanaryError


def check_port_free(host: str, port: int) -> None:
    """Raise a clear error when `host:port` cannot be bound (taken, or not an address of this machine)."""
    if not 0 <= port <= 65535:
        raise CanaryError(f"--port must be between 0 and 65535, got {port}")
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise CanaryError(
                    f"port {port} on {host} is already in use (another Canary?); pick another with --port"
                ) from exc
            raise CanaryError(f"cannot bind {host}:{port}: {exc.strerror or exc}") from exc


def run(args: argparse.Namespace) -> int:
    from server.app import ProcessesError, check_processes, serve
    from server.auth import resolve_token
    from server.settings import Settings

    host = args.host or "127.0.0.1"
    directory: Path = data_dir(args.data)
    check_port_free(host, args.port)
    settings = Settings(host=host, port=args.port, data_dir=directory)
    processes = getattr(args, "processes", 1)
    try:
        check_processes(settings, processes)
    except ProcessesError as exc:
        raise CanaryError(str(exc)) from exc
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    token = resolve_token(settings.data_dir, settings.token)
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    several = f", {processes} processes" if processes > 1 else ""
    print(
        f"Canary server on http://{shown}:{args.port}/  (data in {directory}{several}; API token: {token})",
        flush=True,
    )
    serve(settings, processes=processes)
    return 0
