"""`canary demos CHECKPOINT --episodes N --out FILE`: record a trained policy's episodes into a demos file.

CHECKPOINT is a checkpoint file (`canary train --checkpoint-dir` writes `step_<n>.pt`), a directory of them
(its newest is used), or `run:ID`: that run's best checkpoint by its eval metric, as the server lists it
(the file must be readable from here: the same machine, or the shared artifact directory). Given ManiSkill's
own demonstrations instead (`TRAJ.h5`, with `TRAJ.json` beside it), it converts them. The file is rl.demos'
format (docs/demos.md); `warm_start.replay_from: [demos:FILE]` trains from it.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from canary.errors import CanaryError
from canary.version import __version__

# The eval metric that says which checkpoint is best, in order of preference (the server's retention agrees).
BEST_METRICS = ("eval/success_once", "eval/success_at_end", "eval/return")


def best_listed_checkpoint(checkpoints: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The listed checkpoint with the best eval metric (the first of BEST_METRICS any carries), else the newest."""
    live = [c for c in checkpoints if not c.get("deleted_at")]
    for key in BEST_METRICS:
        scored = []
        for c in live:
            value = (c.get("metrics") or {}).get(key)
            if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
                scored.append((float(value), int(c.get("step", 0)), int(c.get("id", 0)), c))
        if scored:
            return max(scored, key=lambda t: t[:3])[3]
    return max(live, key=lambda c: (int(c.get("step", 0)), int(c.get("id", 0)))) if live else None


def _from_run(args: argparse.Namespace, run_id: int) -> tuple[Path, dict[str, Any]]:
    from canary.commands.token import connect

    with connect(args, need_token=False) as client:
        listed = client.list_checkpoints(run_id)
    chosen = best_listed_checkpoint(listed)
    if chosen is None:
        raise CanaryError(f"run {run_id} has no checkpoint on the server")
    path = Path(str(chosen["path"]))
    if not path.is_file():
        raise CanaryError(
            f"run {run_id}'s checkpoint {chosen.get('id')} is at {path}, which is not readable from here "
            "(record on the machine, or with the artifact directory, that holds it)"
        )
    return path, {"run_id": run_id, "checkpoint_id": chosen.get("id")}


def resolve_checkpoint(args: argparse.Namespace) -> tuple[Path, dict[str, Any]]:
    """The checkpoint file CHECKPOINT names, and what the metadata's source should say of it."""
    spec = str(args.checkpoint)
    kind, sep, rest = spec.partition(":")
    if sep and kind == "run":
        if not rest.isdigit():
            raise CanaryError(f"'{spec}': run:ID takes a run id (digits)")
        return _from_run(args, int(rest))
    path = Path(spec)
    if path.is_dir():
        found = sorted(path.glob("*.pt"))
        if not found:
            raise CanaryError(f"{path} holds no checkpoint (*.pt)")
        path = found[-1]  # step_<zero-padded step>.pt: the last in order is the newest
    elif not path.is_file():
        raise CanaryError(f"checkpoint not found: {path}")
    return path, {}


MANISKILL_SUFFIXES = (".h5", ".hdf5")


def run(args: argparse.Namespace) -> int:
    if args.episodes is not None and args.episodes < 1:
        raise CanaryError(f"--episodes must be at least 1, got {args.episodes}")
    if args.num_envs < 1:
        raise CanaryError(f"--num-envs must be at least 1, got {args.num_envs}")
    if Path(str(args.checkpoint)).suffix in MANISKILL_SUFFIXES:
        return convert_maniskill(args)
    if args.episodes is None:
        raise CanaryError("--episodes: say how many episodes to record")
    path, source = resolve_checkpoint(args)

    from rl.checkpoint import CheckpointError, load_checkpoint
    from rl.demo_recorder import record_demos
    from rl.envs import EnvSetupError

    try:
        state = load_checkpoint(path)
    except CheckpointError as exc:
        raise CanaryError(str(exc)) from None
    try:
        demos = record_demos(
            state,
            episodes=args.episodes,
            stochastic=args.stochastic,
            seed=args.seed,
            num_envs=args.num_envs,
            device=args.device,
            source={"checkpoint": str(path.resolve()), **source},
        )
    except (EnvSetupError, ValueError, KeyError) as exc:
        raise CanaryError(f"cannot record from {path}: {exc}") from None
    write(demos, args.out)
    return 0


def convert_maniskill(args: argparse.Namespace) -> int:
    """ManiSkill's demonstrations (TRAJ.h5 and TRAJ.json) into a demos file, the first --episodes of them."""
    from rl.demos import DemosError, read_maniskill_trajectories

    try:
        demos = read_maniskill_trajectories(args.checkpoint, episodes=args.episodes)
    except DemosError as exc:
        raise CanaryError(str(exc)) from None
    write(demos, args.out)
    return 0


def write(demos: Any, out_path: str) -> None:
    """Save `demos` with this Canary's version, and say what the file holds."""
    from rl.demos import save_demos

    demos.metadata["canary_version"] = __version__
    try:
        out = save_demos(demos, out_path)
    except OSError as exc:
        raise CanaryError(f"--out: cannot write {out_path}: {exc.strerror or exc}") from None
    returns = [float(r.sum()) for r in _split(demos.rewards, demos.episode_lengths)]
    mean = sum(returns) / len(returns)
    success = ""
    if demos.success_once is not None:
        success = f", success_once {float(demos.success_once.mean()):.2f}"
    print(
        f"wrote {out}: {demos.num_episodes} episodes, {demos.num_transitions:,} steps, "
        f"mean return {mean:.1f}{success}",
        file=sys.stderr,
    )


def _split(values: Any, lengths: Any) -> list[Any]:
    import numpy as np

    return np.split(values, np.cumsum(lengths)[:-1])
