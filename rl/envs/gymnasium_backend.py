"""Gymnasium ids behind the VecEnv interface.

CartPole's native vectorized env where it exists (one numpy array for all envs, much faster than N env
objects), else `SyncVectorEnv` (cheap envs: inter-process traffic costs more than they do), or
`AsyncVectorEnv` when `env.vectorization: async`.
"""

from __future__ import annotations

import os
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv, VectorEnv

from rl.config import EnvConfig
from rl.envs.interface import EnvSetupError
from rl.envs.numpy_vec import NumpyVecEnv
from rl.envs.stagger import StaggeredFirstEpisode, stagger_limits


class _CartPoleSameStep:
    """Gives Gymnasium's native CartPoleVectorEnv (next-step autoreset) same-step autoreset semantics.

    The native env resets a finished env on the *following* call and ignores its action there; re-running
    its reset draw right away for the finished envs (the same distribution its own reset uses) removes that
    dead step, so every step() is a real transition for every env.
    """

    def __init__(self, env: VectorEnv) -> None:
        self.env = env
        self.unwrapped = env.unwrapped
        self.num_envs = env.num_envs
        self.single_observation_space = env.single_observation_space
        self.single_action_space = env.single_action_space

    def reset(self, seed: Any = None) -> tuple[np.ndarray, dict[str, Any]]:
        if isinstance(seed, list):
            seed = seed[0]
        return self.env.reset(seed=seed)

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        obs, reward, terminated, truncated, _ = self.env.step(actions)
        done = terminated | truncated
        infos: dict[str, Any] = {}
        if done.any():
            base: Any = self.unwrapped  # gymnasium's CartPoleVectorEnv: its state arrays are not typed
            final = obs.copy()
            count = int(done.sum())
            base.state[:, done] = base.np_random.uniform(low=base.low, high=base.high, size=(4, count))
            base.steps[done] = 0
            base.prev_done[:] = False
            obs = base.state.T.astype(np.float32)
            infos = {"final_obs": final, "_final_obs": done}
        return obs, reward, terminated, truncated, infos

    def close(self) -> None:
        self.env.close()


def gym_kwargs(env_cfg: EnvConfig) -> dict[str, Any]:
    """The `gym.make` keyword arguments of an env config (ManiSkill ids are made through gym.make too)."""
    kwargs = {**env_cfg.kwargs, **env_cfg.reward_kwargs}
    if env_cfg.max_episode_steps is not None:
        kwargs["max_episode_steps"] = env_cfg.max_episode_steps
    return kwargs


class _GymnasiumFactory:
    """Builds one sub-env; a class (not a closure) so a SyncVectorEnv holding it can be pickled for resume."""

    def __init__(self, env_id: str, kwargs: dict[str, Any], stagger_limit: int | None) -> None:
        self.env_id, self.kwargs, self.stagger_limit = env_id, kwargs, stagger_limit

    def __call__(self) -> gym.Env:
        env = gym.make(self.env_id, **self.kwargs)
        return StaggeredFirstEpisode(env, self.stagger_limit) if self.stagger_limit is not None else env


def make_gymnasium(env_cfg: EnvConfig, *, num_envs: int, device: torch.device, for_eval: bool) -> NumpyVecEnv:
    kwargs = gym_kwargs(env_cfg)
    if kwargs.get("render_mode") == "rgb_array":
        # Classic-control envs draw their rgb_array frames with pygame, whose default video driver looks for a
        # display and writes an error to the run's log when there is none; frames to an array need no display.
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    try:
        spec = gym.spec(env_cfg.id)
    except gym.error.Error as exc:
        raise EnvSetupError(f"cannot make '{env_cfg.id}': {exc}") from exc
    horizon = env_cfg.max_episode_steps or spec.max_episode_steps
    stagger = stagger_limits(num_envs, horizon) if env_cfg.staggered_reset and not for_eval else None
    mode: str = env_cfg.vectorization
    native = spec.vector_entry_point is not None and env_cfg.id.startswith("CartPole-") and stagger is None
    if mode == "auto":
        mode = "native" if native else "sync"
    if mode == "native":
        vec: Any = _CartPoleSameStep(
            gym.make_vec(env_cfg.id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
        )
        picklable = True
    else:
        fns = [
            _GymnasiumFactory(env_cfg.id, kwargs, stagger[i] if stagger else None) for i in range(num_envs)
        ]
        if mode == "async":
            vec = AsyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)
            picklable = False
        else:
            vec = SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)
            picklable = True
    return NumpyVecEnv(
        vec,
        device=device,
        reward_scale=env_cfg.reward_scale,
        for_eval=for_eval,
        max_episode_steps=horizon,
        picklable=picklable,
        stagger=stagger,
        reward_env_fn=_GymnasiumFactory(env_cfg.id, kwargs, None),
    )
