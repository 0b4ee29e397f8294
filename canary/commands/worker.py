"""`canary worker`: one worker that claims jobs from a server and trains each in a child process."""

from __future__ import annotations

import argparse
import logging

from canary.commands.token import connect
from canary.errors import CanaryError, ServerUnavailable


def run(args: argparse.Namespace) -> int:
    if args.executor == "ray":
        raise CanaryError(
            "the Ray executor is not available in this build; use --executor local (the default)"
        )
    if args.max_jobs is not None and args.max_jobs < 1:
        raise CanaryError(f"--max-jobs must be at least 1, got {args.max_jobs}")
    if args.poll <= 0:
        raise CanaryError(f"--poll must be positive, got {args.poll}")

    from workers.executors.local import LocalExecutor
    from workers.loop import Worker

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)  # one line per heartbeat buries what matters
    client = connect(args)
    try:
        try:
            client.health()
        except ServerUnavailable as exc:
            raise CanaryError(f"cannot reach the Canary server at {args.server}: {exc}") from exc
        executor = LocalExecutor(server=client.server, token=client.token)
        worker = Worker(
            client,
            executor,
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
    finally:
        client.close()
