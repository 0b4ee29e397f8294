"""`python -m server [--host H] [--port P] [--data DIR]`: the server alone, in the foreground."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from server.app import serve
from server.settings import Settings


def main(argv: list[str] | None = None) -> None:
    """Parse the flags, fold them over CANARY_* settings, and serve."""
    parser = argparse.ArgumentParser(prog="python -m server", description="the Canary server")
    parser.add_argument("--host", default=None, help="bind address (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=None, help="port (default 8000)")
    parser.add_argument("--data", default=None, help="data directory (default ./canary-data)")
    args = parser.parse_args(argv)
    overrides: dict[str, Any] = {}
    if args.host is not None:
        overrides["host"] = args.host
    if args.port is not None:
        overrides["port"] = args.port
    if args.data is not None:
        overrides["data_dir"] = Path(args.data)
    serve(Settings(**overrides))


if __name__ == "__main__":
    main()
