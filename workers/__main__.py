"""`python -m workers`: one worker that claims jobs from a server and trains each in a child process or on Ray.

This is the worker program; `canary worker` (which finds the token and checks the server first) and
`canary up` start it as a process, so the CLI never imports the worker. It takes the flags of `canary
worker`, reads the token from `--token` or CANARY_TOKEN, and exits as `canary worker` does: 0 when it stops,
2 with one line on stderr when it cannot start, 130 on an interrupt it could not turn into a clean stop.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

from canary.client import CanaryClient
from canary.errors import CanaryError, ServerUnavailable
from workers.loop import Executor, Worker

PROG = "canary worker"  # what the user typed, in every message this program prints


def build_parser() -> argparse.ArgumentParser:
    """The worker's flags: the same as `canary worker`'s (tests/test_cli_ops.py holds them equal)."""
    p = argparse.ArgumentParser(
        prog="python -m workers", description="one worker that claims and trains jobs"
    )
    p.add_argument(
        "--server", default=os.environ.get("CANARY_SERVER", "http://127.0.0.1:8000"), help="Canary server URL"
    )
    p.add_argument(
        "--token", default=os.environ.get("CANARY_TOKEN"), help="API token (default: CANARY_TOKEN)"
    )
    p.add_argument("--max-jobs", type=int, default=None, help="exit after this many jobs")
    p.add_argument("--burst", action="store_true", help="exit when the queue is empty")
    p.add_argument("--name", default=None, help="worker name shown in the Queue page")
    p.add_argument(
        "--executor", choices=["local", "ray"], default="local", help="where training runs (default: local)"
    )
    p.add_argument(
        "--ray-address",
        default=os.environ.get("RAY_ADDRESS"),
        help="Ray cluster to submit to (host:port, ray://host:10001 or auto; default: start a local instance)",
    )
    p.add_argument(
        "--artifact-dir",
        default=os.environ.get("CANARY_WORKER_ARTIFACT_DIR"),
        help="a directory every worker mounts (same path everywhere) for checkpoints; default: the server's",
    )
    p.add_argument("--poll", type=float, default=1.0, help="seconds between claims when the queue is empty")
    return p


def run(args: argparse.Namespace) -> int:
    """Claim and train jobs until told to stop (or the queue is empty, with --burst)."""
    if args.max_jobs is not None and args.max_jobs < 1:
        raise CanaryError(f"--max-jobs must be at least 1, got {args.max_jobs}")
    if args.poll <= 0:
        raise CanaryError(f"--poll must be positive, got {args.poll}")
    if not args.token:
        raise CanaryError("no API token: pass --token or set CANARY_TOKEN (`canary token` prints it)")

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)  # one line per heartbeat buries what matters
    client = CanaryClient(args.server, args.token)
    try:
        try:
            client.health()
        except ServerUnavailable as exc:
            raise CanaryError(f"cannot reach the Canary server at {args.server}: {exc}") from exc
        executor: Executor
        if args.executor == "ray":
            try:
                from workers.executors.ray import RayExecutor
            except ImportError as exc:
                raise CanaryError(f"--executor ray needs the ray package (pip install ray): {exc}") from exc
            executor = RayExecutor(server=client.server, token=client.token, address=args.ray_address)
            executor.connect()
        else:
            from workers.executors.local import LocalExecutor

            executor = LocalExecutor(server=client.server, token=client.token)
        worker = Worker(
            client,
            executor,
            artifact_root=args.artifact_dir,
            name=args.name,
            burst=args.burst,
            max_jobs=args.max_jobs,
            poll_interval=args.poll,
        )
        restore = worker.install_signal_handlers()
        try:
            return worker.run()
        finally:
            restore()
            if args.executor == "ray":
                import ray

                ray.shutdown()  # stops the local instance this worker started; only disconnects from a cluster
    finally:
        client.close()


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the worker and map its failures to the exit codes in the module docstring."""
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except KeyboardInterrupt:
        return 130
    except CanaryError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
