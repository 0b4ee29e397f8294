"""The run config: one pydantic model that the server validates submissions with and the trainers read.

Torch-free on purpose: the server imports this module to validate jobs and serve the JSON Schema.
Every section forbids unknown keys, so a typo (`batch_sise`) is an error that names the field instead of a
setting that is silently ignored, and says which valid key it probably meant (`sac.batch_size`; SB3's
`learning_rate` for SAC is `sac.policy_lr` or `sac.q_lr`). Every number is finite and every size is one a
machine could hold: a shared server refuses `batch_size: 1e12` at submission instead of letting a worker
die on it (docs/internals.md, "Input limits", says why each bound is where it is).
"""

from __future__ import annotations

import difflib
import types
from collections.abc import Sequence
from itertools import pairwise
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, Union, get_args, get_origin

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ModelWrapValidatorHandler,
    SerializerFunctionWrapHandler,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_serializer,
    model_validator,
)
from pydantic_core import InitErrorDetails, PydanticCustomError, PydanticKnownError

from rl.yaml_load import read_yaml_file

INT64_MAX = 2**63 - 1
SEED_MAX = 2**31 - 1  # the seed column is a 32-bit integer on PostgreSQL; numpy seeds modulo 2**32 anyway
MAX_TIMESTEPS = 10**12
MAX_BATCH = 2**20
MAX_BUFFER = 10**8
MAX_WIDTH = 65536
MAX_LAYERS = 16
MAX_HIDDEN_WEIGHTS = 2**28  # 1 GiB of float32 per network, before the input and output layers
MAX_ROLLOUT = 2**24  # PPO transitions per rollout (num_steps x num_envs)
MAX_TAGS = 100
MAX_TAG_CHARS = 100
FREE_FORM_MAX_DEPTH = 32
KWARGS_MAX_VALUES = 10_000
MAX_SUGGESTED_KEYS = 20  # unknown keys per config that get a "did you mean"


def check_free_form(
    value: Any, *, max_depth: int = FREE_FORM_MAX_DEPTH, max_values: int | None = None
) -> Any:
    """Refuse a free-form JSON value nested deeper than `max_depth` (or holding more than `max_values` values).

    Walks with its own stack: the point is to refuse what would make a recursive walk (a deep copy, an
    encoder) overflow Python's stack later.
    """
    count = 0
    stack: list[tuple[Any, int, str]] = [(value, 0, "")]
    while stack:
        item, depth, path = stack.pop()
        count += 1
        if max_values is not None and count > max_values:
            raise ValueError(f"holds more than {max_values:,} values")
        if isinstance(item, dict | list):
            if depth >= max_depth:
                raise ValueError(f"nests deeper than {max_depth} levels (at '{path or '.'}')")
            children = item.items() if isinstance(item, dict) else enumerate(item)
            stack.extend((child, depth + 1, f"{path}.{key}" if path else str(key)) for key, child in children)
    return value


FreeFormDict = Annotated[dict[str, Any], AfterValidator(check_free_form)]
"""A free-form JSON object (a logged config, a summary, metrics) that is not nested absurdly deep."""

EnvKwargs = Annotated[
    dict[str, Any], AfterValidator(lambda value: check_free_form(value, max_values=KWARGS_MAX_VALUES))
]
HiddenSizes = list[Annotated[int, Field(ge=1, le=MAX_WIDTH)]]
Count = Annotated[int, Field(ge=1, le=MAX_TIMESTEPS)]
LearningRate = Annotated[float, Field(gt=0, le=1)]


def _check_hidden_weights(sizes: list[int]) -> list[int]:
    weights = sum(a * b for a, b in pairwise(sizes))
    if weights > MAX_HIDDEN_WEIGHTS:
        raise ValueError(
            f"{sizes} hold {weights:,} weights between hidden layers; the limit is {MAX_HIDDEN_WEIGHTS:,} "
            "(1 GiB of float32 per network)"
        )
    return sizes


def _section_model(annotation: Any) -> type[BaseModel] | None:
    """The config section a field holds (`SACConfig` for `SACConfig | None`), or None for a plain value."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    if get_origin(annotation) in (Union, types.UnionType):
        for arg in get_args(annotation):
            if isinstance(arg, type) and issubclass(arg, BaseModel):
                return arg
    return None


def suggest_fields(model: type[BaseModel], key: str) -> list[str]:
    """The valid names at `model`'s level a user who wrote `key` most likely meant, best first.

    The alias table wins when it knows the key: it holds what other libraries call a setting (SB3's
    `n_steps`, `learning_rate` for SAC), where spelling similarity finds nothing or the wrong field
    (`learning_starts`).
    """
    aliases = KEY_ALIASES.get(model.__name__, {}).get(key.lower())
    if aliases:
        return list(aliases)
    found = []
    # CleanRL's flat arguments at the top level (`gamma`, `num_envs`) belong one section down.
    for name, field in model.model_fields.items():
        section = _section_model(field.annotation)
        if section is not None and key in section.model_fields:
            found.append(f"{name}.{key}")
    found += difflib.get_close_matches(key, list(model.model_fields), n=3, cutoff=0.6)
    return list(dict.fromkeys(found))


def unknown_key_message(model: type[BaseModel], loc: Sequence[int | str], *, suggest: bool = True) -> str:
    """What to say about the unknown key at `loc` (relative to `model`): its path and what it may have meant."""
    path = ".".join(str(part) for part in loc)
    section: type[BaseModel] | None = model
    for part in loc[:-1]:
        field = section.model_fields.get(str(part)) if section is not None else None
        section = _section_model(field.annotation) if field is not None else None
    prefix = "".join(f"{part}." for part in loc[:-1])
    where = f"the '{prefix[:-1]}' section" if prefix else "the top level"
    if section is None or not suggest:
        return f"unknown key '{path}'"
    suggestions = suggest_fields(section, str(loc[-1]))
    if not suggestions:
        return f"unknown key '{path}': {where} has no field like it"
    return f"unknown key '{path}'; did you mean {' or '.join(repr(prefix + name) for name in suggestions)}?"


def _rebuilt(error: Any) -> InitErrorDetails:
    """One reported error as pydantic can raise it again, with its type, message and location unchanged."""
    ctx = error.get("ctx")
    try:
        kind: str | PydanticCustomError = PydanticKnownError(error["type"], ctx).type
    except (KeyError, TypeError, ValueError):
        # A validator's own error type: keep its message as it was written.
        kind = PydanticCustomError(error["type"], error["msg"])  # no context, so the message is not formatted
        ctx = None
    details = InitErrorDetails(type=kind, loc=tuple(error["loc"]), input=error.get("input"))
    if ctx is not None:
        details["ctx"] = ctx
    return details


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)

    @model_validator(mode="wrap")
    @classmethod
    def _name_unknown_keys(cls, data: Any, handler: ModelWrapValidatorHandler[Any]) -> Any:
        """Say which valid key an unknown one probably meant, where pydantic only says "Extra inputs".

        Each section rewrites the unknown-key errors below it from its own place, so the outermost one (the
        RunConfig a user submits) leaves the message naming the whole path (`sac.bach_size`). The error's type
        and location stay pydantic's, so the API's 422 and the CLI still point at the key itself.
        """
        try:
            return handler(data)
        except ValidationError as exc:
            errors = exc.errors(include_url=False)
            if not any(error["type"] == "extra_forbidden" for error in errors):
                raise
            rebuilt: list[InitErrorDetails] = []
            unknown = 0
            for error in errors:
                if error["type"] == "extra_forbidden" and error["loc"]:
                    unknown += 1
                    # A body of thousands of stray keys is not a typo; suggestions for the first few say enough.
                    message = unknown_key_message(cls, error["loc"], suggest=unknown <= MAX_SUGGESTED_KEYS)
                    # Given no context, pydantic takes the message literally (a key may hold braces).
                    rebuilt.append(
                        InitErrorDetails(
                            type=PydanticCustomError("extra_forbidden", message),
                            loc=tuple(error["loc"]),
                            input=error.get("input"),
                        )
                    )
                else:
                    rebuilt.append(_rebuilt(error))
            raise ValidationError.from_exception_data(exc.title, rebuilt) from None


class EnvConfig(_Section):
    """Which environment, how many copies, and the options that change what the agent sees."""

    id: str = Field(
        min_length=1, max_length=256, description="Gymnasium id (Pendulum-v1) or ManiSkill id (PickCube-v1)"
    )
    num_envs: int = Field(default=1, ge=1, le=65536, description="parallel training environments")
    kwargs: EnvKwargs = Field(default_factory=dict, description="passed to gymnasium.make")
    backend: Literal["auto", "gymnasium", "maniskill"] = Field(
        default="auto", description="auto: ManiSkill when the id is a ManiSkill task, else Gymnasium"
    )
    sim_backend: Literal["auto", "cpu", "gpu"] = Field(
        default="auto",
        description="ManiSkill only: gpu batches all envs on CUDA; cpu runs one env per process",
    )
    vectorization: Literal["auto", "sync", "async"] = Field(
        default="auto",
        description="Gymnasium vectorization; auto = sync for cheap envs (IPC costs more than they do)",
    )
    max_episode_steps: int | None = Field(default=None, ge=1, le=10**9, description="time limit override")
    staggered_reset: bool = Field(
        default=False,
        description="spread the first resets of the envs across the horizon (fast-SAC study, App. B)",
    )
    ignore_terminations: bool = Field(
        default=False, description="ManiSkill: run fixed-horizon episodes, counting success at any step"
    )
    reward_scale: float = Field(default=1.0, gt=0, description="multiplies every reward the agent trains on")
    reward_kwargs: EnvKwargs = Field(
        default_factory=dict,
        description="reward settings passed to the env (e.g. ManiSkill reward_mode); a change on resume is flagged",
    )


class ReplayConfig(_Section):
    """Which replay buffer SAC samples from (uniform, prioritized, or hindsight relabelling)."""

    kind: Literal["uniform", "prioritized", "her"] = "uniform"
    alpha: float = Field(default=0.6, ge=0, le=1, description="PER: priority exponent")
    beta0: float = Field(
        default=0.4, ge=0, le=1, description="PER: initial importance-sampling exponent, annealed to 1"
    )
    eps: float = Field(default=1e-6, gt=0, le=1, description="PER: added to |TD error|")
    her_k: int = Field(
        default=4, ge=1, le=64, description="HER: relabelled goals per real one (future strategy)"
    )
    her_strategy: Literal["future", "final", "episode"] = "future"


class SACConfig(_Section):
    """Soft Actor-Critic, with the fast-SAC study's knobs for massively parallel simulation."""

    batch_size: int = Field(default=256, ge=1, le=MAX_BATCH)
    buffer_size: int = Field(
        default=1_000_000, ge=1, le=MAX_BUFFER, description="transitions, all envs together"
    )
    buffer_device: Literal["auto", "cpu", "cuda"] = "auto"
    learning_starts: int = Field(
        default=5_000, ge=0, le=MAX_TIMESTEPS, description="env steps of random actions before updates"
    )
    gamma: float = Field(default=0.99, gt=0, le=1)
    tau: float = Field(default=0.005, gt=0, le=1, description="Polyak factor for the target critics")
    policy_lr: LearningRate = 3e-4
    q_lr: LearningRate = 3e-4
    alpha_lr: LearningRate | None = Field(default=None, description="defaults to q_lr")
    alpha: float = Field(
        default=0.2, gt=0, le=1e3, description="fixed entropy coefficient, or the initial one when autotune"
    )
    autotune: bool = True
    target_entropy: float | None = Field(
        default=None, description="default: -|A| (continuous), scale*log|A| (discrete)"
    )
    target_entropy_scale: float = Field(default=0.89, gt=0, le=1, description="discrete SAC only")
    alpha_floor: float | None = Field(
        default=None, ge=0, le=1e3, description="alpha never goes below this (a collapse mitigation)"
    )
    num_q: int = Field(default=2, ge=1, le=32, description="critic ensemble size")
    min_q: int = Field(
        default=2, ge=1, le=32, description="the target is the min over this many critics drawn at random"
    )
    q_layer_norm: bool = True
    hidden_sizes: HiddenSizes = Field(default_factory=lambda: [256, 256], max_length=MAX_LAYERS)
    log_std_min: float = -5.0
    log_std_max: float = 2.0
    steps_per_env_per_iteration: int = Field(
        default=1, ge=1, le=10**6, description="env steps per env between update phases"
    )
    grad_steps_per_iteration: int = Field(default=1, ge=1, le=10**4, description="Q updates per iteration")
    policy_frequency: int = Field(
        default=1, ge=1, le=10**6, description="actor (and alpha) update every N Q updates"
    )
    target_network_frequency: int = Field(
        default=1, ge=1, le=10**6, description="target update every N Q updates"
    )
    bootstrap_at_done: Literal["truncated", "always", "never"] = Field(
        default="truncated",
        description="truncated: bootstrap at time limits, not at terminations; always: never cut; never: cut at any done",
    )
    obs_normalization: bool = Field(default=False, description="running mean/std observation normalization")
    max_grad_norm: float | None = Field(default=None, gt=0)
    replay: ReplayConfig = Field(default_factory=ReplayConfig)
    compile: bool = Field(default=False, description="wrap the update steps in torch.compile")

    _hidden_weights = field_validator("hidden_sizes")(_check_hidden_weights)

    @model_validator(mode="after")
    def _check_ensemble(self) -> SACConfig:
        if self.min_q > self.num_q:
            raise ValueError(f"min_q ({self.min_q}) cannot exceed num_q ({self.num_q})")
        if self.log_std_min >= self.log_std_max:
            raise ValueError("log_std_min must be below log_std_max")
        if self.buffer_size < self.learning_starts:
            raise ValueError(
                f"buffer_size ({self.buffer_size:,}) is smaller than learning_starts ({self.learning_starts:,}): "
                "the buffer would overwrite its own warm-up before the first update; raise buffer_size to at "
                "least learning_starts (or lower learning_starts)"
            )
        return self


class PPOConfig(_Section):
    """Proximal Policy Optimization with GAE, clipped surrogate and target-KL early stop."""

    num_steps: int = Field(
        default=128, ge=1, le=MAX_ROLLOUT, description="rollout length per env per iteration"
    )
    learning_rate: LearningRate = 3e-4
    anneal_lr: bool = False
    anneal_clip: bool = Field(
        default=False, description="decay clip_coef linearly to 0 over training, like the lr"
    )
    gamma: float = Field(default=0.99, gt=0, le=1)
    gae_lambda: float = Field(default=0.95, ge=0, le=1)
    num_minibatches: int = Field(default=4, ge=1, le=MAX_ROLLOUT)
    update_epochs: int = Field(default=4, ge=1, le=10**4)
    norm_adv: bool = True
    clip_coef: float = Field(default=0.2, gt=0)
    clip_vloss: bool = False
    ent_coef: float = Field(default=0.0, ge=0)
    vf_coef: float = Field(default=0.5, ge=0)
    max_grad_norm: float | None = Field(default=0.5, gt=0)
    target_kl: float | None = Field(default=None, gt=0)
    obs_normalization: bool = False
    reward_normalization: bool = False
    hidden_sizes: HiddenSizes = Field(default_factory=lambda: [64, 64], max_length=MAX_LAYERS)
    activation: Literal["tanh", "relu"] = "tanh"
    log_std_init: float = 0.0
    bootstrap_at_done: Literal["truncated", "always", "never"] = "truncated"
    compile: bool = False

    _hidden_weights = field_validator("hidden_sizes")(_check_hidden_weights)


class EvalConfig(_Section):
    """Evaluation on separate envs with the deterministic policy (excluded from the training wall time)."""

    every_steps: Count = 5_000
    episodes: int = Field(default=10, ge=1, le=10_000)
    num_envs: int | None = Field(default=None, ge=1, le=65536, description="default: min(episodes, 16)")
    record: bool = Field(default=False, description="record evaluation episodes (Rerun .rrd)")


class CheckpointConfig(_Section):
    """When checkpoints are written and how many are kept."""

    every_steps: Count | None = Field(default=None, description="default: at every evaluation")
    keep_last: int = Field(default=3, ge=1, le=1000)
    save_replay: bool = Field(
        default=False, description="include the replay buffer (large) so resume is exact"
    )


class MitigationConfig(_Section):
    """What a rollback changes before it restarts from the last healthy checkpoint."""

    alpha_floor: float | None = Field(default=None, ge=0, le=1e3)
    lr_scale: float | None = Field(default=None, gt=0, le=1)
    reset_critic: bool = Field(
        default=False,
        description="relearn the critic from scratch: SAC re-initialises its critics and holds the actor for "
        "learning_starts steps; PPO re-initialises its value tower and holds the policy for 3 iterations",
    )


class CollapseConfig(_Section):
    """What Canary does when a collapse detector fires on this run."""

    on_collapse: Literal["notify", "stop", "rollback"] = "notify"
    max_rollbacks: int = Field(default=2, ge=0, le=100)
    min_severity: Literal["warning", "critical"] = Field(
        default="critical", description="stop/rollback act only on alerts of at least this severity"
    )
    mitigation: MitigationConfig = Field(default_factory=MitigationConfig)
    webhooks: list[Annotated[str, Field(max_length=2048)]] = Field(
        default_factory=list, max_length=20, description="URLs notified of this run's alerts"
    )
    disabled: list[Annotated[str, Field(max_length=100)]] = Field(
        default_factory=list, max_length=100, description="detector signatures to switch off for this run"
    )


class ResourcesConfig(_Section):
    """What a job asks of the machine that runs it (used by the Ray executor)."""

    cpus: float = Field(default=1, gt=0, le=1024)
    gpus: float = Field(default=0, ge=0, le=64)
    memory_mb: int | None = Field(default=None, ge=1, le=2**24)


MAX_REPLAY_SOURCES = 16


def _check_replay_source(spec: str) -> str:
    """`demos:PATH` or `run:ID`, or a ValueError saying what a source looks like."""
    kind, sep, rest = spec.partition(":")
    if not sep or kind not in ("demos", "run"):
        raise ValueError(
            f"'{spec}' is not a replay source: write demos:FILE (a file `canary demos` wrote) or run:ID "
            "(a run whose checkpoints saved their replay buffer)"
        )
    if kind == "run":
        if not rest.isdigit() or int(rest) > INT64_MAX:
            raise ValueError(f"'{spec}': run:ID takes a run id (digits), got '{rest}'")
    elif not rest.strip() or "\x00" in rest:
        raise ValueError(f"'{spec}': demos: needs a file path")
    return spec


ReplaySource = Annotated[str, Field(min_length=1, max_length=4000), AfterValidator(_check_replay_source)]


MAX_BC_DEMOS = 16


def _listed_once(sources: list[str]) -> list[str]:
    """The sources as given, or a ValueError naming the first one listed twice."""
    seen = [s for i, s in enumerate(sources) if s in sources[:i]]
    if seen:
        raise ValueError(f"'{seen[0]}' is listed twice")
    return sources


def _check_demos_file(spec: str) -> str:
    """`demos:PATH`, or a ValueError saying what a behaviour-cloning source looks like."""
    kind, sep, rest = spec.partition(":")
    if not sep or kind != "demos" or not rest.strip() or "\x00" in rest:
        raise ValueError(f"'{spec}' is not a demos source: write demos:FILE (a file `canary demos` wrote)")
    return spec


def _check_run_weights(spec: str) -> str:
    """`run:ID`, or a ValueError saying what a weights source looks like."""
    kind, sep, rest = spec.partition(":")
    if not sep or kind != "run" or not rest.isdigit():
        raise ValueError(f"'{spec}' is not a weights source: write run:ID (a run with a checkpoint)")
    if int(rest) > INT64_MAX:
        raise ValueError(f"'{spec}' names an id beyond 64 bits; no run has it")
    return spec


DemosSource = Annotated[str, Field(min_length=1, max_length=4000), AfterValidator(_check_demos_file)]
WeightsSource = Annotated[str, Field(min_length=1, max_length=100), AfterValidator(_check_run_weights)]


class BCKeepConfig(_Section):
    """The behaviour-cloning term kept during RL: its weight, decaying linearly to 0."""

    weight: float = Field(gt=0, le=1e3, description="the BC loss's weight at env step 0")
    decay_steps: Count = Field(description="env steps (all envs together) over which the weight falls to 0")


class BCConfig(_Section):
    """Behaviour-cloning pre-training of the actor on demonstrations, before the first env step.

    SAC: the tanh-Gaussian (or categorical) policy's negative log-likelihood of the demo actions. PPO: the same
    for its policy, and its value head fitted to the demos' discounted returns (ppo.gamma). `keep` keeps the
    NLL term in the actor (SAC) or policy (PPO) loss during RL, its weight decaying to 0.
    """

    demos: list[DemosSource] = Field(
        min_length=1, max_length=MAX_BC_DEMOS, description="demos:FILE entries, files `canary demos` wrote"
    )
    steps: int = Field(default=1000, ge=1, le=10**7, description="gradient steps of pre-training")
    lr: LearningRate = Field(default=1e-3, description="pre-training Adam learning rate")
    batch_size: int = Field(default=256, ge=1, le=MAX_BATCH, description="demo transitions per step")
    keep: BCKeepConfig | None = Field(default=None, description="a BC term kept during RL; none by default")

    @field_validator("demos")
    @classmethod
    def _no_repeats(cls, sources: list[str]) -> list[str]:
        return _listed_once(sources)


class WarmStartConfig(_Section):
    """What a run starts from besides its own experience: offline data, behaviour cloning, earlier weights.

    `replay_from` (SAC) names offline data: a demos file, or an earlier run's saved replay buffer. It is held
    in a buffer of its own that online data never overwrites, and mixed into every batch per `replay_mix`.
    `init_from` (SAC, PPO) starts the networks from another run's best checkpoint; `bc` pre-trains the actor
    on demonstrations (after `init_from` when both are given). docs/demos.md says what each does.
    """

    replay_from: list[ReplaySource] = Field(
        default_factory=list,
        max_length=MAX_REPLAY_SOURCES,
        description="SAC: offline data, each demos:FILE or run:ID (that run's saved replay buffer)",
    )
    replay_mix: Literal["symmetric", "preload"] = Field(
        default="symmetric",
        description="symmetric: half of each batch offline, half online (RLPD); preload: one buffer of both, "
        "sampled uniformly, the offline part never overwritten",
    )
    init_from: WeightsSource | None = Field(
        default=None,
        description="run:ID: actor and critic weights (and observation statistics) from that run's best "
        "checkpoint; a fresh optimizer",
    )
    bc: BCConfig | None = Field(default=None, description="behaviour-cloning pre-training of the actor")
    warmup: Literal["policy", "random"] = Field(
        default="policy",
        description="SAC with init_from or bc: what acts during sac.learning_starts, the warm-started policy "
        "or uniform random actions as in a cold start",
    )

    @field_validator("replay_from")
    @classmethod
    def _no_repeats(cls, sources: list[str]) -> list[str]:
        return _listed_once(sources)

    @model_serializer(mode="wrap")
    def _leave_out_unused(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        """The section without the warm starts a run does not use: a cold run's stored config reads as it did
        before they existed, so Compare sees no new field splitting runs stored before from runs stored after."""
        data: dict[str, Any] = handler(self)
        for name in ("init_from", "bc"):
            if data.get(name) is None:
                data.pop(name, None)
        if not self.warm_actor:
            data.pop("warmup", None)
        return data

    @property
    def warm_actor(self) -> bool:
        """True when the actor does not start from its initial weights (init_from or bc)."""
        return self.init_from is not None or self.bc is not None


class RunConfig(_Section):
    """One training run: the algorithm, the environment, the budget and what to do along the way."""

    algo: Literal["sac", "ppo"]
    env: EnvConfig
    total_timesteps: int = Field(
        gt=0, le=MAX_TIMESTEPS, description="environment steps, summed over all parallel envs"
    )
    seed: int = Field(default=1, ge=0, le=SEED_MAX)
    device: Literal["auto", "cpu", "cuda"] = "auto"
    torch_threads: int = Field(
        default=1, ge=1, le=256, description="torch intra-op threads (1 is fastest on shared cores)"
    )
    name: str | None = Field(default=None, max_length=200)
    group: str | None = Field(default=None, max_length=200)
    tags: list[Annotated[str, Field(min_length=1, max_length=MAX_TAG_CHARS)]] = Field(
        default_factory=list, max_length=MAX_TAGS
    )
    log_every_steps: Count | None = Field(
        default=None, description="training-metric cadence; default by algo"
    )
    sac: SACConfig | None = None
    ppo: PPOConfig | None = None
    eval: EvalConfig = Field(default_factory=EvalConfig)
    checkpoint: CheckpointConfig = Field(default_factory=CheckpointConfig)
    collapse: CollapseConfig = Field(default_factory=CollapseConfig)
    resources: ResourcesConfig = Field(default_factory=ResourcesConfig)
    warm_start: WarmStartConfig = Field(default_factory=WarmStartConfig)
    resume_from: str | None = Field(
        default=None, max_length=4000, description="a checkpoint (path or run id) to start from"
    )

    @field_validator("resume_from")
    @classmethod
    def _resume_id_in_range(cls, spec: str | None) -> str | None:
        if spec is None:
            return None
        text = spec.strip()
        prefix, _, number = text.partition(":")
        digits = text if text.isdigit() else number if prefix in ("checkpoint", "ckpt") else ""
        if digits.isdigit() and int(digits) > INT64_MAX:
            raise ValueError(f"'{spec}' names an id beyond 64 bits; no run or checkpoint has it")
        return spec

    @field_validator("ppo")
    @classmethod
    def _rollout_fits(cls, ppo: PPOConfig | None, info: ValidationInfo) -> PPOConfig | None:
        env = info.data.get("env")
        if ppo is not None and env is not None and ppo.num_steps * env.num_envs > MAX_ROLLOUT:
            raise ValueError(
                f"num_steps ({ppo.num_steps}) x env.num_envs ({env.num_envs}) is "
                f"{ppo.num_steps * env.num_envs:,} transitions per rollout; the limit is {MAX_ROLLOUT:,}"
            )
        return ppo

    @model_validator(mode="after")
    def _one_algo_section(self) -> RunConfig:
        other = "ppo" if self.algo == "sac" else "sac"
        if getattr(self, other) is not None:
            raise ValueError(f"section '{other}' given but algo is '{self.algo}'")
        if getattr(self, self.algo) is None:
            setattr(self, self.algo, SACConfig() if self.algo == "sac" else PPOConfig())
        return self

    @model_validator(mode="after")
    def _replay_from_fits(self) -> RunConfig:
        if not self.warm_start.replay_from:
            return self
        if self.algo != "sac":
            raise ValueError(
                "warm_start.replay_from is for SAC (off-policy): PPO learns only from its own rollouts"
            )
        assert self.sac is not None
        if self.sac.replay.kind != "uniform":
            raise ValueError(
                f"warm_start.replay_from mixes offline data into uniform replay; sac.replay.kind "
                f"'{self.sac.replay.kind}' is not supported with it yet"
            )
        return self

    @model_validator(mode="after")
    def _one_source_of_weights(self) -> RunConfig:
        if self.warm_start.init_from is not None and self.resume_from is not None:
            raise ValueError(
                f"warm_start.init_from ({self.warm_start.init_from}) and resume_from ({self.resume_from}) both "
                "say where the weights come from: give one (resume_from continues that run's training, "
                "optimizer and step included; init_from takes only its weights)"
            )
        return self

    @property
    def algo_config(self) -> SACConfig | PPOConfig:
        section = self.sac if self.algo == "sac" else self.ppo
        assert section is not None
        return section

    def with_seed(self, seed: int) -> RunConfig:
        return self.model_copy(update={"seed": seed}, deep=True)

    def steps_to_run(self) -> int:
        """The env steps training really takes: total_timesteps rounded up to whole iterations.

        The trainers step in whole iterations (PPO: a rollout of env.num_envs x ppo.num_steps; SAC:
        env.num_envs x sac.steps_per_env_per_iteration) until they reach total_timesteps: configs/pendulum_ppo.yaml
        asks for 100,000 with rollouts of 4 x 1,024 and runs 25 of them, 102,400 steps.
        """
        if self.algo == "ppo":
            assert self.ppo is not None
            per_iteration = self.env.num_envs * self.ppo.num_steps
        else:
            assert self.sac is not None
            per_iteration = self.env.num_envs * self.sac.steps_per_env_per_iteration
        return -(-self.total_timesteps // per_iteration) * per_iteration

    # episodes per env a replay ring should hold at least: fewer, and it holds little more than the latest episode
    MIN_REPLAY_EPISODES: ClassVar[int] = 3

    def config_warnings(self) -> list[dict[str, Any]]:
        """What is legal in this config but probably not meant (the submission goes on; the answer says so)."""
        out: list[dict[str, Any]] = []
        horizon = self.env.max_episode_steps
        if self.algo == "sac" and self.sac is not None and horizon is not None:
            per_env = self.sac.buffer_size // self.env.num_envs
            if per_env < self.MIN_REPLAY_EPISODES * horizon:
                out.append(
                    {
                        "code": "small_replay",
                        "message": (
                            f"sac.buffer_size {self.sac.buffer_size:,} over env.num_envs {self.env.num_envs:,} is "
                            f"a ring of {per_env:,} steps per env, under {self.MIN_REPLAY_EPISODES} episodes of "
                            f"{horizon:,} steps: updates sample little beyond the latest episodes"
                        ),
                        "changed": {"steps_per_env": per_env, "episode_steps": horizon},
                    }
                )
        return out

    def reward_signature(self) -> dict[str, Any]:
        """The settings that define the reward; a resume whose signature differs is a reward change."""
        return {
            "env": self.env.id,
            "reward_scale": self.env.reward_scale,
            "reward_kwargs": self.env.reward_kwargs,
        }


KEY_ALIASES: dict[str, dict[str, tuple[str, ...]]] = {
    "RunConfig": {"env_id": ("env.id",), "exp_name": ("name",), "cuda": ("device",)},
    "EnvConfig": {"env_id": ("id",), "n_envs": ("num_envs",)},
    "SACConfig": {
        "learning_rate": ("policy_lr", "q_lr"),
        "lr": ("policy_lr", "q_lr"),
        "ent_coef": ("alpha", "autotune"),
        "target_update_interval": ("target_network_frequency",),
        "train_freq": ("steps_per_env_per_iteration",),
        "gradient_steps": ("grad_steps_per_iteration",),
        "policy_delay": ("policy_frequency",),
        "n_critics": ("num_q",),
        "net_arch": ("hidden_sizes",),
    },
    "PPOConfig": {
        "lr": ("learning_rate",),
        "n_steps": ("num_steps",),
        "n_epochs": ("update_epochs",),
        "num_epochs": ("update_epochs",),
        "batch_size": ("num_minibatches",),  # SB3's minibatch size; here the rollout is cut into this many
        "clip_range": ("clip_coef",),
        "clip_range_vf": ("clip_vloss",),
        "normalize_advantage": ("norm_adv",),
        "net_arch": ("hidden_sizes",),
        "activation_fn": ("activation",),
    },
    "EvalConfig": {"eval_freq": ("every_steps",), "n_eval_episodes": ("episodes",)},
    "CheckpointConfig": {"save_freq": ("every_steps",)},
    "WarmStartConfig": {"mix": ("replay_mix",), "demos": ("replay_from",)},
}
"""What SB3 and CleanRL call a setting, by section, where the name is not close in spelling to ours."""


def load_config(path: str | Path) -> RunConfig:
    """Read a YAML or JSON run config file into a validated RunConfig (within rl.yaml_load's budget)."""
    data = read_yaml_file(path)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a run config must be a mapping, got {type(data).__name__}")
    return RunConfig.model_validate(data)


def config_json_schema() -> dict[str, Any]:
    """The JSON Schema the API serves and the Submit form is built from."""
    return RunConfig.model_json_schema()
