"""Submission checks of a run config's `warm_start`: what its offline data names must exist and fit the env.

A `replay_from` source that the run's worker would fail on is refused at POST /api/jobs instead, with a 422
naming the source:
- `demos:FILE` — the file must be a demos file the server can read (an absolute path: the server and the
  workers each read it from their own working directory) whose observation and action shapes are the env's;
- `run:ID` — the run must exist, be a SAC run that saved its replay buffer (`checkpoint.save_replay`), still
  have a checkpoint, and have trained on an env of the same shapes.
The shapes of a Gymnasium env are read from its spaces (rl.demos.env_shapes); a ManiSkill task's are not
known without its simulator, so for those the trainer checks them when it starts.
"""

from __future__ import annotations

from pathlib import Path

from sqlalchemy.orm import Session

from rl.config import EnvConfig, RunConfig
from rl.demos import DemosError, EnvShapes, env_shapes, read_demos_header, shape_mismatch, task_mismatch
from server.errors import InvalidInputError
from server.models import Run
from server.resume import newest_checkpoint


def _loc(index: int) -> tuple[str | int, ...]:
    return ("body", "config", "warm_start", "replay_from", index)


def check_demos_source(path: str, *, index: int, env: EnvConfig, shapes: EnvShapes | None) -> None:
    """Refuse a `demos:` source that is not a readable demos file, whose shapes are not the env's, or (for
    ManiSkill's demonstrations) whose task or control mode is not the run's."""
    spec = f"demos:{path}"
    if not Path(path).is_absolute():
        raise InvalidInputError(
            f"replay_from '{spec}': give the file's absolute path (the server and each worker read it from "
            "their own working directory)",
            loc=_loc(index),
        )
    try:
        header = read_demos_header(path)
    except DemosError as exc:
        raise InvalidInputError(f"replay_from '{spec}': {exc}", loc=_loc(index)) from None
    mismatch = task_mismatch(header, env, source=f"replay_from '{spec}'")
    if mismatch is None and shapes is not None:
        mismatch = shape_mismatch(header, shapes, source=f"replay_from '{spec}'")
    if mismatch is not None:
        raise InvalidInputError(mismatch, loc=_loc(index))


def check_run_source(session: Session, run_id: int, *, index: int, shapes: EnvShapes | None) -> None:
    """Refuse a `run:` source whose run is unknown, saved no replay buffer, or trained on other shapes."""
    spec = f"run:{run_id}"
    loc = _loc(index)
    run = session.get(Run, run_id)
    if run is None:
        raise InvalidInputError(f"replay_from '{spec}': no such run", loc=loc)
    try:
        source = RunConfig.model_validate(run.config or {})
    except ValueError:
        raise InvalidInputError(
            f"replay_from '{spec}': run {run_id} has no run config (logged from outside), so no replay buffer",
            loc=loc,
        ) from None
    if source.algo != "sac":
        raise InvalidInputError(
            f"replay_from '{spec}': run {run_id} is a {source.algo.upper()} run; only SAC runs keep a replay buffer",
            loc=loc,
        )
    if not source.checkpoint.save_replay:
        raise InvalidInputError(
            f"replay_from '{spec}': run {run_id} saved no replay buffer (its checkpoint.save_replay is false); "
            "rerun it with checkpoint.save_replay: true to reuse its data",
            loc=loc,
        )
    if newest_checkpoint(session, run_id) is None:
        raise InvalidInputError(
            f"replay_from '{spec}': run {run_id} has no checkpoint on disk to read its replay buffer from",
            loc=loc,
        )
    theirs = env_shapes(source.env)
    if shapes is not None and theirs is not None and theirs != shapes:
        raise InvalidInputError(
            f"replay_from '{spec}' does not fit the run's env: run {run_id} trained on {source.env.id} with "
            f"observations {list(theirs.obs_shape)} and actions {list(theirs.action_shape)}, the env has "
            f"observations {list(shapes.obs_shape)} and actions {list(shapes.action_shape)}",
            loc=loc,
        )


def check_replay_from(session: Session, *, config: RunConfig) -> None:
    """Refuse (422, naming the entry) a `warm_start.replay_from` source the run's worker could not use."""
    sources = config.warm_start.replay_from
    if not sources:
        return
    shapes = env_shapes(config.env)
    for index, spec in enumerate(sources):
        kind, _, rest = spec.partition(":")
        if kind == "demos":
            check_demos_source(rest, index=index, env=config.env, shapes=shapes)
        else:
            check_run_source(session, int(rest), index=index, shapes=shapes)
