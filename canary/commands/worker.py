"""`canary worker`: one worker that claims jobs from a server and trains each in a child process or on Ray."""

from __future__ import annotations

import argparse
import logging

from canary.commands.token import connect
from canary.errors import CanaryError, ServerUnavailable


def run(args: argparse.Namespace) -> int:
    """Claim and train jobs until told to stop (or the queue is empty, with --burst)."""
    if args.max_jobs is not None and args.max_jobs < 1:
        raise CanaryError(f"--max-jobs must be at least 1, got {args.max_jobs}")
    if args.poll <= 0:
        raise CanaryError(f"--poll must be positive, got {args.poll}")

    from workers.loop import Executor, Worker

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)  # one line per heartbeat buries what matters
    client = connect(args)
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
