"""`warm_start.init_from: run:ID`: start a run's networks from another run's best checkpoint.

What is taken: the actor and critic weights (SAC: actor, critics and their targets; PPO: both towers, the
heads and the log-std), and the observation normaliser's statistics with them (PPO's reward normaliser's
too), so the loaded policy sees observations as it was trained on them. What is not: the optimizers (fresh
ones, since the new run's learning rates may differ and Adam's moments are scaled to the old ones), SAC's
entropy temperature (the new run's `sac.alpha` and autotune settings), the step, the clock, the replay.

So everything may differ between the two runs except what the weights' meaning rests on: the algorithm, the
env's observation and action shapes, the network sizes (and SAC's critic ensemble, PPO's activation), and
whether observations (and PPO's rewards) are normalised. `init_mismatch` says which of those differ, naming
both sides; the server calls it at submission and the trainers when they load the checkpoint.

Torch-free at import on purpose: the server uses `init_mismatch`. Loading goes through the modules' own
`load_state_dict`, so nothing here needs torch itself.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, Protocol

from pydantic import ValidationError

from rl.config import RunConfig
from rl.demos import EnvShapes, env_shapes

if TYPE_CHECKING:
    from torch import nn

RunWeights = Callable[[int], dict[str, Any]]
"""Given a run id, that run's best checkpoint (rl.checkpoint's dict; `from_checkpoint` says which one it was);
raises an error saying why not."""


class InitFromError(ValueError):
    """The checkpoint `init_from` names cannot start this run; the message says what differs or is missing."""


def init_run_id(spec: str) -> int:
    """The run id of an `init_from` spec (`run:12` -> 12); the config has checked its form."""
    return int(spec.partition(":")[2])


def _network(config: RunConfig) -> dict[str, Any]:
    """What fixes the networks' parameter shapes and meaning, by config path."""
    if config.algo == "sac":
        assert config.sac is not None
        return {
            "sac.hidden_sizes": list(config.sac.hidden_sizes),
            "sac.num_q": config.sac.num_q,
            "sac.q_layer_norm": config.sac.q_layer_norm,
        }
    assert config.ppo is not None
    return {"ppo.hidden_sizes": list(config.ppo.hidden_sizes), "ppo.activation": config.ppo.activation}


def _normalisers(config: RunConfig) -> dict[str, bool]:
    if config.algo == "sac":
        assert config.sac is not None
        return {"sac.obs_normalization": config.sac.obs_normalization}
    assert config.ppo is not None
    return {
        "ppo.obs_normalization": config.ppo.obs_normalization,
        "ppo.reward_normalization": config.ppo.reward_normalization,
    }


def _shapes_text(shapes: EnvShapes) -> str:
    return f"observations {list(shapes.obs_shape)} and actions {list(shapes.action_shape)}"


def init_mismatch(
    theirs: RunConfig,
    ours: RunConfig,
    *,
    source: str,
    their_shapes: EnvShapes | None = None,
    our_shapes: EnvShapes | None = None,
) -> str | None:
    """What the run `source` names (config `theirs`) and this run (`ours`) differ in that its weights cannot
    cross, in a sentence naming both sides; None when they fit.

    Env shapes are compared where both are known (a Gymnasium env's from its spaces; the trainer passes its
    own env's); a ManiSkill task's are checked when the weights are loaded (`load_weights`).
    """
    label = f"init_from '{source}'"
    if theirs.algo != ours.algo:
        return (
            f"{label} is a {theirs.algo.upper()} run, this run is {ours.algo.upper()}: "
            "weights go only between runs of the same algorithm"
        )
    if their_shapes is not None and our_shapes is not None and their_shapes != our_shapes:
        return (
            f"{label} trained on {theirs.env.id} with {_shapes_text(their_shapes)}, this run's env "
            f"{ours.env.id} has {_shapes_text(our_shapes)}"
        )
    for kind, mine, other in (
        ("network", _network(ours), _network(theirs)),
        ("normaliser", _normalisers(ours), _normalisers(theirs)),
    ):
        for path, value in mine.items():
            if other[path] != value:
                if kind == "normaliser":
                    return (
                        f"{label} was trained with {path} {str(other[path]).lower()}, this run has "
                        f"{path} {str(value).lower()}: the loaded policy would see observations on another "
                        f"scale than it learnt on; set {path}: {str(other[path]).lower()}"
                    )
                return (
                    f"{label} has {path} {other[path]}, this run has {path} {value}: its weights do not fit "
                    f"this run's networks; set {path}: {other[path]}"
                )
    return None


def source_config(state: Mapping[str, Any], *, source: str) -> RunConfig:
    """The run config a checkpoint was written under, or InitFromError when it holds none Canary can read."""
    try:
        return RunConfig.model_validate(state.get("config") or {})
    except ValidationError:
        raise InitFromError(
            f"init_from '{source}': its checkpoint holds no run config this Canary can read"
        ) from None


def load_weights(modules: Mapping[str, nn.Module], saved: Mapping[str, Any], *, source: str) -> None:
    """Load each of `modules` from the state dict of the same name in `saved`, after checking every tensor's
    shape: an InitFromError names the first that differs (the envs' observation or action shapes do)."""
    for name, module in modules.items():
        state = saved.get(name)
        if not isinstance(state, Mapping):
            raise InitFromError(f"init_from '{source}': its checkpoint holds no {name} weights")
        own: dict[str, Any] = module.state_dict()
        missing = sorted(set(own) - set(state))
        if missing:
            raise InitFromError(f"init_from '{source}': its {name} weights lack {', '.join(missing)}")
        for key, tensor in own.items():
            theirs, mine = list(state[key].shape), list(tensor.shape)
            if theirs != mine:
                raise InitFromError(
                    f"init_from '{source}': its {name} weight {key} is {theirs}, this run's is {mine} "
                    "(the envs' observation or action shapes differ)"
                )
    for name, module in modules.items():
        module.load_state_dict(saved[name])


class _Statistics(Protocol):
    def load_state_dict(self, state: dict[str, Any]) -> None: ...


class _Normaliser(Protocol):
    @property
    def rms(self) -> _Statistics: ...


def load_normaliser(
    normaliser: _Normaliser | None, saved: Mapping[str, Any] | None, name: str, *, source: str
) -> None:
    """Give `normaliser` (None: the run has none) the running statistics `saved` holds under `name`.

    Only the statistics carry (mean, variance, count): a reward normaliser's per-env running returns belong to
    the source run's envs, and this run's may be another number.
    """
    if normaliser is None:
        return
    state = (saved or {}).get(name)
    if not isinstance(state, Mapping) or not isinstance(state.get("rms"), dict):
        raise InitFromError(f"init_from '{source}': its checkpoint holds no {name} normaliser statistics")
    normaliser.rms.load_state_dict(state["rms"])


def read_init_checkpoint(
    config: RunConfig,
    *,
    run_weights: RunWeights | None,
    shapes: EnvShapes,
) -> dict[str, Any] | None:
    """The checkpoint `config.warm_start.init_from` names (None when it names none), checked against this run:
    same algorithm, env shapes, networks and normalisers (InitFromError naming both sides otherwise)."""
    spec = config.warm_start.init_from
    if spec is None:
        return None
    if run_weights is None:
        raise InitFromError(
            f"init_from '{spec}' names a run: only a worker of the server that holds it can read its "
            "checkpoints (`canary submit`), not a training without a server"
        )
    state = run_weights(init_run_id(spec))
    theirs = source_config(state, source=spec)
    if state.get("algo") not in (None, theirs.algo):
        raise InitFromError(f"init_from '{spec}': its checkpoint is of algo {state.get('algo')!r}")
    mismatch = init_mismatch(
        theirs, config, source=spec, their_shapes=env_shapes(theirs.env), our_shapes=shapes
    )
    if mismatch is not None:
        raise InitFromError(mismatch)
    return state


def init_record(state: Mapping[str, Any], spec: str) -> dict[str, Any]:
    """What a run's checkpoints record of the weights it started from: the source and which checkpoint."""
    record: dict[str, Any] = {"source": spec, "step": int(state["step"])}
    if isinstance(state.get("from_checkpoint"), Mapping):
        record["checkpoint"] = dict(state["from_checkpoint"])
    return record
