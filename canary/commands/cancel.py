"""`canary cancel JOB…`: ask for jobs to be cancelled (cooperative: what they logged is kept)."""

from __future__ import annotations

import argparse
import sys

from canary.commands.token import connect
from canary.errors import ServerError


def run(args: argparse.Namespace) -> int:
    failed = 0
    with connect(args) as client:
        for job_id in args.job_ids:
            try:
                job = client.cancel_job(job_id)
            except ServerError as exc:
                failed += 1
                reason = "no such job" if exc.status == 404 else str(exc)
                print(f"job {job_id}: {reason}", file=sys.stderr)
                continue
            status = job.get("status", "?")
            note = " (the worker stops it at its next heartbeat)" if status == "stopping" else ""
            print(f"job {job_id}: {status}{note}")
    return 1 if failed else 0
