"""Submission checks of a run config's `warm_start`: what its data and weights name must exist and fit the env.

A source that the run's worker would fail on is refused at POST /api/jobs instead, with a 422 naming it:
- `demos:FILE` (a `replay_from` or `bc.demos` entry) — the file must be a demos file the server can read (an
  absolute path: the server and the workers each read it from their own working directory) whose observation
  and action shapes are the env's;
- `run:ID` of `replay_from` — the run must exist, be a SAC run that saved its replay buffer
  (`checkpoint.save_replay`), still have a checkpoint, and have trained on an env of the same shapes;
- `run:ID` of `init_from` — the run must exist, have a run config, still have a checkpoint, and share with
  this run what its weights rest on (rl.init_from.init_mismatch: algo, env shapes, networks, normalisers).
The shapes of a Gymnasium env are read from its spaces (rl.demos.env_shapes); a ManiSkill task's are not
known without its simulator, so for those the trainer checks them when it starts.
"""

from __future__ import annotations

from pathlib import Path

from sqlalchemy.orm import Session

from rl.config import EnvConfig, RunConfig
from rl.demos import DemosError, EnvShapes, env_shapes, read_demos_header, shape_mismatch, task_mismatch
from rl.init_from import init_mismatch, init_run_id
from server.errors import InvalidInputError
from server.models import Run
from server.resume import newest_checkpoint

Loc = tuple[str | int, ...]


def _loc(index: int) -> Loc:
    return ("body", "config", "warm_start", "replay_from", index)


def check_demos_source(
    path: str,
    *,
    index: int,
    env: EnvConfig,
    shapes: EnvShapes | None,
    field: str = "replay_from",
    loc: Loc | None = None,
) -> None:
    """Refuse a `demos:` source that is not a readable demos file, whose shapes are not the env's, or (for
    ManiSkill's demonstrations) whose task or control mode is not the run's; `field` names the entry's field
    in the message, `loc` where it is (default: replay_from's entry `index`)."""
    spec = f"demos:{path}"
    where = loc if loc is not None else _loc(index)
    label = f"{field} '{spec}'"
    if not Path(path).is_absolute():
        raise InvalidInputError(
            f"{label}: give the file's absolute path (the server and each worker read it from "
            "their own working directory)",
            loc=where,
        )
    try:
        header = read_demos_header(path)
    except DemosError as exc:
        raise InvalidInputError(f"{label}: {exc}", loc=where) from None
    mismatch = task_mismatch(header, env, source=label)
    if mismatch is None and shapes is not None:
        mismatch = shape_mismatch(header, shapes, source=label)
    if mismatch is not None:
        raise InvalidInputError(mismatch, loc=where)


def _source_config(session: Session, run_id: int, *, label: str, loc: Loc, so: str) -> RunConfig:
    """The run config of a `run:ID` source, or a 422: no such run, or a run logged from outside (no run
    config), which therefore has `so` (what the source needed from it)."""
    run = session.get(Run, run_id)
    if run is None:
        raise InvalidInputError(f"{label}: no such run", loc=loc)
    try:
        return RunConfig.model_validate(run.config or {})
    except ValueError:
        raise InvalidInputError(
            f"{label}: run {run_id} has no run config (logged from outside), so {so}", loc=loc
        ) from None


def check_run_source(session: Session, run_id: int, *, index: int, shapes: EnvShapes | None) -> None:
    """Refuse a `run:` source whose run is unknown, saved no replay buffer, or trained on other shapes."""
    spec = f"run:{run_id}"
    loc = _loc(index)
    source = _source_config(session, run_id, label=f"replay_from '{spec}'", loc=loc, so="no replay buffer")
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


def check_init_from(session: Session, *, config: RunConfig, shapes: EnvShapes | None) -> None:
    """Refuse a `warm_start.init_from` run that is unknown, has no config or no checkpoint left, or differs
    from this run in what its weights rest on (algo, env shapes, networks, normalisers), naming both sides."""
    spec = config.warm_start.init_from
    if spec is None:
        return
    loc: Loc = ("body", "config", "warm_start", "init_from")
    run_id = init_run_id(spec)
    source = _source_config(
        session, run_id, label=f"init_from '{spec}'", loc=loc, so="no checkpoint Canary can load weights from"
    )
    if source.algo != config.algo:
        mismatch = init_mismatch(source, config, source=spec)
        raise InvalidInputError(mismatch or f"init_from '{spec}': another algo", loc=loc)
    if newest_checkpoint(session, run_id) is None:
        raise InvalidInputError(
            f"init_from '{spec}': run {run_id} has no checkpoint on disk to take its weights from", loc=loc
        )
    mismatch = init_mismatch(
        source, config, source=spec, their_shapes=env_shapes(source.env), our_shapes=shapes
    )
    if mismatch is not None:
        raise InvalidInputError(mismatch, loc=loc)


def check_bc(*, config: RunConfig, shapes: EnvShapes | None) -> None:
    """Refuse a `warm_start.bc.demos` entry the run's worker could not read or that does not fit the env."""
    bc = config.warm_start.bc
    if bc is None:
        return
    for index, spec in enumerate(bc.demos):
        loc: Loc = ("body", "config", "warm_start", "bc", "demos", index)
        path = spec.partition(":")[2]
        check_demos_source(path, index=index, env=config.env, shapes=shapes, field="bc", loc=loc)


def check_warm_start(session: Session, *, config: RunConfig) -> None:
    """Refuse (422, naming the entry) any `warm_start` source the run's worker could not use."""
    warm = config.warm_start
    if not warm.replay_from and warm.init_from is None and warm.bc is None:
        return
    shapes = env_shapes(config.env)
    check_replay_from(session, config=config, shapes=shapes)
    check_init_from(session, config=config, shapes=shapes)
    check_bc(config=config, shapes=shapes)


def check_replay_from(session: Session, *, config: RunConfig, shapes: EnvShapes | None) -> None:
    """Refuse (422, naming the entry) a `warm_start.replay_from` source the run's worker could not use."""
    sources = config.warm_start.replay_from
    for index, spec in enumerate(sources):
        kind, _, rest = spec.partition(":")
        if kind == "demos":
            check_demos_source(rest, index=index, env=config.env, shapes=shapes)
        else:
            check_run_source(session, int(rest), index=index, shapes=shapes)
