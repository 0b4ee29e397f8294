"""`python -m server [--host H] [--port P] [--data DIR] [--processes N]`: the server alone, in the foreground."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from server.app import ProcessesError, check_processes, serve
from server.settings import Settings


def main(argv: list[str] | None = None) -> None:
    """Parse the flags, fold them over CANARY_* settings, and serve."""
    parser = argparse.ArgumentParser(prog="python -m server", description="the Canary server")
    parser.add_argument("--host", default=None, help="bind address (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=None, help="port (default 8000)")
    parser.add_argument("--data", default=None, help="data directory (default ./canary-data)")
    parser.add_argument(
        "--processes",
        type=int,
        default=1,
        help="server processes sharing the port (default 1; more than 1 needs PostgreSQL)",
    )
    args = parser.parse_args(argv)
    overrides: dict[str, Any] = {}
    if args.host is not None:
        overrides["host"] = args.host
    if args.port is not None:
        overrides["port"] = args.port
    if args.data is not None:
        overrides["data_dir"] = Path(args.data)
    settings = Settings(**overrides)
    try:
        check_processes(settings, args.processes)
    except ProcessesError as exc:
        parser.error(str(exc))
    serve(settings, processes=args.processes)


if __name__ == "__main__":
    main()
