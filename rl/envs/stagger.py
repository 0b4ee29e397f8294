"""Staggered resets (`env.staggered_reset`): env i's first episode cut after about (i+1)/N of the horizon.

The envs then finish episodes at spread-out steps instead of all at once, which keeps every batch a mix of
early- and late-episode states (the fast-SAC study, App. B). The cut first episodes are truncations, and the
episode trackers leave them out of `episodes`.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym


class StaggeredFirstEpisode(gym.Wrapper):
    """Truncates the first episode after `limit` steps (the staggered-reset option)."""

    def __init__(self, env: gym.Env, limit: int) -> None:
        super().__init__(env)
        self.limit = limit
        self.first = True
        self.steps = 0

    def reset(self, **kwargs: Any) -> Any:
        self.steps = 0
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        if self.first and self.steps >= self.limit and not (terminated or truncated):
            truncated = True
        if terminated or truncated:
            self.first = False
        return obs, reward, terminated, truncated, info


def stagger_limits(num_envs: int, horizon: int | None) -> list[int] | None:
    """Env i's first-episode length: about (i+1)/N of `horizon`; None when there is nothing to stagger."""
    if horizon is None or num_envs < 2:
        return None
    return [max(1, math.ceil(horizon * (i + 1) / num_envs)) for i in range(num_envs)]
