"""`warm_start.bc`: behaviour cloning of the actor on demonstrations, before RL and (optionally) during it.

Pre-training fits the policy to the demo actions by their negative log-likelihood (NLL), `bc.steps` Adam steps
of `bc.batch_size` transitions drawn uniformly with replacement from all the `bc.demos` files:
- SAC's tanh-Gaussian policy: the demo action is clipped into (-1, 1) (by ACTION_MARGIN) and taken back
  through atanh, where the Gaussian's density and the tanh Jacobian give its log-likelihood; the categorical
  policy of discrete SAC: the log-probability of the demo action.
- PPO's Gaussian (or categorical) policy the same way on the action as stored, and its value head fitted to
  the demos' discounted returns (`ppo.gamma`; each episode's return-to-go, cut where it ends), weighted by
  `ppo.vf_coef` as in PPO's own loss.
The pre-training optimizer is its own and is dropped afterwards: RL starts with fresh optimizers.

Demo observations go through the run's observation normaliser when it is on: its statistics are first updated
from all the demo observations (so the first RL steps normalise with statistics that already know the demos'
states), and every batch is normalised with the current statistics, as SAC normalises replay at sample time.
Demo rewards are the env's own: they are multiplied by `env.reward_scale` (and, for PPO with
`reward_normalization`, scaled as the reward normaliser would, after its statistics are updated from the
demos' running discounted returns).

`keep: {weight, decay_steps}` adds weight x NLL of a demo batch to SAC's actor loss or PPO's policy loss at
every update, the weight falling linearly from `weight` at env step 0 to 0 at `decay_steps` (`kept_weight`).

Logged: `bc/nll` every few pre-training steps (the mean batch NLL since the last point, at step = the BC step:
pre-training takes no env steps), and `bc/weight` with the training metrics while a kept term is set.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from rl.config import BCConfig, BCKeepConfig, RunConfig
from rl.demos import EnvShapes, load_fitting_demos
from rl.networks import CategoricalActor, SquashedGaussianActor, tanh_log_det_jacobian
from rl.sink import TrainingSink

ACTION_MARGIN = 1e-3
"""Demo actions are clipped to ±(1 - ACTION_MARGIN) before atanh: finite, and a demo action at the bound asks
for a pre-tanh mean of atanh(0.999) ≈ 3.8, saturated but not so deep that RL's gradients cannot move it."""

LOG_POINTS = 50  # bc/nll points over a pre-training (plus the last step)
EVAL_CHUNK = 65536  # transitions per forward pass when the NLL of all the demos is measured

_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)

Normalize = Callable[[torch.Tensor], torch.Tensor]


@dataclass
class BCData:
    """The demo transitions BC trains on, on the training device: raw observations, actions, returns-to-go."""

    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    episode_lengths: np.ndarray
    sources: list[dict[str, Any]] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.obs.shape[0])

    def sample(self, batch_size: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Row indices of `batch_size` transitions drawn uniformly with replacement, with their obs and actions."""
        index = torch.randint(len(self), (batch_size,), device=self.obs.device)
        return index, self.obs[index], self.actions[index]

    def returns_to_go(self, gamma: float, *, scale: float = 1.0) -> torch.Tensor:
        """Each step's discounted return to its episode's end, of the rewards times `scale`."""
        rewards = self.rewards.double().cpu().numpy() * scale
        out = np.empty_like(rewards)
        start = 0
        for length in self.episode_lengths.tolist():
            running = 0.0
            for t in range(start + length - 1, start - 1, -1):
                running = rewards[t] + gamma * running
                out[t] = running
            start += length
        return torch.as_tensor(out, dtype=torch.float32, device=self.obs.device)

    def running_returns(self, gamma: float) -> torch.Tensor:
        """Each step's discounted sum of the rewards so far in its episode: what a reward normaliser tracks."""
        rewards = self.rewards.double().cpu().numpy()
        out = np.empty_like(rewards)
        start = 0
        for length in self.episode_lengths.tolist():
            running = 0.0
            for t in range(start, start + length):
                running = running * gamma + rewards[t]
                out[t] = running
            start += length
        return torch.as_tensor(out, dtype=torch.float64)


def load_bc_data(
    config: RunConfig, *, shapes: EnvShapes, discrete: bool, device: torch.device
) -> BCData | None:
    """The transitions of `config.warm_start.bc.demos` (None when the run has no bc), each file checked against
    the env (rl.demos.load_fitting_demos: a DemosError names the file and both shapes)."""
    bc = config.warm_start.bc
    if bc is None:
        return None
    obs, actions, rewards, lengths, sources = [], [], [], [], []
    for spec in bc.demos:
        path = spec.partition(":")[2]
        demos = load_fitting_demos(
            path, env=config.env, shapes=shapes, discrete=discrete, source=f"bc '{spec}'"
        )
        steps = demos.transitions()
        obs.append(steps["obs"])
        actions.append(steps["actions"].astype(np.int64 if discrete else np.float32))
        rewards.append(steps["rewards"] * np.float32(config.env.reward_scale))
        lengths.append(demos.episode_lengths.astype(np.int64))
        sources.append({"source": spec, "transitions": demos.num_transitions})
    action_dtype = torch.long if discrete else torch.float32
    return BCData(
        obs=torch.as_tensor(np.concatenate(obs), dtype=torch.float32, device=device),
        actions=torch.as_tensor(np.concatenate(actions), device=device).to(action_dtype),
        rewards=torch.as_tensor(np.concatenate(rewards), dtype=torch.float32, device=device),
        episode_lengths=np.concatenate(lengths),
        sources=sources,
    )


# ---------------------------------------------------------------------------------------------------------
# The losses


def squashed_gaussian_nll(mean: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """−log π(a|s) per row for a tanh-squashed Gaussian of pre-tanh `mean`, `log_std`; a clipped into (-1, 1)."""
    bound = 1.0 - ACTION_MARGIN
    pre_tanh = torch.atanh(actions.clamp(-bound, bound))
    z = (pre_tanh - mean) / log_std.exp()
    gauss = -0.5 * z.square() - log_std - _LOG_SQRT_2PI
    return -(gauss - tanh_log_det_jacobian(pre_tanh)).sum(-1)


def gaussian_nll(mean: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """−log N(a; mean, exp(log_std)) per row, summed over action components (PPO's unsquashed policy)."""
    z = (actions - mean) / log_std.exp()
    return (0.5 * z.square() + log_std + _LOG_SQRT_2PI).sum(-1)


def sac_actor_nll(
    actor: SquashedGaussianActor | CategoricalActor, obs: torch.Tensor, actions: torch.Tensor
) -> torch.Tensor:
    """−log π(a|s) per row of SAC's actor (tanh-Gaussian, or categorical for discrete actions)."""
    if isinstance(actor, CategoricalActor):
        log_probs = torch.log_softmax(actor(obs), dim=-1)
        return -log_probs.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)
    mean, log_std = actor(obs)
    return squashed_gaussian_nll(mean, log_std, actions)


def kept_weight(keep: BCKeepConfig | None, step: int) -> float:
    """The kept BC term's weight at env step `step`: `keep.weight` at 0, falling linearly to 0 at decay_steps."""
    if keep is None:
        return 0.0
    return keep.weight * max(0.0, 1.0 - step / keep.decay_steps)


# ---------------------------------------------------------------------------------------------------------
# Pre-training

BCLoss = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
"""(normalised obs, actions, row indices) -> (the loss to minimise, the NLL per row)."""


@torch.no_grad()
def demo_nll(
    nll: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], data: BCData, normalize: Normalize
) -> float:
    """The mean NLL of every demo action under the policy, in chunks."""
    total = 0.0
    for start in range(0, len(data), EVAL_CHUNK):
        rows = slice(start, start + EVAL_CHUNK)
        total += float(nll(normalize(data.obs[rows]), data.actions[rows]).sum())
    return total / len(data)


def pretrain(
    *,
    cfg: BCConfig,
    data: BCData,
    params: list[torch.nn.Parameter],
    loss_fn: BCLoss,
    nll: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    normalize: Normalize,
    sink: TrainingSink,
) -> dict[str, Any]:
    """`cfg.steps` Adam steps on `loss_fn` over demo batches; logs `bc/nll`; returns what the run records of it
    (its sources, steps, and the NLL of all the demo actions before and after)."""
    # An optimizer of its own, dropped afterwards: RL's optimizers start fresh at RL's learning rates.
    optimizer = torch.optim.Adam(params, lr=cfg.lr)
    before = demo_nll(nll, data, normalize)
    every = max(1, cfg.steps // LOG_POINTS)
    window = torch.zeros((), device=data.obs.device)
    count = 0
    for step in range(1, cfg.steps + 1):
        index, obs, actions = data.sample(cfg.batch_size)
        loss, row_nll = loss_fn(normalize(obs), actions, index)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        window += row_nll.detach().mean()
        count += 1
        if step % every == 0 or step == cfg.steps:
            sink.log({"bc/nll": float(window) / count}, step=step)
            window.zero_()
            count = 0
    after = demo_nll(nll, data, normalize)
    return {
        "demos": [dict(source) for source in data.sources],
        "transitions": len(data),
        "steps": cfg.steps,
        "nll_before": before,
        "nll_after": after,
    }
