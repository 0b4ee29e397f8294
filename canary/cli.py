"""`canary …`: one parser here; each command's work lives in canary/commands/<name>.py (imported lazily).

`canary worker` and `canary up` start the worker program (`python -m workers`) as a process: the CLI never
imports workers/, which itself imports the SDK that sits beside the CLI in this package.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable

from canary.commands.up_state import DEFAULT_SERVER


def _server_args(p: argparse.ArgumentParser, *, find_up: bool = True) -> None:
    if find_up:
        # Resolved when the command runs (canary/commands/up_state.py), so a running `canary up` is found.
        help_text = (
            f"Canary server URL (default: CANARY_SERVER, else the running `canary up`, else {DEFAULT_SERVER})"
        )
        p.add_argument("--server", default=None, help=help_text)
    else:
        p.add_argument(
            "--server", default=os.environ.get("CANARY_SERVER", DEFAULT_SERVER), help="Canary server URL"
        )
    p.add_argument(
        "--token", default=os.environ.get("CANARY_TOKEN"), help="API token (default: CANARY_TOKEN)"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="canary", description="RL experiment runner with collapse detection"
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("up", help="server + local workers on the embedded default (SQLite)")
    p.add_argument("--host", default=None, help="bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--workers", type=int, default=1, help="local workers to start")
    p.add_argument("--data", default=None, help="data directory (default ./canary-data)")

    p = sub.add_parser("server", help="the server alone")
    p.add_argument("--host", default=None)
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--data", default=None)
    p.add_argument(
        "--processes", type=int, default=1, help="server processes sharing the port (more than 1: PostgreSQL)"
    )

    p = sub.add_parser("worker", help="one worker that claims and trains jobs")
    # The worker program (python -m workers) takes the same flags with the same defaults, and sits below the CLI.
    _server_args(p, find_up=False)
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

    p = sub.add_parser("submit", help="queue runs from a config file")
    p.add_argument("config", help="run config (YAML or JSON)")
    p.add_argument("--seeds", default=None, help="comma-separated seeds, e.g. 1,2,3")
    p.add_argument("--group", default=None)
    p.add_argument("--priority", type=int, default=0)
    p.add_argument("--wait", action="store_true", help="follow the runs with a progress bar until they end")
    p.add_argument("--json", action="store_true", help="print the API's answer as JSON")
    _server_args(p)

    p = sub.add_parser(
        "sweep",
        help="submit a sweep (a grid or a search over config fields, seeds per point); status; cancel",
    )
    p.add_argument("target", metavar="SPEC|status|cancel", help="a sweep spec file, or status / cancel")
    p.add_argument(
        "sweep_id", nargs="?", type=int, default=None, metavar="ID", help="the sweep, for status or cancel"
    )
    p.add_argument("--wait", action="store_true", help="follow the sweep with a progress line until it ends")
    p.add_argument("--json", action="store_true", help="print the API's answer as JSON")
    _server_args(p)

    p = sub.add_parser("train", help="one training in the foreground, no server needed")
    p.add_argument("config")
    p.add_argument("--log-jsonl", default=None, help="write every point as a JSON line")
    p.add_argument("--checkpoint-dir", default=None, help="where checkpoints go (default: none written)")
    p.add_argument("--seed", type=int, default=None, help="override the config's seed")
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    p = sub.add_parser("demos", help="record a trained policy's episodes into a demos file (docs/demos.md)")
    p.add_argument(
        "checkpoint",
        help="a checkpoint file, a directory of them (the newest), run:ID (its best), or ManiSkill's "
        "TRAJ.h5 (converted, with TRAJ.json beside it)",
    )
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="whole episodes to record (of a TRAJ.h5: the first N; default all)",
    )
    p.add_argument("--out", required=True, help="the demos file to write (.npz)")
    p.add_argument("--stochastic", action="store_true", help="sample actions (default: the policy's mode)")
    p.add_argument("--seed", type=int, default=0, help="seed of the envs and of a stochastic policy")
    p.add_argument("--num-envs", type=int, default=1, help="envs recorded in parallel")
    p.add_argument("--device", default="cpu", help="torch device the policy and envs run on")
    _server_args(p)

    p = sub.add_parser("doctor", help="replay a finished log through the collapse detectors")
    p.add_argument("log", help="JSON Lines, CSV, or a TensorBoard event file or directory")
    p.add_argument("--json", action="store_true")
    p.add_argument(
        "--fail-on",
        choices=("warning", "critical"),
        default=None,
        help="exit 1 only when a learning alert of this severity or worse fires (default: any learning alert)",
    )
    p.add_argument(
        "--algo", choices=("sac", "ppo"), default=None, help="the algorithm, where the log does not say"
    )
    p.add_argument(
        "--gamma",
        type=float,
        default=None,
        help="the discount, for the Q bound (default: the log's hyperparameters, else 0.99)",
    )

    p = sub.add_parser("runs", help="list runs")
    p.add_argument("--status", default=None)
    p.add_argument("--group", default=None)
    p.add_argument("--limit", type=int, default=50)
    p.add_argument("--json", action="store_true")
    _server_args(p)

    p = sub.add_parser("status", help="queue and workers at a glance")
    p.add_argument("--json", action="store_true")
    _server_args(p)

    p = sub.add_parser("cancel", help="cancel jobs (cooperative: what was logged is kept)")
    p.add_argument("job_ids", nargs="+", type=int)
    _server_args(p)

    p = sub.add_parser("token", help="print the API token of a data directory")
    p.add_argument("--data", default=None)

    p = sub.add_parser("sync", help="upload offline runs written with mode='offline'")
    p.add_argument("paths", nargs="*", help="offline run files (default: all under the spool directory)")
    _server_args(p)

    p = sub.add_parser("import", help="import TensorBoard, CSV or JSON Lines logs as runs")
    p.add_argument("path")
    p.add_argument("--group", default=None)
    p.add_argument("--project", default=None, help="the project the runs go into (default: import)")
    _server_args(p)

    return parser


def command(name: str) -> Callable[[argparse.Namespace], int]:
    """The `run` function of a command, imported only when it runs (most pull in far more than the parser)."""
    if name == "up":
        from canary.commands import up

        return up.run
    if name == "server":
        from canary.commands import server

        return server.run
    if name == "worker":
        from canary.commands import worker

        return worker.run
    if name == "submit":
        from canary.commands import submit

        return submit.run
    if name == "sweep":
        from canary.commands import sweep

        return sweep.run
    if name == "train":
        from canary.commands import train

        return train.run
    if name == "demos":
        from canary.commands import demos

        return demos.run
    if name == "doctor":
        from canary.commands import doctor

        return doctor.run
    if name == "runs":
        from canary.commands import runs

        return runs.run
    if name == "status":
        from canary.commands import status

        return status.run
    if name == "cancel":
        from canary.commands import cancel

        return cancel.run
    if name == "token":
        from canary.commands import token

        return token.run
    if name == "sync":
        from canary.commands import sync

        return sync.run
    if name == "import":
        from canary.commands import import_logs

        return import_logs.run
    raise ValueError(f"unknown command {name!r}")  # pragma: no cover - the parser allows only the above


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    run = command(args.command)
    try:
        return int(run(args) or 0)
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # every command reports its own failure as one readable line
        from canary.errors import CanaryError

        if isinstance(exc, CanaryError):
            print(f"canary {args.command}: {exc}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
