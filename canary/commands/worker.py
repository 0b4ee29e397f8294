"""`canary worker`: one worker that claims jobs from a server and trains each in a child process or on Ray.

The worker itself is the program `python -m workers` (workers/__main__.py, the same flags). This command
checks what it can say in one line first (the flags, the token, whether the server answers), then becomes
that program (exec, so the process, its pid, its signals and its exit code are the worker's), with the
token in CANARY_TOKEN rather than on the command line, where `ps` would show it.
"""

from __future__ import annotations

import argparse
import os
import sys

from canary.commands.token import connect
from canary.errors import CanaryError, ServerUnavailable


def worker_argv(args: argparse.Namespace) -> list[str]:
    """The `python -m workers` command line for this command's flags (all but the token)."""
    argv = [sys.executable, "-m", "workers", "--server", args.server, "--executor", args.executor]
    argv += ["--poll", repr(args.poll)]
    if args.max_jobs is not None:
        argv += ["--max-jobs", str(args.max_jobs)]
    if args.burst:
        argv.append("--burst")
    if args.name is not None:
        argv += ["--name", args.name]
    if args.ray_address is not None:
        argv += ["--ray-address", args.ray_address]
    if args.artifact_dir is not None:
        argv += ["--artifact-dir", args.artifact_dir]
    return argv


def run(args: argparse.Namespace) -> int:
    """Check the flags, the token and the server, then run the worker in this process's place."""
    if args.max_jobs is not None and args.max_jobs < 1:
        raise CanaryError(f"--max-jobs must be at least 1, got {args.max_jobs}")
    if args.poll <= 0:
        raise CanaryError(f"--poll must be positive, got {args.poll}")
    client = connect(args)
    try:
        client.health()
    except ServerUnavailable as exc:
        raise CanaryError(f"cannot reach the Canary server at {args.server}: {exc}") from exc
    finally:
        client.close()
    env = {**os.environ, "CANARY_TOKEN": client.token or ""}
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(sys.executable, worker_argv(args), env)
    return 0  # not reached: execve replaces this process or raises
