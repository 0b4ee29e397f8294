"""The batched torch interface every agent talks to, whatever simulates underneath (see docs/internals.md).

Conventions every agent can rely on:
- Observations are float32 `[N, obs_dim]`. A goal-conditioned Dict observation (`observation`,
  `achieved_goal`, `desired_goal`) is flattened in that order; `VecEnv.goal_layout` gives the three slices and
  `compute_reward(achieved, desired, info)` recomputes rewards for relabelled goals (HER).
- Box actions are always given in [-1, 1] (clipped) and rescaled to the env's bounds here; an unbounded Box
  is passed through. Discrete actions are integer tensors `[N]`.
- Autoreset is hidden: after `step`, `obs` holds the reset observation for envs that finished, and
  `final_obs` is the true next observation of every env (equal to `obs` where the env did not finish), so an
  agent bootstraps from `final_obs` and acts from `obs`.
- `terminated` and `truncated` are kept apart (time limits are truncations, so values are bootstrapped there).
- Rewards are multiplied by `env.reward_scale`; episode records report the env's own (unscaled) return.
- `episodes` lists finished episodes in increasing env index, one per env whose `terminated | truncated` is
  set (except staggered first episodes, see below): `{"return", "length"}` plus `"success_once"` and
  `"success_at_end"` where the env reports success (`info["success"]` or `info["is_success"]`).
- Staggered resets (`env.staggered_reset`, training envs only): env i's first episode is cut (as a
  truncation) after about (i+1)/N of the horizon, so the envs finish episodes at spread-out steps instead of
  all at once, which keeps every batch a mix of early- and late-episode states (the fast-SAC study, App. B).
  Those shortened first episodes are not reported in `episodes`, so train/return is not dragged down by them.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from gymnasium import spaces


class EnvSetupError(RuntimeError):
    """An environment that cannot be built here; the message says what is missing and how to get it."""


@dataclass
class StepResult:
    """What one `VecEnv.step` returns (all tensors on the env's device, leading dimension num_envs)."""

    obs: torch.Tensor
    reward: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor
    final_obs: torch.Tensor
    episodes: list[dict[str, float]] = field(default_factory=list)


@dataclass(frozen=True)
class GoalLayout:
    """Where the parts of a flattened goal-conditioned observation sit in the obs vector."""

    observation: slice
    achieved_goal: slice
    desired_goal: slice


class VecEnv(ABC):
    """N environments stepped together, speaking torch tensors (the interface of docs/internals.md)."""

    num_envs: int
    device: torch.device
    single_observation_space: spaces.Box
    single_action_space: spaces.Space[Any]
    max_episode_steps: int | None
    goal_layout: GoalLayout | None = None
    _pending_seed: int | None = None

    def _take_seed(self, seed: int | None) -> int | None:
        """The seed for this reset: the given one, else (first reset only) the one make_envs was called with."""
        if seed is None:
            seed, self._pending_seed = self._pending_seed, None
        else:
            self._pending_seed = None
        return seed

    @property
    def is_discrete(self) -> bool:
        return isinstance(self.single_action_space, spaces.Discrete)

    @property
    def obs_dim(self) -> int:
        return int(self.single_observation_space.shape[0])

    @property
    def action_dim(self) -> int:
        """Number of action components (Box) or of choices (Discrete)."""
        if isinstance(self.single_action_space, spaces.Discrete):
            return int(self.single_action_space.n)
        return int(np.prod(self.single_action_space.shape or ()))

    @abstractmethod
    def reset(self, seed: int | None = None) -> torch.Tensor:
        """Reset every env (per-env seeds derived from `seed`; the first reset defaults to make_envs' seed)."""

    @abstractmethod
    def step(self, actions: torch.Tensor) -> StepResult:
        """Apply one action per env; finished envs are reset inside (see the module docstring)."""

    @abstractmethod
    def close(self) -> None:
        """Release the simulators (and worker processes)."""

    def compute_reward(self, achieved: torch.Tensor, desired: torch.Tensor, info: Any = None) -> torch.Tensor:
        """Rewards (scaled) for achieved/desired goal pairs [B, goal_dim]: what HER relabels with."""
        raise TypeError(f"{type(self).__name__} is not goal-conditioned: it has no compute_reward")

    # whether `compute_terminated` answers for this env (a goal env that says when a goal ends its episode)
    knows_terminations: bool = False

    def compute_terminated(
        self, achieved: torch.Tensor, desired: torch.Tensor, info: Any = None
    ) -> torch.Tensor:
        """Whether reaching `achieved` with goal `desired` ends the episode [B] (HER rebuilds relabelled flags)."""
        raise TypeError(f"{type(self).__name__} does not say when a goal ends its episode")

    def get_state(self) -> Any | None:
        """A picklable snapshot of every env's state for an exact resume, or None where the env cannot give one."""
        return None

    def set_state(self, state: Any) -> None:
        """Restore a snapshot from get_state."""
        raise TypeError(f"{type(self).__name__} cannot restore env state")

    def __enter__(self) -> VecEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
