"""A VecEnv over a Gymnasium-API vector env of numpy arrays: what Gymnasium and ManiSkill's CPU backend share.

It turns numpy arrays into torch tensors on the device, keeps each env's running return, length and success
(episode records), hides the same-step autoreset (`final_obs`) and snapshots picklable envs for a resume.
"""

from __future__ import annotations

import pickle
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from rl.envs.conversion import ActionAdapter, flat_observation_space
from rl.envs.interface import StepResult, VecEnv
from rl.seeding import env_seeds

_SUCCESS_KEYS = ("success", "is_success")


class _EpisodeTracker:
    """Per-env running return, length and success flags; emits a record when an episode ends."""

    def __init__(self, num_envs: int) -> None:
        self.returns = np.zeros(num_envs, dtype=np.float64)
        self.lengths = np.zeros(num_envs, dtype=np.int64)
        self.success_once = np.zeros(num_envs, dtype=bool)
        self.reports_success = False
        # Staggered resets: env i's first episode may be cut at cut_at[i] steps; that record is not reported.
        self.skip_first = np.zeros(num_envs, dtype=bool)
        self.cut_at = np.zeros(num_envs, dtype=np.int64)

    def reset(self) -> None:
        self.returns[:] = 0
        self.lengths[:] = 0
        self.success_once[:] = False

    def step(
        self, reward: np.ndarray, done: np.ndarray, truncated: np.ndarray, success: np.ndarray | None
    ) -> list[dict[str, float]]:
        self.returns += reward
        self.lengths += 1
        if success is not None:
            self.reports_success = True
            self.success_once |= success
        records: list[dict[str, float]] = []
        for i in np.flatnonzero(done):
            staggered_cut = self.skip_first[i] and truncated[i] and self.lengths[i] == self.cut_at[i]
            self.skip_first[i] = False
            if not staggered_cut:
                record = {"return": float(self.returns[i]), "length": float(self.lengths[i])}
                if self.reports_success and success is not None:
                    record["success_once"] = float(self.success_once[i])
                    record["success_at_end"] = float(success[i])
                records.append(record)
            self.returns[i] = 0.0
            self.lengths[i] = 0
            self.success_once[i] = False
        return records

    def state_dict(self) -> dict[str, Any]:
        return {k: v.copy() if isinstance(v, np.ndarray) else v for k, v in vars(self).items()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for key, value in state.items():
            setattr(self, key, value.copy() if isinstance(value, np.ndarray) else value)


def _info_flag(infos: Mapping[str, Any], key: str, num_envs: int) -> np.ndarray | None:
    if key not in infos:
        return None
    values = np.asarray(infos[key]).reshape(-1).astype(bool)
    if values.size != num_envs:
        return None
    mask = infos.get(f"_{key}")
    return values & np.asarray(mask, dtype=bool) if mask is not None else values


def _step_success(infos: Mapping[str, Any], done: np.ndarray, num_envs: int) -> np.ndarray | None:
    """This step's success flags, read from the step info (and, for finished envs, the final info)."""
    for key in _SUCCESS_KEYS:
        running = _info_flag(infos, key, num_envs)
        final_info = infos.get("final_info")
        final = _info_flag(final_info, key, num_envs) if isinstance(final_info, Mapping) else None
        if running is None and final is None:
            continue
        running = running if running is not None else np.zeros(num_envs, dtype=bool)
        return np.where(done, final, running) if final is not None else running
    return None


class NumpyVecEnv(VecEnv):
    """A VecEnv over a Gymnasium-API vector env of numpy arrays (same-step autoreset)."""

    def __init__(
        self,
        vec: Any,
        *,
        device: torch.device,
        reward_scale: float,
        for_eval: bool,
        max_episode_steps: int | None,
        picklable: bool,
        stagger: list[int] | None = None,
        reward_env_fn: Callable[[], gym.Env] | None = None,
    ) -> None:
        self._vec = vec
        self.num_envs = int(vec.num_envs)
        self.device = device
        self.for_eval = for_eval
        self.reward_scale = reward_scale
        self.max_episode_steps = max_episode_steps
        self._picklable = picklable
        self._raw_obs_space = vec.single_observation_space
        self.single_observation_space, self.goal_layout, self._obs_keys = flat_observation_space(
            self._raw_obs_space
        )
        self.single_action_space = vec.single_action_space
        self._actions = ActionAdapter(self.single_action_space)
        self._tracker = _EpisodeTracker(self.num_envs)
        self._stagger = stagger
        self._reward_env_fn = reward_env_fn
        self._reward_env: gym.Env | None = None
        self._seed = 0

    def _flatten(self, obs: Any) -> np.ndarray:
        if self._obs_keys:
            parts = [np.asarray(obs[k], dtype=np.float32).reshape(self.num_envs, -1) for k in self._obs_keys]
            return np.concatenate(parts, axis=1)
        return np.asarray(obs, dtype=np.float32).reshape(self.num_envs, -1)

    def _flatten_one(self, obs: Any) -> np.ndarray:
        if self._obs_keys:
            return np.concatenate([np.asarray(obs[k], dtype=np.float32).reshape(-1) for k in self._obs_keys])
        return np.asarray(obs, dtype=np.float32).reshape(-1)

    def _to_tensor(self, array: np.ndarray, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        return torch.as_tensor(array, dtype=dtype).to(self.device, non_blocking=True)

    def reset(self, seed: int | None = None) -> torch.Tensor:
        seed = self._take_seed(seed)
        seeds = env_seeds(seed, self.num_envs, for_eval=self.for_eval) if seed is not None else None
        obs, _ = self._vec.reset(seed=seeds)
        self._tracker.reset()
        if self._stagger is not None:
            # A cut equal to the env's own horizon is a real full-length episode, so it is still reported.
            cuts = np.asarray(self._stagger, dtype=np.int64)
            horizon = self.max_episode_steps or 0
            self._tracker.cut_at[:] = cuts
            self._tracker.skip_first[:] = cuts < horizon
        return self._to_tensor(self._flatten(obs))

    def step(self, actions: torch.Tensor) -> StepResult:
        env_actions = self._actions.to_env(actions).cpu().numpy()
        obs, reward, terminated, truncated, infos = self._vec.step(env_actions)
        reward = np.asarray(reward, dtype=np.float64).reshape(-1)
        terminated = np.asarray(terminated, dtype=bool).reshape(-1)
        truncated = np.asarray(truncated, dtype=bool).reshape(-1)
        done = terminated | truncated
        flat = self._flatten(obs)
        final = flat
        if done.any():
            final = flat.copy()
            finals = infos["final_obs"]
            for i in np.flatnonzero(done):
                final[i] = self._flatten_one(finals[i])
        episodes = self._tracker.step(reward, done, truncated, _step_success(infos, done, self.num_envs))
        obs_t = self._to_tensor(flat)
        return StepResult(
            obs=obs_t,
            reward=self._to_tensor(reward * self.reward_scale),
            terminated=self._to_tensor(terminated, torch.bool),
            truncated=self._to_tensor(truncated, torch.bool),
            final_obs=obs_t if final is flat else self._to_tensor(final),
            episodes=episodes,
        )

    def compute_reward(self, achieved: torch.Tensor, desired: torch.Tensor, info: Any = None) -> torch.Tensor:
        if self.goal_layout is None or self._reward_env_fn is None:
            return super().compute_reward(achieved, desired, info)
        if self._reward_env is None:
            self._reward_env = self._reward_env_fn()
        fn = self._reward_env.unwrapped.compute_reward  # type: ignore[attr-defined]
        rewards = fn(achieved.detach().cpu().numpy(), desired.detach().cpu().numpy(), info)
        return torch.as_tensor(
            np.asarray(rewards, dtype=np.float32) * self.reward_scale, device=achieved.device
        )

    @property
    def knows_terminations(self) -> bool:  # type: ignore[override]
        if self.goal_layout is None or self._reward_env_fn is None:
            return False
        if self._reward_env is None:
            self._reward_env = self._reward_env_fn()
        return callable(getattr(self._reward_env.unwrapped, "compute_terminated", None))

    def compute_terminated(
        self, achieved: torch.Tensor, desired: torch.Tensor, info: Any = None
    ) -> torch.Tensor:
        if not self.knows_terminations:
            return super().compute_terminated(achieved, desired, info)
        fn = self._reward_env.unwrapped.compute_terminated  # type: ignore[union-attr]
        ends = fn(achieved.detach().cpu().numpy(), desired.detach().cpu().numpy(), info)
        return torch.as_tensor(
            np.broadcast_to(np.asarray(ends, dtype=bool), achieved.shape[:1]).copy(), device=achieved.device
        )

    def get_state(self) -> Any | None:
        if not self._picklable:
            return None
        return pickle.dumps({"vec": self._vec, "tracker": self._tracker.state_dict()})

    def set_state(self, state: Any) -> None:
        if not self._picklable:
            super().set_state(state)
        restored = pickle.loads(state)
        self._vec.close()
        self._vec = restored["vec"]
        self._tracker.load_state_dict(restored["tracker"])

    def close(self) -> None:
        self._vec.close()
        if self._reward_env is not None:
            self._reward_env.close()
