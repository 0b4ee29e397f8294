"""The run config: one pydantic model that the server validates submissions with and the trainers read.

Torch-free on purpose: the server imports this module to validate jobs and serve the JSON Schema.
Every section forbids unknown keys, so a typo (`batch_sise`) is an error that names the field instead of a
setting that is silently ignored.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class EnvConfig(_Section):
    """Which environment, how many copies, and the options that change what the agent sees."""

    id: str = Field(min_length=1, description="Gymnasium id (Pendulum-v1) or ManiSkill id (PickCube-v1)")
    num_envs: int = Field(default=1, ge=1, le=65536, description="parallel training environments")
    kwargs: dict[str, Any] = Field(default_factory=dict, description="passed to gymnasium.make")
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
    max_episode_steps: int | None = Field(default=None, ge=1, description="time limit override")
    staggered_reset: bool = Field(
        default=False,
        description="spread the first resets of the envs across the horizon (fast-SAC study, App. B)",
    )
    ignore_terminations: bool = Field(
        default=False, description="ManiSkill: run fixed-horizon episodes, counting success at any step"
    )
    reward_scale: float = Field(default=1.0, gt=0, description="multiplies every reward the agent trains on")
    reward_kwargs: dict[str, Any] = Field(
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
    eps: float = Field(default=1e-6, gt=0, description="PER: added to |TD error|")
    her_k: int = Field(default=4, ge=1, description="HER: relabelled goals per real one (future strategy)")
    her_strategy: Literal["future", "final", "episode"] = "future"


class SACConfig(_Section):
    """Soft Actor-Critic, with the fast-SAC study's knobs for massively parallel simulation."""

    batch_size: int = Field(default=256, ge=1)
    buffer_size: int = Field(default=1_000_000, ge=1)
    buffer_device: Literal["auto", "cpu", "cuda"] = "auto"
    learning_starts: int = Field(
        default=5_000, ge=0, description="env steps of random actions before updates"
    )
    gamma: float = Field(default=0.99, gt=0, le=1)
    tau: float = Field(default=0.005, gt=0, le=1, description="Polyak factor for the target critics")
    policy_lr: float = Field(default=3e-4, gt=0)
    q_lr: float = Field(default=3e-4, gt=0)
    alpha_lr: float | None = Field(default=None, gt=0, description="defaults to q_lr")
    alpha: float = Field(
        default=0.2, gt=0, description="fixed entropy coefficient, or the initial one when autotune"
    )
    autotune: bool = True
    target_entropy: float | None = Field(
        default=None, description="default: -|A| (continuous), scale*log|A| (discrete)"
    )
    target_entropy_scale: float = Field(default=0.89, gt=0, le=1, description="discrete SAC only")
    alpha_floor: float | None = Field(
        default=None, ge=0, description="alpha never goes below this (a collapse mitigation)"
    )
    num_q: int = Field(default=2, ge=1, le=32, description="critic ensemble size")
    min_q: int = Field(
        default=2, ge=1, le=32, description="the target is the min over this many critics drawn at random"
    )
    q_layer_norm: bool = True
    hidden_sizes: list[Annotated[int, Field(ge=1)]] = Field(default_factory=lambda: [256, 256])
    log_std_min: float = -5.0
    log_std_max: float = 2.0
    steps_per_env_per_iteration: int = Field(
        default=1, ge=1, description="env steps per env between update phases"
    )
    grad_steps_per_iteration: int = Field(default=1, ge=1, description="Q updates per iteration")
    policy_frequency: int = Field(default=1, ge=1, description="actor (and alpha) update every N Q updates")
    target_network_frequency: int = Field(default=1, ge=1, description="target update every N Q updates")
    bootstrap_at_done: Literal["truncated", "always", "never"] = Field(
        default="truncated",
        description="truncated: bootstrap at time limits, not at terminations; always: never cut; never: cut at any done",
    )
    obs_normalization: bool = Field(default=False, description="running mean/std observation normalization")
    max_grad_norm: float | None = Field(default=None, gt=0)
    replay: ReplayConfig = Field(default_factory=ReplayConfig)
    compile: bool = Field(default=False, description="wrap the update steps in torch.compile")

    @model_validator(mode="after")
    def _check_ensemble(self) -> SACConfig:
        if self.min_q > self.num_q:
            raise ValueError(f"min_q ({self.min_q}) cannot exceed num_q ({self.num_q})")
        if self.log_std_min >= self.log_std_max:
            raise ValueError("log_std_min must be below log_std_max")
        return self


class PPOConfig(_Section):
    """Proximal Policy Optimization with GAE, clipped surrogate and target-KL early stop."""

    num_steps: int = Field(default=128, ge=1, description="rollout length per env per iteration")
    learning_rate: float = Field(default=3e-4, gt=0)
    anneal_lr: bool = False
    anneal_clip: bool = Field(
        default=False, description="decay clip_coef linearly to 0 over training, like the lr"
    )
    gamma: float = Field(default=0.99, gt=0, le=1)
    gae_lambda: float = Field(default=0.95, ge=0, le=1)
    num_minibatches: int = Field(default=4, ge=1)
    update_epochs: int = Field(default=4, ge=1)
    norm_adv: bool = True
    clip_coef: float = Field(default=0.2, gt=0)
    clip_vloss: bool = False
    ent_coef: float = Field(default=0.0, ge=0)
    vf_coef: float = Field(default=0.5, ge=0)
    max_grad_norm: float | None = Field(default=0.5, gt=0)
    target_kl: float | None = Field(default=None, gt=0)
    obs_normalization: bool = False
    reward_normalization: bool = False
    hidden_sizes: list[Annotated[int, Field(ge=1)]] = Field(default_factory=lambda: [64, 64])
    activation: Literal["tanh", "relu"] = "tanh"
    log_std_init: float = 0.0
    bootstrap_at_done: Literal["truncated", "always", "never"] = "truncated"
    compile: bool = False


class EvalConfig(_Section):
    """Evaluation on separate envs with the deterministic policy (excluded from the training wall time)."""

    every_steps: int = Field(default=5_000, ge=1)
    episodes: int = Field(default=10, ge=1)
    num_envs: int | None = Field(default=None, ge=1, description="default: min(episodes, 16)")
    record: bool = Field(default=False, description="record evaluation episodes (Rerun .rrd)")


class CheckpointConfig(_Section):
    """When checkpoints are written and how many are kept."""

    every_steps: int | None = Field(default=None, ge=1, description="default: at every evaluation")
    keep_last: int = Field(default=3, ge=1)
    save_replay: bool = Field(
        default=False, description="include the replay buffer (large) so resume is exact"
    )


class MitigationConfig(_Section):
    """What a rollback changes before it restarts from the last healthy checkpoint."""

    alpha_floor: float | None = Field(default=None, ge=0)
    lr_scale: float | None = Field(default=None, gt=0, le=1)
    reset_critic: bool = Field(
        default=False,
        description="relearn the critic from scratch: SAC re-initialises its critics and holds the actor for "
        "learning_starts steps; PPO re-initialises its value tower and holds the policy for 3 iterations",
    )


class CollapseConfig(_Section):
    """What Canary does when a collapse detector fires on this run."""

    on_collapse: Literal["notify", "stop", "rollback"] = "notify"
    max_rollbacks: int = Field(default=2, ge=0)
    min_severity: Literal["warning", "critical"] = Field(
        default="critical", description="stop/rollback act only on alerts of at least this severity"
    )
    mitigation: MitigationConfig = Field(default_factory=MitigationConfig)
    webhooks: list[str] = Field(default_factory=list, description="URLs notified of this run's alerts")
    disabled: list[str] = Field(
        default_factory=list, description="detector signatures to switch off for this run"
    )


class ResourcesConfig(_Section):
    """What a job asks of the machine that runs it (used by the Ray executor)."""

    cpus: float = Field(default=1, gt=0)
    gpus: float = Field(default=0, ge=0)
    memory_mb: int | None = Field(default=None, ge=1)


class RunConfig(_Section):
    """One training run: the algorithm, the environment, the budget and what to do along the way."""

    algo: Literal["sac", "ppo"]
    env: EnvConfig
    total_timesteps: int = Field(gt=0, description="environment steps, summed over all parallel envs")
    seed: int = Field(default=1, ge=0)
    device: Literal["auto", "cpu", "cuda"] = "auto"
    torch_threads: int = Field(
        default=1, ge=1, description="torch intra-op threads (1 is fastest on shared cores)"
    )
    name: str | None = Field(default=None, max_length=200)
    group: str | None = Field(default=None, max_length=200)
    tags: list[str] = Field(default_factory=list)
    log_every_steps: int | None = Field(
        default=None, ge=1, description="training-metric cadence; default by algo"
    )
    sac: SACConfig | None = None
    ppo: PPOConfig | None = None
    eval: EvalConfig = Field(default_factory=EvalConfig)
    checkpoint: CheckpointConfig = Field(default_factory=CheckpointConfig)
    collapse: CollapseConfig = Field(default_factory=CollapseConfig)
    resources: ResourcesConfig = Field(default_factory=ResourcesConfig)
    resume_from: str | None = Field(default=None, description="a checkpoint (path or run id) to start from")

    @model_validator(mode="after")
    def _one_algo_section(self) -> RunConfig:
        other = "ppo" if self.algo == "sac" else "sac"
        if getattr(self, other) is not None:
            raise ValueError(f"section '{other}' given but algo is '{self.algo}'")
        if getattr(self, self.algo) is None:
            setattr(self, self.algo, SACConfig() if self.algo == "sac" else PPOConfig())
        return self

    @property
    def algo_config(self) -> SACConfig | PPOConfig:
        section = self.sac if self.algo == "sac" else self.ppo
        assert section is not None
        return section

    def with_seed(self, seed: int) -> RunConfig:
        return self.model_copy(update={"seed": seed}, deep=True)

    def reward_signature(self) -> dict[str, Any]:
        """The settings that define the reward; a resume whose signature differs is a reward change."""
        return {
            "env": self.env.id,
            "reward_scale": self.env.reward_scale,
            "reward_kwargs": self.env.reward_kwargs,
        }


def load_config(path: str | Path) -> RunConfig:
    """Read a YAML or JSON run config file into a validated RunConfig."""
    text = Path(path).read_text()
    data = yaml.safe_load(text)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a run config must be a mapping, got {type(data).__name__}")
    return RunConfig.model_validate(data)


def config_json_schema() -> dict[str, Any]:
    """The JSON Schema the API serves and the Submit form is built from."""
    return RunConfig.model_json_schema()
