"""Soft Actor-Critic with the fast-SAC study's tricks, for continuous (tanh-Gaussian) and discrete actions.

Reads top to bottom: the maths as named functions (critic target, losses, the three update steps, Polyak),
then the agent that owns networks and optimizers, then `train()`, the loop.

The loop follows the study's update ratios: every iteration each of the N envs steps
`steps_per_env_per_iteration` times, then `grad_steps_per_iteration` critic updates run, the actor and alpha
update every `policy_frequency` critic updates and the targets every `target_network_frequency`. With many
envs that is a very low update-to-data ratio, paid for with large batches.

Gotchas, each an explicit option:
- `bootstrap_at_done`: "truncated" cuts the bootstrap at terminations only (time limits are not the end of the
  world); "always" never cuts it (ManiSkill's fixed-horizon tasks); "never" cuts at every episode end.
- The next observation stored for a finished episode is the true final observation, not the autoreset one.
- Observation normalization keeps raw observations in the buffer and normalizes at sample time with the
  current statistics, so old transitions never carry stale statistics.
- Discrete SAC (Christodoulou 2019) takes exact expectations over the actions in the critic target, the
  actor loss and the alpha loss, with target entropy = target_entropy_scale · log|A|.
"""

from __future__ import annotations

import copy
import math
import pickle
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from rl.bc import BCData, kept_weight, load_bc_data, pretrain, sac_actor_nll
from rl.config import RunConfig, SACConfig
from rl.demos import EnvShapes
from rl.device import resolve_device
from rl.envs import VecEnv, make_envs
from rl.evaluation import evaluate
from rl.init_from import RunWeights, init_record, load_normaliser, load_weights, read_init_checkpoint
from rl.networks import CategoricalActor, CriticEnsemble, SquashedGaussianActor
from rl.normalize import ObsNormalizer
from rl.offline_replay import MixedSampler, RunReplay, load_offline_replay
from rl.recording import eval_recorder
from rl.replay import (
    Batch,
    HindsightReplayBuffer,
    PrioritizedReplayBuffer,
    ReplayBuffer,
    stop_bootstrap_flag,
)
from rl.result import TrainResult
from rl.seeding import get_rng_state, seed_everything, set_rng_state
from rl.sink import StopReason, TrainingSink
from rl.timing import TrainClock

SATURATION_THRESHOLD = 0.99
"""An action component with |a| above this counts as saturated (train/action_saturation)."""

# ---------------------------------------------------------------------------------------------------------
# The maths


def draw_critics(
    num_q: int, min_q: int, generator: torch.Generator | None = None, device: torch.device | None = None
) -> torch.Tensor | None:
    """Indices of the `min_q` target critics whose minimum forms the target (None: all of them)."""
    if not 1 <= min_q <= num_q:
        raise ValueError(f"min_q must be in [1, num_q={num_q}], got {min_q}")
    if min_q == num_q:
        return None
    # Drawn on the CPU generator (the same stream on every device), then moved to where the critics live.
    members = torch.randperm(num_q, generator=generator)[:min_q]
    return members if device is None else members.to(device)


def sac_critic_target(
    rewards: torch.Tensor,
    stop_bootstrap: torch.Tensor,
    next_q: torch.Tensor,
    next_log_prob: torch.Tensor,
    *,
    alpha: torch.Tensor | float,
    gamma: float,
) -> torch.Tensor:
    """r + γ (1 − stop) (min_k Q_k(s', a') − α log π(a'|s')), with next_q [k, B] from the drawn target critics."""
    soft_value = next_q.min(dim=0).values - alpha * next_log_prob
    return rewards + gamma * (1.0 - stop_bootstrap) * soft_value


def discrete_sac_critic_target(
    rewards: torch.Tensor,
    stop_bootstrap: torch.Tensor,
    next_q: torch.Tensor,
    next_probs: torch.Tensor,
    next_log_probs: torch.Tensor,
    *,
    alpha: torch.Tensor | float,
    gamma: float,
) -> torch.Tensor:
    """The discrete target: the soft value is the exact expectation Σ_a π(a|s') (min_k Q_k(s', a) − α log π(a|s'))."""
    soft_value = (next_probs * (next_q.min(dim=0).values - alpha * next_log_probs)).sum(-1)
    return rewards + gamma * (1.0 - stop_bootstrap) * soft_value


def sac_critic_loss(
    q: torch.Tensor, target: torch.Tensor, weights: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sum over critics of the (importance-weighted) mean squared TD error, and |TD| averaged over critics.

    q is [num_q, B]; the second result is what prioritized replay takes as new priorities.
    """
    td = q - target.unsqueeze(0)
    squared = td.square()
    if weights is not None:
        squared = squared * weights.unsqueeze(0)
    return squared.mean(dim=1).sum(), td.detach().abs().mean(dim=0)


def sac_actor_loss(log_prob: torch.Tensor, q: torch.Tensor, alpha: torch.Tensor | float) -> torch.Tensor:
    """E[α log π(a|s) − mean_k Q_k(s, a)] with a ~ π reparameterised; q is [num_q, B]."""
    return (alpha * log_prob - q.mean(dim=0)).mean()


def discrete_sac_actor_loss(
    probs: torch.Tensor, log_probs: torch.Tensor, q: torch.Tensor, alpha: torch.Tensor | float
) -> torch.Tensor:
    """E_s Σ_a π(a|s) (α log π(a|s) − mean_k Q_k(s, a)); q is [num_q, B, |A|]."""
    return (probs * (alpha * log_probs - q.mean(dim=0))).sum(-1).mean()


def sac_alpha_loss(log_alpha: torch.Tensor, log_prob: torch.Tensor, target_entropy: float) -> torch.Tensor:
    """−α (log π + H̄): its gradient raises α when the policy's entropy is below the target, lowers it above."""
    return (-log_alpha.exp() * (log_prob.detach() + target_entropy)).mean()


def polyak_update(target: Iterable[torch.Tensor], online: Iterable[torch.Tensor], tau: float) -> None:
    """target ← (1 − τ) target + τ online, for all tensors in one fused call."""
    torch._foreach_lerp_(list(target), list(online), tau)


def clamp_log_alpha(log_alpha: torch.Tensor, alpha_floor: float | None) -> None:
    """Keep α at or above the floor (a collapse mitigation: entropy can no longer be priced at zero)."""
    if alpha_floor is not None and alpha_floor > 0:
        with torch.no_grad():
            log_alpha.clamp_(min=math.log(alpha_floor))


def _grad_norm(params: Sequence[torch.Tensor], max_norm: float | None) -> torch.Tensor:
    if max_norm is not None:
        return torch.nn.utils.clip_grad_norm_(params, max_norm)
    grads = [p.grad for p in params if p.grad is not None]
    return torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))


def update_alpha(
    log_alpha: torch.Tensor,
    optimizer: torch.optim.Optimizer,
    log_prob: torch.Tensor,
    target_entropy: float,
    alpha_floor: float | None = None,
) -> torch.Tensor:
    """One gradient step on log α toward the target entropy (then the floor); returns the alpha loss."""
    loss = sac_alpha_loss(log_alpha, log_prob, target_entropy)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    clamp_log_alpha(log_alpha, alpha_floor)
    return loss.detach()


# ---------------------------------------------------------------------------------------------------------
# The agent: networks, optimizers and the update steps


def _set_grads(params: list[nn.Parameter], grads: tuple[torch.Tensor, ...]) -> None:
    for p, g in zip(params, grads, strict=True):
        p.grad = g


class SACAgent:
    """Actor, critic ensemble with its targets, entropy temperature, their optimizers, and the update steps."""

    def __init__(
        self, cfg: SACConfig, *, obs_dim: int, action_dim: int, discrete: bool, device: torch.device
    ):
        self.cfg = cfg
        self.discrete = discrete
        self.device = device
        hidden = list(cfg.hidden_sizes)
        self.actor: SquashedGaussianActor | CategoricalActor
        if discrete:
            self.actor = CategoricalActor(obs_dim, action_dim, hidden)
            self.critic = CriticEnsemble(obs_dim, action_dim, cfg.num_q, hidden, layer_norm=cfg.q_layer_norm)
            default_target = cfg.target_entropy_scale * math.log(action_dim)
        else:
            self.actor = SquashedGaussianActor(
                obs_dim, action_dim, hidden, log_std_min=cfg.log_std_min, log_std_max=cfg.log_std_max
            )
            self.critic = CriticEnsemble(
                obs_dim + action_dim, 1, cfg.num_q, hidden, layer_norm=cfg.q_layer_norm
            )
            default_target = -float(action_dim)
        self.actor.to(device)
        self.critic.to(device)
        self.critic_target = copy.deepcopy(self.critic)
        self.critic_target.requires_grad_(False)
        self._critic_init = copy.deepcopy(self.critic.state_dict())
        self.target_entropy = float(cfg.target_entropy) if cfg.target_entropy is not None else default_target
        initial_alpha = max(cfg.alpha, cfg.alpha_floor or 0.0)
        self.log_alpha = torch.tensor(math.log(initial_alpha), device=device, requires_grad=cfg.autotune)
        self.actor_params = list(self.actor.parameters())
        self.critic_params = list(self.critic.parameters())
        self.target_params = list(self.critic_target.parameters())
        # Fused Adam: one kernel for all parameters (about 4× faster than the per-parameter loop on a CPU).
        self.actor_optimizer = torch.optim.Adam(self.actor_params, lr=cfg.policy_lr, fused=True)
        self.critic_optimizer = torch.optim.Adam(self.critic_params, lr=cfg.q_lr, fused=True)
        self.alpha_optimizer = torch.optim.Adam([self.log_alpha], lr=cfg.alpha_lr or cfg.q_lr, fused=True)
        self.critic_step: Callable[..., tuple[torch.Tensor, ...]] = (
            self._discrete_critic_step if discrete else self._critic_step
        )
        self.actor_step: Callable[..., tuple[torch.Tensor, ...]] = (
            self._discrete_actor_step if discrete else self._actor_step
        )
        if cfg.compile:
            self.critic_step = torch.compile(self.critic_step)
            self.actor_step = torch.compile(self.actor_step)

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.detach().exp()

    def _fit_critic(
        self, q: torch.Tensor, target: torch.Tensor, weights: torch.Tensor | None
    ) -> tuple[torch.Tensor, ...]:
        """One optimizer step of the critics toward `target`; returns (loss, mean Q, grad norm, |TD| per sample)."""
        loss, td = sac_critic_loss(q, target, weights)
        self.critic_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = _grad_norm(self.critic_params, self.cfg.max_grad_norm)
        self.critic_optimizer.step()
        return loss.detach(), q.detach().mean(), grad_norm, td

    # Continuous actions -----------------------------------------------------------------------------

    def _critic_step(
        self,
        obs: torch.Tensor,
        actions: torch.Tensor,
        rewards: torch.Tensor,
        next_obs: torch.Tensor,
        stop: torch.Tensor,
        weights: torch.Tensor | None,
        members: torch.Tensor | None,
    ) -> tuple[torch.Tensor, ...]:
        """One critic update; returns (loss, mean Q, grad norm, |TD| per sample)."""
        assert isinstance(self.actor, SquashedGaussianActor)
        alpha = self.alpha
        with torch.no_grad():
            next_actions, next_log_prob = self.actor.sample(next_obs)
            next_q = self.critic_target(torch.cat([next_obs, next_actions], dim=1), members).squeeze(-1)
            target = sac_critic_target(
                rewards, stop, next_q, next_log_prob, alpha=alpha, gamma=self.cfg.gamma
            )
        q = self.critic(torch.cat([obs, actions], dim=1)).squeeze(-1)
        return self._fit_critic(q, target, weights)

    def _actor_step(
        self,
        obs: torch.Tensor,
        bc_obs: torch.Tensor | None = None,
        bc_actions: torch.Tensor | None = None,
        bc_weight: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, ...]:
        """One actor update (plus bc_weight x the demo batch's NLL when given: warm_start.bc.keep); returns
        (actor loss without the BC term, log π of the batch)."""
        assert isinstance(self.actor, SquashedGaussianActor)
        actions, log_prob = self.actor.sample(obs)
        q = self.critic(torch.cat([obs, actions], dim=1)).squeeze(-1)
        loss = sac_actor_loss(log_prob, q, self.alpha)
        total = loss
        if bc_obs is not None and bc_actions is not None and bc_weight is not None:
            total = loss + bc_weight * sac_actor_nll(self.actor, bc_obs, bc_actions).mean()
        # Gradients for the actor only: the critic's weight gradients are never computed here.
        grads = torch.autograd.grad(total, self.actor_params)
        _set_grads(self.actor_params, grads)
        if self.cfg.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(self.actor_params, self.cfg.max_grad_norm)
        self.actor_optimizer.step()
        return loss.detach(), log_prob.detach()

    # Discrete actions -------------------------------------------------------------------------------

    def _discrete_critic_step(
        self,
        obs: torch.Tensor,
        actions: torch.Tensor,
        rewards: torch.Tensor,
        next_obs: torch.Tensor,
        stop: torch.Tensor,
        weights: torch.Tensor | None,
        members: torch.Tensor | None,
    ) -> tuple[torch.Tensor, ...]:
        assert isinstance(self.actor, CategoricalActor)
        alpha = self.alpha
        with torch.no_grad():
            next_probs, next_log_probs = self.actor.probs_and_log_probs(next_obs)
            next_q = self.critic_target(next_obs, members)
            target = discrete_sac_critic_target(
                rewards, stop, next_q, next_probs, next_log_probs, alpha=alpha, gamma=self.cfg.gamma
            )
        q_all = self.critic(obs)
        index = actions.long().view(1, -1, 1).expand(q_all.shape[0], -1, 1)
        q = q_all.gather(2, index).squeeze(-1)
        return self._fit_critic(q, target, weights)

    def _discrete_actor_step(
        self,
        obs: torch.Tensor,
        bc_obs: torch.Tensor | None = None,
        bc_actions: torch.Tensor | None = None,
        bc_weight: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, ...]:
        """Returns (actor loss, E_π[log π] per sample): the expected log-probability drives alpha."""
        assert isinstance(self.actor, CategoricalActor)
        probs, log_probs = self.actor.probs_and_log_probs(obs)
        with torch.no_grad():
            q = self.critic(obs)
        loss = discrete_sac_actor_loss(probs, log_probs, q, self.alpha)
        total = loss
        if bc_obs is not None and bc_actions is not None and bc_weight is not None:
            total = loss + bc_weight * sac_actor_nll(self.actor, bc_obs, bc_actions).mean()
        self.actor_optimizer.zero_grad(set_to_none=True)
        total.backward()
        if self.cfg.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(self.actor_params, self.cfg.max_grad_norm)
        self.actor_optimizer.step()
        return loss.detach(), (probs * log_probs).sum(-1).detach()

    # Acting and bookkeeping -------------------------------------------------------------------------

    def update_alpha(self, log_prob: torch.Tensor) -> torch.Tensor:
        """Autotune α from the batch's log π (no-op returning 0 when α is fixed)."""
        if not self.cfg.autotune:
            return torch.zeros((), device=self.device)
        return update_alpha(
            self.log_alpha, self.alpha_optimizer, log_prob, self.target_entropy, self.cfg.alpha_floor
        )

    def update_targets(self) -> None:
        polyak_update(self.target_params, self.critic_params, self.cfg.tau)

    def state_dict(self) -> dict[str, Any]:
        return {
            "models": {
                "actor": self.actor.state_dict(),
                "critic": self.critic.state_dict(),
                "critic_target": self.critic_target.state_dict(),
                "log_alpha": self.log_alpha.detach(),
            },
            "optimizers": {
                "actor": self.actor_optimizer.state_dict(),
                "critic": self.critic_optimizer.state_dict(),
                "alpha": self.alpha_optimizer.state_dict(),
            },
        }

    def reset_critic(self) -> None:
        """Put the critics and their targets back to their initial weights, with fresh optimizer moments.

        The mitigation for a reward change on resume: a critic calibrated to the old reward misleads the actor
        (the failure catalogue's episode-length crash), so it is relearned from the replay buffer instead.
        """
        self.critic.load_state_dict(self._critic_init)
        self.critic_target.load_state_dict(self._critic_init)
        self.critic_optimizer.state.clear()

    def load_init_weights(self, state: dict[str, Any], *, source: str) -> None:
        """Take the actor's and critics' weights from another run's checkpoint (warm_start.init_from).

        The optimizers stay fresh: the new run's learning rates may differ, and Adam's moments and step count
        would scale its first updates to the old run's. The entropy temperature stays the config's (sac.alpha,
        autotune): entropy settings are among what the new run may change.
        """
        modules = {"actor": self.actor, "critic": self.critic, "critic_target": self.critic_target}
        load_weights(modules, state.get("models") or {}, source=source)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        models, optimizers = state["models"], state["optimizers"]
        self.actor.load_state_dict(models["actor"])
        self.critic.load_state_dict(models["critic"])
        self.critic_target.load_state_dict(models["critic_target"])
        with torch.no_grad():
            self.log_alpha.copy_(models["log_alpha"])
        self.actor_optimizer.load_state_dict(optimizers["actor"])
        self.critic_optimizer.load_state_dict(optimizers["critic"])
        self.alpha_optimizer.load_state_dict(optimizers["alpha"])
        # The config, not the checkpoint, sets learning rates and the alpha floor: a rollback that lowers the
        # learning rates or raises the floor (collapse mitigation) must take effect on the restored run.
        for optimizer, lr in (
            (self.actor_optimizer, self.cfg.policy_lr),
            (self.critic_optimizer, self.cfg.q_lr),
            (self.alpha_optimizer, self.cfg.alpha_lr or self.cfg.q_lr),
        ):
            for group in optimizer.param_groups:
                group["lr"] = lr
        clamp_log_alpha(self.log_alpha, self.cfg.alpha_floor)


# ---------------------------------------------------------------------------------------------------------
# Replay construction


def make_replay(cfg: SACConfig, envs: VecEnv, device: torch.device) -> ReplayBuffer:
    """The replay buffer `cfg.replay.kind` asks for, on `cfg.buffer_device` (auto: the training device)."""
    buffer_device = device if cfg.buffer_device == "auto" else torch.device(cfg.buffer_device)
    if buffer_device.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("sac.buffer_device is 'cuda' but CUDA is not available on this machine")
    discrete = envs.is_discrete
    common: dict[str, Any] = {
        "obs_dim": envs.obs_dim,
        "action_shape": () if discrete else (envs.action_dim,),
        "capacity": max(cfg.buffer_size, envs.num_envs),
        "num_envs": envs.num_envs,
        "device": buffer_device,
        "action_dtype": torch.long if discrete else torch.float32,
    }
    rep = cfg.replay
    if rep.kind == "uniform":
        return ReplayBuffer(**common)
    if rep.kind == "prioritized":
        return PrioritizedReplayBuffer(**common, alpha=rep.alpha, beta0=rep.beta0, eps=rep.eps)
    layout = envs.goal_layout
    if layout is None:
        raise ValueError(
            "sac.replay.kind 'her' needs a goal-conditioned env (Dict observations with observation, "
            "achieved_goal and desired_goal, and compute_reward); this env has plain observations"
        )
    return HindsightReplayBuffer(
        **common,
        achieved_goal=layout.achieved_goal,
        desired_goal=layout.desired_goal,
        reward_fn=lambda achieved, desired: envs.compute_reward(achieved, desired, None),
        k=rep.her_k,
        strategy=rep.her_strategy,
        terminated_fn=(
            (lambda achieved, desired: envs.compute_terminated(achieved, desired, None))
            if envs.knows_terminations
            else None
        ),
        bootstrap_at_done=cfg.bootstrap_at_done,
    )


# ---------------------------------------------------------------------------------------------------------
# Training-metric accumulation (tensors, so no .item() sync on every update)


_CRITIC_KEYS = ("losses/qf_loss", "losses/qf_mean_values", "losses/grad_norm")
_ACTOR_KEYS = ("losses/actor_loss", "losses/alpha", "losses/alpha_loss", "losses/entropy")


@dataclass
class _Accumulator:
    """Sums of per-update metrics since the last log, kept as tensors until the log reads them."""

    critic: torch.Tensor
    actor: torch.Tensor
    critic_count: int = 0
    actor_count: int = 0
    saturation: torch.Tensor | None = None
    saturation_count: int = 0
    episodes: list[dict[str, float]] = field(default_factory=list)

    @classmethod
    def empty(cls, device: torch.device) -> _Accumulator:
        return cls(
            critic=torch.zeros(len(_CRITIC_KEYS), device=device),
            actor=torch.zeros(len(_ACTOR_KEYS), device=device),
            saturation=torch.zeros((), device=device),
        )

    def flush(self) -> dict[str, float]:
        """The means since the last flush, then a reset."""
        metrics: dict[str, float] = {}
        if self.critic_count:
            metrics.update(zip(_CRITIC_KEYS, (self.critic / self.critic_count).tolist(), strict=True))
        if self.actor_count:
            metrics.update(zip(_ACTOR_KEYS, (self.actor / self.actor_count).tolist(), strict=True))
        if self.saturation is not None and self.saturation_count:
            metrics["train/action_saturation"] = float(self.saturation) / self.saturation_count
        if self.episodes:
            metrics["train/return"] = float(np.mean([e["return"] for e in self.episodes]))
            metrics["train/episode_len"] = float(np.mean([e["length"] for e in self.episodes]))
            for key in ("success_once", "success_at_end"):
                values = [e[key] for e in self.episodes if key in e]
                if values:
                    metrics[f"train/{key}"] = float(np.mean(values))
        self.critic.zero_()
        self.actor.zero_()
        if self.saturation is not None:
            self.saturation.zero_()
        self.critic_count = self.actor_count = self.saturation_count = 0
        self.episodes = []
        return metrics

    def state_dict(self) -> dict[str, Any]:
        return copy.deepcopy(vars(self))

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for key, value in copy.deepcopy(state).items():
            setattr(self, key, value)


# ---------------------------------------------------------------------------------------------------------
# The loop


def _next_multiple(step: int, every: int) -> int:
    return (step // every + 1) * every


def default_log_every(config: RunConfig) -> int:
    """Training-metric cadence: every 1,000 env steps, or every 50 iterations when iterations are larger."""
    cfg = config.sac
    assert cfg is not None
    per_iteration = config.env.num_envs * cfg.steps_per_env_per_iteration
    return max(1000, 50 * per_iteration)


def train(
    config: RunConfig,
    sink: TrainingSink,
    *,
    device: torch.device | None = None,
    resume: dict[str, Any] | None = None,
    run_replay: RunReplay | None = None,
    run_weights: RunWeights | None = None,
) -> TrainResult:
    """Train SAC per `config` on `device`, reporting through `sink`; `resume` is an earlier run's checkpoint.

    `run_replay` reads the saved replay of a run that `warm_start.replay_from` names (`run:ID`), `run_weights`
    the best checkpoint of the run `warm_start.init_from` names.

    The entry point (rl.train.train) sets torch's threads and passes the device it resolved; a direct call
    (a benchmark, a test) sets its own threads, and without `device` trains on the config's.
    """
    if config.algo != "sac" or config.sac is None:
        raise ValueError(f"rl.sac.train needs an algo 'sac' config, got algo '{config.algo}'")
    cfg = config.sac
    if device is None:
        device = resolve_device(config.device)
    seed_everything(config.seed)

    num_envs = config.env.num_envs
    envs = make_envs(config.env, num_envs=num_envs, seed=config.seed, device=device)
    eval_count = config.eval.num_envs or min(config.eval.episodes, 16)
    eval_envs = make_envs(config.env, num_envs=eval_count, seed=config.seed, device=device, for_eval=True)
    try:
        return _run(config, cfg, sink, envs, eval_envs, device, resume, run_replay, run_weights)
    finally:
        envs.close()
        eval_envs.close()


def _run(
    config: RunConfig,
    cfg: SACConfig,
    sink: TrainingSink,
    envs: VecEnv,
    eval_envs: VecEnv,
    device: torch.device,
    resume: dict[str, Any] | None,
    run_replay: RunReplay | None = None,
    run_weights: RunWeights | None = None,
) -> TrainResult:
    discrete = envs.is_discrete
    num_envs = envs.num_envs
    agent = SACAgent(cfg, obs_dim=envs.obs_dim, action_dim=envs.action_dim, discrete=discrete, device=device)
    replay = make_replay(cfg, envs, device)
    # warm_start.replay_from: offline data in a buffer of its own, mixed into every batch (never overwritten).
    offline = load_offline_replay(
        config,
        obs_dim=envs.obs_dim,
        action_shape=replay.action_shape,
        discrete=discrete,
        device=replay.device,
        run_replay=run_replay,
    )
    draw = (
        replay.sample
        if offline is None
        else MixedSampler(replay, offline, config.warm_start.replay_mix).sample
    )
    normalizer = ObsNormalizer(envs.obs_dim, device=device) if cfg.obs_normalization else None
    clock = TrainClock(device)
    acc = _Accumulator.empty(device)
    shapes = EnvShapes((envs.obs_dim,), replay.action_shape)
    bc_cfg = config.warm_start.bc
    # Demos are read at the start, and on a resume again only for the kept term (pre-training is not redone).
    bc_data = (
        load_bc_data(config, shapes=shapes, discrete=discrete, device=device)
        if bc_cfg is not None and (resume is None or bc_cfg.keep is not None)
        else None
    )
    bc_keep = bc_cfg.keep if bc_cfg is not None else None
    warm_record: dict[str, Any] = {}
    # A warm-started policy acts from the first step (warm_start.warmup): random actions would waste its start.
    random_warmup = not config.warm_start.warm_actor or config.warm_start.warmup == "random"

    log_every = config.log_every_steps or default_log_every(config)
    eval_every = config.eval.every_steps
    ckpt_every = config.checkpoint.every_steps
    global_step = 0
    updates = 0
    evals_done = 0
    last_eval: dict[str, float] = {}
    actor_hold_until = 0  # env step before which only the critic learns (re-warming after a critic reset)

    if resume is not None:
        global_step, updates, evals_done, last_eval, obs = _restore(
            resume, config, agent, replay, normalizer, clock, acc, envs
        )
        actor_hold_until = int(resume.get("sac", {}).get("actor_hold_until", 0))
        warm_record = dict(resume.get("warm_start") or {})
        if resume.get("reset_critic"):
            agent.reset_critic()
            actor_hold_until = global_step + max(cfg.learning_starts, cfg.batch_size)
    else:
        warm_record = _warm_start(config, agent, normalizer, bc_data, clock, sink, run_weights, shapes)
        obs = envs.reset(seed=config.seed)
    next_log = _next_multiple(global_step, log_every)
    next_eval = _next_multiple(global_step, eval_every)
    next_ckpt = _next_multiple(global_step, ckpt_every) if ckpt_every else None

    def normalized(x: torch.Tensor) -> torch.Tensor:
        return normalizer(x) if normalizer is not None else x

    @torch.no_grad()
    def policy(x: torch.Tensor) -> torch.Tensor:
        return agent.actor.deterministic(normalized(x))

    def checkpoint(step: int, metrics: dict[str, float]) -> None:
        state = _checkpoint_state(config, agent, replay, normalizer, clock, acc, envs, obs, step, updates)
        state["sac"].update(
            evals_done=evals_done, last_eval=dict(last_eval), actor_hold_until=actor_hold_until
        )
        if offline is not None:
            state["sac"]["offline_sources"] = [dict(source) for source in offline.sources]
        if warm_record:
            state["warm_start"] = copy.deepcopy(warm_record)
        sink.save_checkpoint(state, step=step, metrics=metrics)

    per_prioritized = isinstance(replay, PrioritizedReplayBuffer)
    action_low = -torch.ones(envs.action_dim, device=device)
    stop_reason: StopReason | None = None

    while global_step < config.total_timesteps:
        # Rollout: N envs × steps_per_env_per_iteration transitions, random actions until learning_starts.
        with clock.rollout(), torch.no_grad():
            for _ in range(cfg.steps_per_env_per_iteration):
                if normalizer is not None:
                    normalizer.update(obs)
                if global_step < cfg.learning_starts and random_warmup:
                    if discrete:
                        actions = torch.randint(envs.action_dim, (num_envs,), device=device)
                    else:
                        actions = torch.rand(num_envs, envs.action_dim, device=device) * 2.0 + action_low
                else:
                    actions = agent.actor.explore(normalized(obs))
                result = envs.step(actions)
                stop = stop_bootstrap_flag(result.terminated, result.truncated, cfg.bootstrap_at_done)
                if isinstance(replay, HindsightReplayBuffer):
                    replay.add(
                        obs, actions, result.reward, result.final_obs, stop,
                        episode_done=result.terminated | result.truncated,
                        terminated=result.terminated, truncated=result.truncated,
                    )  # fmt: skip
                else:
                    replay.add(obs, actions, result.reward, result.final_obs, stop)
                if not discrete:
                    assert acc.saturation is not None
                    acc.saturation += (actions.abs() > SATURATION_THRESHOLD).float().mean()
                    acc.saturation_count += 1
                if result.episodes:
                    acc.episodes.extend(result.episodes)
                obs = result.obs
                global_step += num_envs

        # Updates: grad_steps critic updates; actor + alpha every policy_frequency; targets every target freq.
        ready = global_step >= cfg.learning_starts and len(replay) >= min(
            cfg.batch_size, max(1, cfg.learning_starts)
        )
        if ready:
            with clock.update():
                if per_prioritized:
                    assert isinstance(replay, PrioritizedReplayBuffer)
                    replay.anneal_beta(global_step / config.total_timesteps)
                for _ in range(cfg.grad_steps_per_iteration):
                    batch = _prepare(draw(cfg.batch_size), normalizer, device)
                    members = draw_critics(cfg.num_q, cfg.min_q, device=device)
                    qf_loss, q_mean, grad_norm, td = agent.critic_step(
                        batch.obs,
                        batch.actions,
                        batch.rewards,
                        batch.next_obs,
                        batch.stop_bootstrap,
                        batch.weights if per_prioritized else None,
                        members,
                    )
                    if per_prioritized:
                        assert isinstance(replay, PrioritizedReplayBuffer)
                        replay.update_priorities(batch.indices, td.to(replay.device))
                    acc.critic += torch.stack((qf_loss, q_mean, grad_norm))
                    acc.critic_count += 1
                    updates += 1
                    if updates % cfg.policy_frequency == 0 and global_step >= actor_hold_until:
                        weight = kept_weight(bc_keep, global_step)
                        if bc_data is not None and weight > 0:
                            assert bc_cfg is not None
                            _, bc_obs, bc_actions = bc_data.sample(bc_cfg.batch_size)
                            bc_obs = normalizer(bc_obs) if normalizer is not None else bc_obs
                            bc_weight = torch.tensor(weight, device=device)
                            actor_loss, log_prob = agent.actor_step(batch.obs, bc_obs, bc_actions, bc_weight)
                        else:
                            actor_loss, log_prob = agent.actor_step(batch.obs)
                        alpha_loss = agent.update_alpha(log_prob)
                        acc.actor += torch.stack((actor_loss, agent.alpha, alpha_loss, -log_prob.mean()))
                        acc.actor_count += 1
                    if updates % cfg.target_network_frequency == 0:
                        agent.update_targets()

        if global_step >= next_log:
            metrics = acc.flush()
            metrics.update(clock.metrics(global_step))
            if bc_keep is not None:
                metrics["bc/weight"] = kept_weight(bc_keep, global_step)
            sink.log(metrics, step=global_step)
            next_log = _next_multiple(global_step, log_every)

        at_end = global_step >= config.total_timesteps
        if global_step >= next_eval or at_end:
            last_eval = evaluate(
                policy,
                eval_envs,
                config.eval.episodes,
                seed=config.seed + evals_done,
                recorder=eval_recorder(config, sink, step=global_step),
            )
            evals_done += 1
            # The training clock goes with each evaluation, so eval curves can be drawn on training wall time.
            sink.log({**last_eval, **clock.metrics(global_step)}, step=global_step)
            next_eval = _next_multiple(global_step, eval_every)
            if next_ckpt is None or at_end:
                checkpoint(global_step, last_eval)
        if next_ckpt is not None and global_step >= next_ckpt:
            if not at_end:
                checkpoint(global_step, last_eval)
            next_ckpt = _next_multiple(global_step, ckpt_every or 1)

        if not at_end:
            stop_reason = sink.should_stop()
            if stop_reason is not None:
                checkpoint(global_step, last_eval)
                break

    return TrainResult(
        final_step=global_step,
        eval_metrics=last_eval,
        stop_reason=stop_reason,
        rollout_time=clock.rollout_time,
        update_time=clock.update_time,
    )


def _warm_start(
    config: RunConfig,
    agent: SACAgent,
    normalizer: ObsNormalizer | None,
    bc_data: BCData | None,
    clock: TrainClock,
    sink: TrainingSink,
    run_weights: RunWeights | None,
    shapes: EnvShapes,
) -> dict[str, Any]:
    """A fresh run's warm starts before its first env step: init_from's weights, then BC pre-training of the
    actor (its time counts as update time); returns what the run's checkpoints record of them."""
    record: dict[str, Any] = {}
    init = read_init_checkpoint(config, run_weights=run_weights, shapes=shapes)
    if init is not None:
        spec = config.warm_start.init_from
        assert spec is not None
        agent.load_init_weights(init, source=spec)
        load_normaliser(normalizer, init.get("normalizers"), "obs", source=spec)
        record["init_from"] = init_record(init, spec)
    bc_cfg = config.warm_start.bc
    if bc_cfg is not None and bc_data is not None:
        if normalizer is not None:
            normalizer.update(bc_data.obs)
        actor = agent.actor

        def nll(obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
            return sac_actor_nll(actor, obs, actions)

        def loss(
            obs: torch.Tensor, actions: torch.Tensor, _rows: torch.Tensor
        ) -> tuple[torch.Tensor, torch.Tensor]:
            row_nll = nll(obs, actions)
            return row_nll.mean(), row_nll

        with clock.update():
            record["bc"] = pretrain(
                cfg=bc_cfg,
                data=bc_data,
                params=agent.actor_params,
                loss_fn=loss,
                nll=nll,
                normalize=normalizer if normalizer is not None else (lambda x: x),
                sink=sink,
            )
    return record


def _prepare(batch: Batch, normalizer: ObsNormalizer | None, device: torch.device) -> Batch:
    """Move a batch to the training device and normalize its observations with the current statistics."""
    if batch.obs.device != device:
        batch = Batch(*(t.to(device, non_blocking=True) for t in vars(batch).values()))
    if normalizer is not None:
        batch.obs = normalizer(batch.obs)
        batch.next_obs = normalizer(batch.next_obs)
    return batch


# ---------------------------------------------------------------------------------------------------------
# Checkpoints


def _checkpoint_state(
    config: RunConfig,
    agent: SACAgent,
    replay: ReplayBuffer,
    normalizer: ObsNormalizer | None,
    clock: TrainClock,
    acc: _Accumulator,
    envs: VecEnv,
    obs: torch.Tensor,
    step: int,
    updates: int,
) -> dict[str, Any]:
    """The checkpoint dict (rl.checkpoint's keys), deep-copied so later training never changes it."""
    state: dict[str, Any] = copy.deepcopy(agent.state_dict())
    state.update(
        algo="sac",
        config=config.model_dump(mode="json"),
        step=step,
        normalizers={"obs": normalizer.state_dict()} if normalizer is not None else {},
        rng=get_rng_state(),
        env_state=_env_snapshot(envs),
        clock=clock.state_dict(),
        replay=replay.state_dict() if config.checkpoint.save_replay else None,
        sac={"obs": obs.detach().cpu().clone(), "updates": updates, "accumulator": acc.state_dict()},
    )
    return state


def _env_snapshot(envs: VecEnv) -> Any | None:
    """The vector env's state for an exact resume, or None (the resume then starts fresh episodes)."""
    try:
        return envs.get_state()
    except (pickle.PicklingError, AttributeError, TypeError) as exc:
        warnings.warn(
            f"env state not saved in the checkpoint ({exc}); a resume starts fresh episodes", stacklevel=2
        )
        return None


def _restore(
    state: dict[str, Any],
    config: RunConfig,
    agent: SACAgent,
    replay: ReplayBuffer,
    normalizer: ObsNormalizer | None,
    clock: TrainClock,
    acc: _Accumulator,
    envs: VecEnv,
) -> tuple[int, int, int, dict[str, float], torch.Tensor]:
    """Load a checkpoint into the live objects; returns (step, updates, evals done, last eval, current obs).

    Exact when the checkpoint holds the replay buffer and the env state (picklable envs); otherwise the
    run continues from fresh episodes and, without replay, refills the buffer before updating again.
    """
    if state.get("algo") != "sac":
        raise ValueError(f"checkpoint is of algo {state.get('algo')!r}, not 'sac'")
    agent.load_state_dict(state)
    if normalizer is not None:
        if "obs" not in state.get("normalizers", {}):
            raise ValueError(
                "config enables sac.obs_normalization but the checkpoint has no observation statistics"
            )
        normalizer.load_state_dict(state["normalizers"]["obs"])
    if state.get("replay") is not None:
        replay.load_state_dict(state["replay"])
    clock.load_state_dict(state["clock"])
    extra = state["sac"]
    acc.load_state_dict(extra["accumulator"])
    set_rng_state(state["rng"])
    if state.get("env_state") is not None:
        envs.set_state(state["env_state"])
        obs = extra["obs"].to(envs.device)
    else:
        obs = envs.reset(seed=config.seed + int(state["step"]))
        if isinstance(replay, HindsightReplayBuffer):
            replay.close_running_episodes()  # fresh episodes: the stored ones must not run on into them
    return (
        int(state["step"]),
        int(extra["updates"]),
        int(extra.get("evals_done", 0)),
        dict(extra.get("last_eval", {})),
        obs,
    )
