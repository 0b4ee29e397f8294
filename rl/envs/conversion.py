"""Between an env's spaces and the agent's tensors: Dict observations flattened, Box actions from [-1, 1].

Shared by every VecEnv (rl.envs.numpy_vec for Gymnasium and ManiSkill's CPU backend, ManiSkill's GPU one).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from rl.envs.interface import EnvSetupError, GoalLayout

_GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")


def flat_observation_space(
    space: spaces.Space[Any],
) -> tuple[spaces.Box, GoalLayout | None, tuple[str, ...]]:
    """The flat float32 Box the agent sees, the goal layout (Dict goal envs) and the Dict key order."""
    if isinstance(space, spaces.Box):
        dim = int(np.prod(space.shape))
        low = np.asarray(space.low, dtype=np.float32).reshape(-1)
        high = np.asarray(space.high, dtype=np.float32).reshape(-1)
        return spaces.Box(low, high, shape=(dim,), dtype=np.float32), None, ()
    if isinstance(space, spaces.Dict):
        keys = tuple(space.spaces)
        if set(_GOAL_KEYS) <= set(keys):
            keys = _GOAL_KEYS + tuple(k for k in keys if k not in _GOAL_KEYS)
        lows, highs, sizes = [], [], []
        for key in keys:
            sub = space.spaces[key]
            if not isinstance(sub, spaces.Box):
                raise EnvSetupError(
                    f"observation key '{key}' is a {type(sub).__name__}; only Box entries of a Dict are supported"
                )
            lows.append(np.asarray(sub.low, dtype=np.float32).reshape(-1))
            highs.append(np.asarray(sub.high, dtype=np.float32).reshape(-1))
            sizes.append(lows[-1].size)
        layout = None
        if keys[:3] == _GOAL_KEYS:
            a, b, c = sizes[:3]
            layout = GoalLayout(slice(0, a), slice(a, a + b), slice(a + b, a + b + c))
        low, high = np.concatenate(lows), np.concatenate(highs)
        return spaces.Box(low, high, shape=low.shape, dtype=np.float32), layout, keys
    raise EnvSetupError(f"unsupported observation space {space}: expected a Box or a Dict of Boxes")


class ActionAdapter:
    """Turns the agent's action tensor into what the env takes ([-1, 1] rescaled to bounds; ints for Discrete)."""

    def __init__(self, space: spaces.Space[Any]) -> None:
        if isinstance(space, spaces.Discrete):
            self.discrete = True
            self.start = int(space.start)
        elif isinstance(space, spaces.Box):
            self.discrete = False
            self.shape = space.shape
            low = np.asarray(space.low, dtype=np.float64)
            high = np.asarray(space.high, dtype=np.float64)
            self.bounded = bool(np.all(np.isfinite(low)) and np.all(np.isfinite(high)))
            self.center = torch.as_tensor((high + low) / 2, dtype=torch.float32)
            self.half = torch.as_tensor((high - low) / 2, dtype=torch.float32)
            self.identity = self.bounded and bool(np.all(low == -1) and np.all(high == 1))
        else:
            raise EnvSetupError(
                f"unsupported action space {space}: Canary's agents act in Discrete or Box spaces"
            )

    def to_env(self, actions: torch.Tensor) -> torch.Tensor:
        """Env-ready actions as a tensor on the actions' device."""
        if self.discrete:
            return actions.reshape(-1).long() + self.start
        actions = actions.reshape(actions.shape[0], *self.shape).float()
        if not self.bounded:
            return actions
        actions = actions.clamp(-1.0, 1.0)
        if self.identity:
            return actions
        if self.center.device != actions.device:
            self.center, self.half = self.center.to(actions.device), self.half.to(actions.device)
        return self.center + self.half * actions
