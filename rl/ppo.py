"""Proximal Policy Optimization (clipped surrogate, GAE), reading top to bottom like CleanRL's ppo.py.

The shared pieces come from their own modules: envs (rl.envs), normalizers (rl.normalize), evaluation
(rl.evaluation), the clock (rl.timing), checkpoints (rl.checkpoint), seeding (rl.seeding). The maths has
names (`compute_gae`, `ppo_loss`) so it is tested against hand-computed values.

Choices worth knowing:
- Bootstrapping (`ppo.bootstrap_at_done`): "truncated" (default) adds γ·V(true final observation) at time
  limits and nothing at terminations; "always" bootstraps at terminations too (fixed-horizon tasks);
  "never" cuts the return at every episode end, as many older implementations do.
- Continuous actions are sampled from an unbounded Gaussian and clipped to [-1, 1] by the env; the stored
  action (and its log-prob) is the unclipped sample, as in CleanRL and SB3.
- Target KL (`ppo.target_kl`) stops the update at the first minibatch whose approx KL (k3 estimator)
  exceeds it (ManiSkill's variant; CleanRL checks once per epoch).
- Resume: the checkpoint holds the envs' state where the vector env can be pickled (Gymnasium sync and
  CartPole's native env), and then a resumed run is bit-for-bit the uninterrupted one on the same CPU.
  Async and ManiSkill envs cannot be pickled: they are reset on resume (seeded from the run seed and the
  step), so the run continues correctly but not identically.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from rl.bc import BCData, gaussian_nll, kept_weight, load_bc_data, pretrain
from rl.config import PPOConfig, RunConfig
from rl.demos import EnvShapes
from rl.device import resolve_device
from rl.envs import VecEnv, make_envs
from rl.evaluation import evaluate
from rl.init_from import RunWeights, init_record, load_normaliser, load_weights, read_init_checkpoint
from rl.normalize import ObsNormalizer, RewardNormalizer
from rl.recording import eval_recorder
from rl.result import TrainResult
from rl.seeding import get_rng_state, seed_everything, set_rng_state
from rl.sink import TrainingSink
from rl.timing import TrainClock

_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


# ---------------------------------------------------------------------------------------------------------
# The agent


# Iterations after a critic reset in which only the value function learns (the policy's advantages are zero):
# a fresh critic needs a few rollouts before its advantages say more than noise.
REWARM_ITERATIONS = 3


def _orthogonal_linear(in_dim: int, out_dim: int, *, gain: float) -> nn.Linear:
    """A Linear layer with orthogonal weights of the given gain and zero bias."""
    linear = nn.Linear(in_dim, out_dim)
    nn.init.orthogonal_(linear.weight, gain=gain)
    nn.init.zeros_(linear.bias)
    return linear


class PPOAgent(nn.Module):
    """Actor and critic MLPs of the same widths evaluated together, one batched matmul per hidden layer.

    The two towers' hidden weights are stacked ([2, in, out]: tower 0 the actor, 1 the critic) and run with
    `torch.baddbmm`, so a forward pass of both networks costs one op per layer instead of two; on a CPU at PPO's
    sizes per-op overhead, not arithmetic, is most of the update time. The towers share no parameters, so this
    is exactly two separate MLPs (orthogonal init, as CleanRL). Gaussian with a state-free log-std, or categorical.
    """

    def __init__(self, obs_dim: int, action_dim: int, *, discrete: bool, cfg: PPOConfig) -> None:
        super().__init__()
        self.discrete = discrete
        # In place on each layer's fresh output: one allocation fewer per layer (both save what backward needs).
        self._act_ = torch.Tensor.tanh_ if cfg.activation == "tanh" else torch.Tensor.relu_
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        last = obs_dim
        for width in cfg.hidden_sizes:
            weight = torch.empty(2, last, width)
            for tower in range(2):
                init = torch.empty(width, last)
                nn.init.orthogonal_(init, gain=math.sqrt(2.0))
                weight[tower] = init.T
            self.weights.append(nn.Parameter(weight))
            self.biases.append(nn.Parameter(torch.zeros(2, 1, width)))
            last = width
        # A small last-layer gain starts the policy near uniform/zero-mean (CleanRL, ManiSkill).
        self.actor_head = _orthogonal_linear(last, action_dim, gain=0.01)
        self.critic_head = _orthogonal_linear(last, 1, gain=1.0)
        self.log_std = None if discrete else nn.Parameter(torch.full((action_dim,), float(cfg.log_std_init)))
        # The same Parameter objects as a plain tuple: iterating ParameterLists costs more than the tiny
        # matmuls of a rollout step (load_state_dict copies in place, so these stay the live weights).
        self._hidden = tuple(zip(self.weights, self.biases, strict=True))

    @torch.no_grad()
    def reset_critic(self, optimizer: torch.optim.Optimizer | None = None) -> None:
        """Fresh initial weights for the critic tower and head (the actor is kept), with fresh optimizer moments.

        The mitigation for a reward change on resume or a rollback: a value function calibrated to the old
        reward gives the actor wrong advantages, so it is relearned from new rollouts (see the re-warm in
        `train`). The critic's slices of the stacked hidden weights get the same orthogonal init as at creation.
        """
        for weight, bias in self._hidden:
            init = torch.empty(weight.shape[2], weight.shape[1])
            nn.init.orthogonal_(init, gain=math.sqrt(2.0))
            weight[1].copy_(init.T)
            bias[1].zero_()
        fresh = _orthogonal_linear(self.critic_head.in_features, 1, gain=1.0)
        self.critic_head.weight.copy_(fresh.weight)
        self.critic_head.bias.copy_(fresh.bias)
        if optimizer is None:
            return

        def fresh_moments(param: torch.Tensor, part: int | None) -> None:
            """Zero Adam's moments of a parameter (of its critic slice `part` for the stacked towers)."""
            state = optimizer.state.get(param, {})
            for name in ("exp_avg", "exp_avg_sq"):
                moment = state.get(name)
                if moment is not None:
                    (moment if part is None else moment[part]).zero_()
            if part is None and isinstance(state.get("step"), torch.Tensor):
                state["step"].zero_()  # the head is a parameter of its own: a fresh Adam from its first step

        for weight, bias in self._hidden:
            fresh_moments(weight, 1)
            fresh_moments(bias, 1)
        for param in self.critic_head.parameters():
            fresh_moments(param, None)
        # The stacked towers share one Adam step count with the actor, so the critic's zeroed moments would be
        # bias-corrected as if they were old: its first update ~3x the learning rate and above 1x for
        # thousands of steps. `correct_fresh_critic` redoes those slices' updates with their own count.
        self.critic_fresh_steps = 0

    critic_fresh_steps: int | None = (
        None  # optimizer steps since the critic's moments were zeroed, while counted
    )

    @torch.no_grad()
    def correct_fresh_critic(self, optimizer: torch.optim.Optimizer) -> None:
        """After an optimizer step: give the critic's slices of the stacked towers the update a fresh Adam
        would have made (bias-corrected by the steps since `reset_critic`, not by the shared count).

        Adam moves a parameter by lr * m / (1 - b1^t) / (sqrt(v / (1 - b2^t)) + eps). The critic slices' moments
        were zeroed at the reset, so their t is the steps since; the update just made with the shared t is
        recomputed from the stored moments and swapped for the right one. Counting stops once the two
        corrections agree to 1e-4 (a few thousand steps after the reset).
        """
        if self.critic_fresh_steps is None:
            return
        self.critic_fresh_steps += 1
        s = self.critic_fresh_steps
        done = True
        for group in optimizer.param_groups:
            beta1, beta2 = group["betas"]
            lr, eps = float(group["lr"]), float(group["eps"])
            own1, own2 = 1.0 - beta1**s, 1.0 - beta2**s
            for weight, bias in self._hidden:
                for param in (weight, bias):
                    state = optimizer.state.get(param)
                    if not state or "exp_avg" not in state:
                        continue
                    t = float(state["step"])
                    shared1, shared2 = 1.0 - beta1**t, 1.0 - beta2**t
                    m, v = state["exp_avg"][1], state["exp_avg_sq"][1]
                    made = m / shared1 / (v.sqrt() / math.sqrt(shared2) + eps)
                    right = m / own1 / (v.sqrt() / math.sqrt(own2) + eps)
                    param[1].add_(made - right, alpha=lr)
                    done = done and abs(own1 / shared1 - 1) < 1e-4 and abs(own2 / shared2 - 1) < 1e-4
        if done:
            self.critic_fresh_steps = None

    def _tower(self, obs: torch.Tensor, tower: int) -> torch.Tensor:
        """The hidden features of one tower alone (0 actor, 1 critic), for passes that need only one."""
        h = obs
        for weight, bias in self._hidden:
            h = self._act_(torch.addmm(bias[tower], h, weight[tower]))
        return h

    def _heads(self, actor_h: torch.Tensor, critic_h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Actor output and state value from each tower's last features (addmm: what nn.Linear computes)."""
        actor, critic = self.actor_head, self.critic_head
        out = torch.addmm(actor.bias, actor_h, actor.weight.t())
        return out, torch.addmm(critic.bias, critic_h, critic.weight.t()).squeeze(-1)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Actor output (logits or Gaussian mean) and state value, both towers in one pass."""
        if not self._hidden:
            return self._heads(obs, obs)
        h = obs.unsqueeze(0).expand(2, *obs.shape)
        for weight, bias in self._hidden:
            h = self._act_(torch.baddbmm(bias, h, weight))
        return self._heads(h[0], h[1])

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """The state value (critic tower only)."""
        return self.critic_head(self._tower(obs, 1)).squeeze(-1)

    def deterministic_action(self, obs: torch.Tensor) -> torch.Tensor:
        """The mode of the policy: what evaluation runs."""
        out = self.actor_head(self._tower(obs, 0))
        return out.argmax(dim=-1) if self.discrete else out

    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """A sampled action, its log-prob and the state value (one pass of each network)."""
        out, value = self(obs)
        if self.discrete:
            logits = out.log_softmax(dim=-1)
            action = torch.multinomial(logits.exp(), 1).squeeze(-1)
            return action, logits.gather(-1, action.unsqueeze(-1)).squeeze(-1), value
        assert self.log_std is not None
        std = self.log_std.exp()
        noise = torch.randn_like(out)
        action = out + std * noise
        logprob = (-0.5 * noise.square() - self.log_std - _LOG_SQRT_2PI).sum(-1)
        return action, logprob, value

    def action_nll(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """−log π(a|s) per row (actor tower only): behaviour cloning's loss (rl.bc)."""
        out = self.actor_head(self._tower(obs, 0))
        if self.discrete:
            return -out.log_softmax(dim=-1).gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)
        assert self.log_std is not None
        return gaussian_nll(out, self.log_std.expand_as(out), actions)

    def evaluate_actions(
        self, obs: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Log-prob and entropy of given actions under the current policy, and the state value."""
        out, value = self(obs)
        if self.discrete:
            logits = out.log_softmax(dim=-1)
            logprob = logits.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)
            entropy = -(logits.exp() * logits).sum(-1)
            return logprob, entropy, value
        assert self.log_std is not None
        z = (actions - out) / self.log_std.exp()
        logprob = (-0.5 * z.square() - self.log_std - _LOG_SQRT_2PI).sum(-1)
        entropy = (0.5 + _LOG_SQRT_2PI + self.log_std).sum().expand(obs.shape[0])
        return logprob, entropy, value


# ---------------------------------------------------------------------------------------------------------
# The maths


def compute_gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_values: torch.Tensor,
    cut_bootstrap: torch.Tensor,
    episode_end: torch.Tensor,
    *,
    gamma: float,
    gae_lambda: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalized advantage estimates and returns for a rollout of shape [T, N].

    `next_values[t]` is V of the true next observation of step t (the final observation where an episode
    ended, so a truncated episode bootstraps from where it really stopped); `cut_bootstrap[t]` drops that
    value (terminations); `episode_end[t]` stops the advantage trace from leaking into the next episode.
    Returns (advantages, returns = advantages + values).
    """
    steps = rewards.shape[0]
    keep_value = 1.0 - cut_bootstrap.float()
    keep_trace = 1.0 - episode_end.float()
    deltas = rewards + gamma * keep_value * next_values - values
    advantages = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in reversed(range(steps)):
        last = deltas[t] + gamma * gae_lambda * keep_trace[t] * last
        advantages[t] = last
    return advantages, advantages + values


@dataclass
class PPOLossTerms:
    """The total loss and the diagnostics the trainer logs (all scalar tensors)."""

    loss: torch.Tensor
    policy_loss: torch.Tensor
    value_loss: torch.Tensor
    entropy: torch.Tensor
    approx_kl: torch.Tensor
    clip_fraction: torch.Tensor

    def stats(self, grad_norm: torch.Tensor) -> torch.Tensor:
        """The logged diagnostics as one detached vector (no host sync): the losses, KL, clip fraction, grad norm."""
        return torch.stack(
            [
                self.policy_loss.detach(),
                self.value_loss.detach(),
                self.entropy.detach(),
                self.approx_kl,
                self.clip_fraction,
                grad_norm.detach(),
            ]
        )


def ppo_loss(
    new_logprob: torch.Tensor,
    old_logprob: torch.Tensor,
    advantages: torch.Tensor,
    new_values: torch.Tensor,
    old_values: torch.Tensor,
    returns: torch.Tensor,
    entropy: torch.Tensor,
    *,
    clip_coef: float,
    clip_vloss: bool,
    vf_coef: float,
    ent_coef: float,
) -> PPOLossTerms:
    """Clipped surrogate + (optionally clipped) value loss − entropy bonus, with approx KL (k3) and clip fraction.

    value_loss = ½·mean((V − R)²), or with clip_vloss ½·mean(max((V − R)², (V_old + clip(V − V_old, ±c) − R)²)).
    approx_kl = mean((r − 1) − log r), the unbiased, always-positive k3 estimator of KL(old ‖ new).
    """
    log_ratio = new_logprob - old_logprob
    ratio = log_ratio.exp()
    surrogate = torch.max(-advantages * ratio, -advantages * ratio.clamp(1 - clip_coef, 1 + clip_coef))
    policy_loss = surrogate.mean()
    if clip_vloss:
        clipped = old_values + (new_values - old_values).clamp(-clip_coef, clip_coef)
        value_loss = 0.5 * torch.max((new_values - returns).square(), (clipped - returns).square()).mean()
    else:
        value_loss = 0.5 * (new_values - returns).square().mean()
    entropy_mean = entropy.mean()
    loss = policy_loss - ent_coef * entropy_mean + vf_coef * value_loss
    with torch.no_grad():
        approx_kl = ((ratio - 1) - log_ratio).mean()
        clip_fraction = ((ratio - 1).abs() > clip_coef).float().mean()
    return PPOLossTerms(loss, policy_loss, value_loss, entropy_mean, approx_kl, clip_fraction)


def explained_variance(predicted: torch.Tensor, target: torch.Tensor) -> float:
    """1 − Var(target − predicted) / Var(target): 1 is a perfect critic, ≤ 0 no better than a constant."""
    var = target.var()
    if var.item() == 0:
        return float("nan")
    return float(1 - (target - predicted).var() / var)


# ---------------------------------------------------------------------------------------------------------
# The update


def update_minibatch(
    agent: PPOAgent,
    optimizer: torch.optim.Optimizer,
    obs: torch.Tensor,
    actions: torch.Tensor,
    old_logprob: torch.Tensor,
    advantages: torch.Tensor,
    returns: torch.Tensor,
    old_values: torch.Tensor,
    cfg: PPOConfig,
    clip_coef: float,
    bc_obs: torch.Tensor | None = None,
    bc_actions: torch.Tensor | None = None,
    bc_weight: torch.Tensor | None = None,
) -> tuple[PPOLossTerms, torch.Tensor]:
    """One gradient step on one minibatch (plus bc_weight x the NLL of a demo batch in the policy loss when
    given: warm_start.bc.keep); returns the loss terms (without the BC term) and the gradient norm before
    clipping."""
    new_logprob, entropy, new_values = agent.evaluate_actions(obs, actions)
    if cfg.norm_adv:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    terms = ppo_loss(
        new_logprob,
        old_logprob,
        advantages,
        new_values,
        old_values,
        returns,
        entropy,
        clip_coef=clip_coef,
        clip_vloss=cfg.clip_vloss,
        vf_coef=cfg.vf_coef,
        ent_coef=cfg.ent_coef,
    )
    total = terms.loss
    if bc_obs is not None and bc_actions is not None and bc_weight is not None:
        total = total + bc_weight * agent.action_nll(bc_obs, bc_actions).mean()
    optimizer.zero_grad(set_to_none=True)
    total.backward()
    max_norm = cfg.max_grad_norm if cfg.max_grad_norm is not None else float("inf")
    grad_norm = nn.utils.clip_grad_norm_(agent.parameters(), max_norm)
    optimizer.step()
    return terms, grad_norm


# ---------------------------------------------------------------------------------------------------------
# Training


def _warm_start(
    config: RunConfig,
    agent: PPOAgent,
    obs_norm: ObsNormalizer | None,
    rew_norm: RewardNormalizer | None,
    bc_data: BCData | None,
    clock: TrainClock,
    sink: TrainingSink,
    run_weights: RunWeights | None,
    shapes: EnvShapes,
) -> dict[str, Any]:
    """A fresh run's warm starts before its first rollout: init_from's weights and normaliser statistics, then
    BC pre-training of the policy and value head (its time counts as update time); returns what the run's
    checkpoints record of them."""
    cfg = config.ppo
    assert cfg is not None
    record: dict[str, Any] = {}
    init = read_init_checkpoint(config, run_weights=run_weights, shapes=shapes)
    if init is not None:
        spec = config.warm_start.init_from
        assert spec is not None
        # Only the weights: a fresh optimizer, since the new run's learning rate may differ and Adam's moments
        # and step count would size its first updates for the old run.
        load_weights({"agent": agent}, init.get("models") or {}, source=spec)
        load_normaliser(obs_norm, init.get("normalizers"), "obs", source=spec)
        load_normaliser(rew_norm, init.get("normalizers"), "reward", source=spec)
        record["init_from"] = init_record(init, spec)
    bc_cfg = config.warm_start.bc
    if bc_cfg is None or bc_data is None:
        return record
    if obs_norm is not None:
        obs_norm.update(bc_data.obs)
    scale = 1.0
    if rew_norm is not None:
        # The critic learns normalised rewards: fit it to the demos' returns on the scale RL will use.
        rew_norm.rms.update(bc_data.running_returns(cfg.gamma).to(rew_norm.rms.mean.device))
        scale = 1.0 / math.sqrt(float(rew_norm.rms.var) + rew_norm.epsilon)
    returns = bc_data.returns_to_go(cfg.gamma, scale=scale)

    def normalize(x: torch.Tensor) -> torch.Tensor:
        return obs_norm(x) if obs_norm is not None else x

    def loss(
        obs: torch.Tensor, actions: torch.Tensor, rows: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        row_nll = agent.action_nll(obs, actions)
        value_loss = 0.5 * (agent.value(obs) - returns[rows]).square().mean()
        return row_nll.mean() + cfg.vf_coef * value_loss, row_nll

    with clock.update():
        record["bc"] = pretrain(
            cfg=bc_cfg,
            data=bc_data,
            params=list(agent.parameters()),
            loss_fn=loss,
            nll=agent.action_nll,
            normalize=normalize,
            sink=sink,
        )
    return record


@dataclass
class _Rollout:
    """Rollout storage, [T, N, ...], preallocated once."""

    obs: torch.Tensor
    actions: torch.Tensor
    logprobs: torch.Tensor
    rewards: torch.Tensor
    values: torch.Tensor
    final_obs: torch.Tensor
    terminated: torch.Tensor
    ended: torch.Tensor


def _new_rollout(steps: int, envs: VecEnv, device: torch.device) -> _Rollout:
    n = envs.num_envs
    action_shape: tuple[int, ...] = (steps, n) if envs.is_discrete else (steps, n, envs.action_dim)
    zeros = lambda *shape: torch.zeros(shape, device=device)  # noqa: E731
    return _Rollout(
        obs=zeros(steps, n, envs.obs_dim),
        actions=torch.zeros(
            action_shape, device=device, dtype=torch.long if envs.is_discrete else torch.float32
        ),
        logprobs=zeros(steps, n),
        rewards=zeros(steps, n),
        values=zeros(steps, n),
        final_obs=zeros(steps, n, envs.obs_dim),
        terminated=torch.zeros((steps, n), device=device, dtype=torch.bool),
        ended=torch.zeros((steps, n), device=device, dtype=torch.bool),
    )


def _current(obs: torch.Tensor | None) -> torch.Tensor:
    """The rollout's current observation, which exists once the envs were reset (before any checkpoint)."""
    if obs is None:
        raise RuntimeError("no current observation: the envs were never reset")
    return obs


def _eval_seed(seed: int, eval_index: int) -> int:
    # A function of the run seed and the evaluation's index, so a resumed run evaluates on the same episodes.
    return seed * 100_003 + 7919 * (eval_index + 1)


def train(
    config: RunConfig,
    sink: TrainingSink,
    *,
    device: torch.device | None = None,
    resume: dict[str, Any] | None = None,
    run_weights: RunWeights | None = None,
) -> TrainResult:
    """Train PPO on `config` to config.total_timesteps on `device`, reporting to `sink` (see rl.train.train).

    `run_weights` reads the best checkpoint of the run `warm_start.init_from` names.

    The entry point (rl.train.train) sets torch's threads and passes the device it resolved; a direct call
    sets its own threads, and without `device` trains on the config's.
    """
    cfg = config.ppo
    assert cfg is not None
    started = time.perf_counter()
    if device is None:
        device = resolve_device(config.device)
    seed_everything(config.seed)

    num_envs = config.env.num_envs
    envs = make_envs(config.env, num_envs=num_envs, seed=config.seed, device=device)
    eval_envs = make_envs(
        config.env,
        num_envs=config.eval.num_envs or min(config.eval.episodes, 16),
        seed=config.seed,
        device=device,
        for_eval=True,
    )
    try:
        return _train_loop(config, cfg, sink, envs, eval_envs, device, resume, started, run_weights)
    finally:
        envs.close()
        eval_envs.close()


def _train_loop(
    config: RunConfig,
    cfg: PPOConfig,
    sink: TrainingSink,
    envs: VecEnv,
    eval_envs: VecEnv,
    device: torch.device,
    resume: dict[str, Any] | None,
    started: float,
    run_weights: RunWeights | None = None,
) -> TrainResult:
    num_envs, steps = envs.num_envs, cfg.num_steps
    batch_size = num_envs * steps
    if cfg.num_minibatches > batch_size:
        raise ValueError(
            f"ppo.num_minibatches ({cfg.num_minibatches}) exceeds the rollout batch "
            f"(env.num_envs × ppo.num_steps = {batch_size})"
        )
    minibatch_size = batch_size // cfg.num_minibatches
    num_iterations = max(1, math.ceil(config.total_timesteps / batch_size))

    agent = PPOAgent(envs.obs_dim, envs.action_dim, discrete=envs.is_discrete, cfg=cfg).to(device)
    # fused: one kernel for all parameters instead of a few small ops per parameter tensor.
    optimizer = torch.optim.Adam(agent.parameters(), lr=cfg.learning_rate, eps=1e-5, fused=True)
    obs_norm = ObsNormalizer(envs.obs_dim, device=device) if cfg.obs_normalization else None
    rew_norm = (
        RewardNormalizer(num_envs, gamma=cfg.gamma, device=device) if cfg.reward_normalization else None
    )
    clock = TrainClock(device)
    buf = _new_rollout(steps, envs, device)
    update_fn = torch.compile(update_minibatch) if cfg.compile else update_minibatch

    shapes = EnvShapes((envs.obs_dim,), () if envs.is_discrete else (envs.action_dim,))
    bc_cfg = config.warm_start.bc
    # Demos are read at the start, and on a resume again only for the kept term (pre-training is not redone).
    bc_data = (
        load_bc_data(config, shapes=shapes, discrete=envs.is_discrete, device=device)
        if bc_cfg is not None and (resume is None or bc_cfg.keep is not None)
        else None
    )
    bc_keep = bc_cfg.keep if bc_cfg is not None else None
    warm_record: dict[str, Any] = {}

    eval_every = config.eval.every_steps
    ckpt_every = config.checkpoint.every_steps
    log_every = config.log_every_steps or 1
    iteration, global_step, eval_index = 0, 0, 0
    last_eval: dict[str, float] = {}
    next_obs: torch.Tensor | None = None
    policy_hold_until = 0  # iteration up to which only the critic learns (re-warming after a reset)
    if resume is not None:
        state = resume
        agent.load_state_dict(state["models"]["agent"])
        optimizer.load_state_dict(state["optimizers"]["agent"])
        # The config, not the checkpoint, sets the learning rate: a rollback that lowers it (collapse
        # mitigation) or a resume that changes it must take effect (annealing rescales it below).
        for group in optimizer.param_groups:
            group["lr"] = cfg.learning_rate
        # A resumed policy was trained on normalised inputs: fresh statistics would feed it other observations
        # (and the critic other reward scales) without a word, so a checkpoint without them is refused.
        saved = state.get("normalizers") or {}
        for name, norm, field in (
            ("obs", obs_norm, "obs_normalization"),
            ("reward", rew_norm, "reward_normalization"),
        ):
            if norm is None:
                continue
            if saved.get(name) is None:
                raise ValueError(
                    f"config enables ppo.{field} but the checkpoint has no {name} normaliser statistics "
                    f"(it was trained without it); set ppo.{field}: false to resume from it"
                )
            norm.load_state_dict(saved[name])
        clock.load_state_dict(state["clock"])
        iteration, global_step, eval_index = state["iteration"], state["step"], state["eval_index"]
        last_eval = dict(state.get("eval_metrics", {}))
        set_rng_state(state["rng"])
        if state.get("env_state") is not None and envs.get_state() is not None:
            envs.set_state(state["env_state"])
            next_obs = state["next_obs"].to(device)
        policy_hold_until = int(state.get("policy_hold_until", 0))
        agent.critic_fresh_steps = state.get("critic_fresh_steps")
        if state.get("reset_critic"):
            agent.reset_critic(optimizer)
            policy_hold_until = iteration + REWARM_ITERATIONS
        warm_record = dict(state.get("warm_start") or {})
    else:
        warm_record = _warm_start(
            config, agent, obs_norm, rew_norm, bc_data, clock, sink, run_weights, shapes
        )
    if next_obs is None:
        next_obs = envs.reset(seed=config.seed if resume is None else config.seed + global_step)
    next_eval = (global_step // eval_every + 1) * eval_every
    next_ckpt = (global_step // ckpt_every + 1) * ckpt_every if ckpt_every else None

    def checkpoint_state() -> dict[str, Any]:
        # Deep copies: state_dict() tensors alias the live parameters, and a sink may keep the dict in memory.
        return copy.deepcopy(
            {
                "algo": "ppo",
                "config": config.model_dump(mode="json"),
                "step": global_step,
                "iteration": iteration,
                "policy_hold_until": policy_hold_until,
                "critic_fresh_steps": agent.critic_fresh_steps,
                "eval_index": eval_index,
                "eval_metrics": dict(last_eval),
                "models": {"agent": agent.state_dict()},
                "optimizers": {"agent": optimizer.state_dict()},
                "normalizers": {
                    "obs": obs_norm.state_dict() if obs_norm is not None else None,
                    "reward": rew_norm.state_dict() if rew_norm is not None else None,
                },
                "rng": get_rng_state(),
                "env_state": envs.get_state(),
                "next_obs": _current(next_obs).cpu().clone(),
                "clock": clock.state_dict(),
                **({"warm_start": warm_record} if warm_record else {}),
            }
        )

    def normalize(x: torch.Tensor) -> torch.Tensor:
        return obs_norm(x) if obs_norm is not None else x

    def policy_fn(x: torch.Tensor) -> torch.Tensor:
        return agent.deterministic_action(normalize(x))

    stop_reason = None
    cut_at_end = cfg.bootstrap_at_done
    while iteration < num_iterations:
        iteration += 1
        remaining = 1.0 - (iteration - 1) / num_iterations
        if cfg.anneal_lr:
            optimizer.param_groups[0]["lr"] = cfg.learning_rate * remaining
        clip_coef = cfg.clip_coef * remaining if cfg.anneal_clip else cfg.clip_coef
        episodes: list[dict[str, float]] = []

        with clock.rollout(), torch.no_grad():
            for t in range(steps):
                if obs_norm is not None:
                    obs_norm.update(next_obs)
                obs_in = normalize(next_obs)
                action, logprob, value = agent.sample(obs_in)
                buf.obs[t] = obs_in
                buf.actions[t] = action
                buf.logprobs[t] = logprob
                buf.values[t] = value
                result = envs.step(action)
                ended = result.terminated | result.truncated
                reward = result.reward
                if rew_norm is not None:
                    reward = rew_norm(reward, ended)
                buf.rewards[t] = reward
                buf.terminated[t] = result.terminated
                buf.ended[t] = ended
                if result.episodes:
                    episodes.extend(result.episodes)
                # The true final observation (normalized with this step's statistics), valued after the loop.
                buf.final_obs[t] = normalize(result.final_obs)
                next_obs = result.obs
            global_step += batch_size

        # Advantages are learning, not acting: they count as update time (the rollout is the env-stepping loop,
        # as the fast-SAC study times it).
        with clock.update(), torch.no_grad():
            next_value = agent.value(normalize(next_obs))
            next_values = torch.cat([buf.values[1:], next_value.unsqueeze(0)])
            # V(true final observation) where an episode ended, for bootstrapping where it was cut: one critic
            # pass over those observations of the whole rollout (the weights do not change during it) instead
            # of one pass per step where an episode ended.
            next_values[buf.ended] = agent.value(buf.final_obs[buf.ended])
            if cut_at_end == "truncated":
                cut = buf.terminated
            elif cut_at_end == "never":
                cut = buf.ended
            else:
                cut = torch.zeros_like(buf.ended)
            advantages, returns = compute_gae(
                buf.rewards,
                buf.values,
                next_values,
                cut,
                buf.ended,
                gamma=cfg.gamma,
                gae_lambda=cfg.gae_lambda,
            )

        with clock.update():
            b_obs = buf.obs.reshape(batch_size, -1)
            b_actions = buf.actions.reshape(batch_size, *buf.actions.shape[2:])
            b_logprobs, b_values = buf.logprobs.reshape(-1), buf.values.reshape(-1)
            b_adv, b_returns = advantages.reshape(-1), returns.reshape(-1)
            if iteration <= policy_hold_until:
                b_adv = torch.zeros_like(b_adv)  # a freshly reset critic's advantages are noise: fit it first
            bc_weight = kept_weight(bc_keep, global_step - batch_size)  # the step the rollout started at
            stats: list[torch.Tensor] = []
            for _epoch in range(cfg.update_epochs):
                # One minibatch is the whole batch: shuffling it would change nothing but the summation order.
                if cfg.num_minibatches > 1:
                    order = torch.randperm(batch_size, device=device)
                    e_obs, e_actions, e_logprobs = b_obs[order], b_actions[order], b_logprobs[order]
                    e_adv, e_returns, e_values = b_adv[order], b_returns[order], b_values[order]
                else:
                    e_obs, e_actions, e_logprobs = b_obs, b_actions, b_logprobs
                    e_adv, e_returns, e_values = b_adv, b_returns, b_values
                for start in range(0, minibatch_size * cfg.num_minibatches, minibatch_size):
                    mb = slice(start, start + minibatch_size)
                    bc_terms: tuple[torch.Tensor, ...] = ()
                    if bc_data is not None and bc_weight > 0:
                        assert bc_cfg is not None
                        _, bc_obs, bc_actions = bc_data.sample(bc_cfg.batch_size)
                        bc_terms = (normalize(bc_obs), bc_actions, torch.tensor(bc_weight, device=device))
                    terms, grad_norm = update_fn(
                        agent,
                        optimizer,
                        e_obs[mb],
                        e_actions[mb],
                        e_logprobs[mb],
                        e_adv[mb],
                        e_returns[mb],
                        e_values[mb],
                        cfg,
                        clip_coef,
                        *bc_terms,
                    )
                    agent.correct_fresh_critic(optimizer)
                    stats.append(terms.stats(grad_norm))
                    if cfg.target_kl is not None and terms.approx_kl.item() > cfg.target_kl:
                        break
                else:
                    continue
                break  # target KL reached: the remaining epochs are skipped too
            count = len(stats)
            sums = torch.stack(stats).sum(0)

        if iteration % log_every == 0 or iteration == num_iterations or episodes:
            means = (sums / max(count, 1)).tolist()
            metrics: dict[str, float] = {}
            if iteration % log_every == 0 or iteration == num_iterations:
                metrics.update(
                    {
                        "losses/policy_loss": means[0],
                        "losses/value_loss": means[1],
                        "losses/entropy": means[2],
                        "losses/approx_kl": means[3],
                        "losses/clip_fraction": means[4],
                        "losses/grad_norm": means[5],
                        "losses/explained_variance": explained_variance(b_values, b_returns),
                        "losses/update_fraction": count / (cfg.update_epochs * cfg.num_minibatches),
                        "train/learning_rate": float(optimizer.param_groups[0]["lr"]),
                        **clock.metrics(global_step),
                    }
                )
                if bc_keep is not None:
                    metrics["bc/weight"] = bc_weight
                if not envs.is_discrete:
                    saturated = (buf.actions.clamp(-1.0, 1.0).abs() > 0.99).float().mean()
                    metrics["train/action_saturation"] = float(saturated)
            if episodes:
                metrics["train/return"] = float(np.mean([e["return"] for e in episodes]))
                metrics["train/episode_len"] = float(np.mean([e["length"] for e in episodes]))
                successes = [e["success_once"] for e in episodes if "success_once" in e]
                if successes:
                    metrics["train/success_once"] = float(np.mean(successes))
            sink.log(metrics, step=global_step)

        finished = iteration >= num_iterations
        checkpoint_due = False
        if global_step >= next_eval or finished:
            last_eval = evaluate(
                policy_fn,
                eval_envs,
                config.eval.episodes,
                seed=_eval_seed(config.seed, eval_index),
                recorder=eval_recorder(config, sink, step=global_step),
            )
            eval_index += 1
            next_eval = (global_step // eval_every + 1) * eval_every
            sink.log(last_eval, step=global_step)
            checkpoint_due = ckpt_every is None
        if next_ckpt is not None and global_step >= next_ckpt:
            next_ckpt = (global_step // ckpt_every + 1) * ckpt_every  # type: ignore[operator]
            checkpoint_due = True
        checkpoint_due = checkpoint_due or finished
        stop_reason = sink.should_stop()
        if checkpoint_due or stop_reason is not None:
            sink.save_checkpoint(checkpoint_state(), step=global_step, metrics=last_eval)
        if stop_reason is not None:
            break

    return TrainResult(
        final_step=global_step,
        eval_metrics=last_eval,
        stop_reason=stop_reason,
        rollout_time=clock.rollout_time,
        update_time=clock.update_time,
        wall_time=time.perf_counter() - started,
    )
