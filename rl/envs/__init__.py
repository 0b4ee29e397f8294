"""The env factory: Gymnasium and ManiSkill behind one batched torch interface (see docs/internals.md).

`make_envs(env_cfg, num_envs=, seed=, device=)` returns a `VecEnv` whose observations, rewards and flags are
torch tensors on `device`, whatever simulates underneath:

- Gymnasium ids: CartPole's native vectorized env where it exists (one numpy array for all envs, much faster
  than N env objects), else `SyncVectorEnv` (cheap envs: inter-process traffic costs more than they do), or
  `AsyncVectorEnv` when `env.vectorization: async`.
- ManiSkill ids: the GPU backend (all envs batched on CUDA) where CUDA exists, else the CPU backend: one env
  per process (`physx_cpu`, no renderer for state observations) under `AsyncVectorEnv` with the "fork" start
  method (measured fastest here).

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

import math
import os
import pickle
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv, VectorEnv

from rl.config import EnvConfig
from rl.env_catalog import is_maniskill, maniskill_assets, validate_env_id
from rl.seeding import env_seeds

_PROJECT_ROOT = Path(__file__).resolve().parent.parent
VULKAN_ICD = _PROJECT_ROOT / ".vulkan" / "lvp_icd.json"
_SUCCESS_KEYS = ("success", "is_success")
_GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")
_VULKAN_ERRORS = (
    "failed to find a rendering device",
    "ErrorIncompatibleDriver",
    "Failed to find a supported physical device",
    "does not support Vulkan",
)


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


# ---------------------------------------------------------------------------------------------------------
# Observation and action conversion


def _flat_observation_space(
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


class _ActionAdapter:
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


# ---------------------------------------------------------------------------------------------------------
# Episode bookkeeping shared by the numpy-backed envs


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


class _StaggeredFirstEpisode(gym.Wrapper):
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


def _stagger_limits(num_envs: int, horizon: int | None) -> list[int] | None:
    if horizon is None or num_envs < 2:
        return None
    return [max(1, math.ceil(horizon * (i + 1) / num_envs)) for i in range(num_envs)]


# ---------------------------------------------------------------------------------------------------------
# numpy-backed vector envs (Gymnasium, ManiSkill CPU)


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
        self.single_observation_space, self.goal_layout, self._obs_keys = _flat_observation_space(
            self._raw_obs_space
        )
        self.single_action_space = vec.single_action_space
        self._actions = _ActionAdapter(self.single_action_space)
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


# ---------------------------------------------------------------------------------------------------------
# ManiSkill on the GPU backend


class ManiSkillGPUVecEnv(VecEnv):
    """All envs batched on CUDA by ManiSkill itself; tensors never leave the device."""

    def __init__(
        self, env: Any, *, device: torch.device, reward_scale: float, stagger: list[int] | None
    ) -> None:
        self._env = env
        self.num_envs = int(env.num_envs)
        self.device = device
        self.reward_scale = reward_scale
        self.max_episode_steps = (
            getattr(env.base_env.spec, "max_episode_steps", None) if env.base_env.spec else None
        )
        self.single_observation_space, self.goal_layout, _ = _flat_observation_space(
            env.single_observation_space
        )
        self.single_action_space = env.single_action_space
        self._actions = _ActionAdapter(self.single_action_space)
        self._stagger = stagger
        self._skip_first = torch.zeros(self.num_envs, dtype=torch.bool, device=device)

    def reset(self, seed: int | None = None) -> torch.Tensor:
        seed = self._take_seed(seed)
        seeds = env_seeds(seed, self.num_envs) if seed is not None else None
        obs, _ = self._env.reset(seed=seeds)
        if self._stagger is not None and self.max_episode_steps is not None:
            # ManiSkill counts elapsed steps per env; starting env i late cuts its first episode short.
            offsets = torch.tensor([self.max_episode_steps - s for s in self._stagger], device=self.device)
            self._env.base_env._elapsed_steps[:] = offsets
            self._skip_first[:] = True
        return obs.float().reshape(self.num_envs, -1)

    def step(self, actions: torch.Tensor) -> StepResult:
        obs, reward, terminated, truncated, infos = self._env.step(self._actions.to_env(actions))
        obs = obs.float().reshape(self.num_envs, -1)
        terminated, truncated = terminated.bool().reshape(-1), truncated.bool().reshape(-1)
        done = terminated | truncated
        final_obs = obs
        episodes: list[dict[str, float]] = []
        if bool(done.any()):
            final_obs = obs.clone()
            final_obs[done] = infos["final_observation"][done].float().reshape(int(done.sum()), -1)
            info = infos["final_info"]["episode"]
            report = done & ~self._skip_first
            self._skip_first &= ~done
            idx = torch.nonzero(report).flatten()
            if idx.numel():
                columns = {"return": info["return"], "length": info["episode_len"]}
                for key in ("success_once", "success_at_end"):
                    if key in info:
                        columns[key] = info[key]
                table = {k: v[idx].float().cpu().tolist() for k, v in columns.items()}
                episodes = [{k: table[k][j] for k in table} for j in range(idx.numel())]
        return StepResult(obs, reward.float() * self.reward_scale, terminated, truncated, final_obs, episodes)

    def close(self) -> None:
        self._env.close()


# ---------------------------------------------------------------------------------------------------------
# The factory


def ensure_vulkan_icd() -> None:
    """Point Vulkan at the project's lavapipe ICD (scripts/system-deps.sh) when present and nothing else is set."""
    if "VK_ICD_FILENAMES" not in os.environ and "VK_DRIVER_FILES" not in os.environ and VULKAN_ICD.is_file():
        os.environ["VK_ICD_FILENAMES"] = str(VULKAN_ICD)


def _vulkan_help(exc: BaseException) -> EnvSetupError:
    return EnvSetupError(
        f"ManiSkill found no usable Vulkan device ({exc}). SAPIEN needs one even for state observations: "
        "install a Vulkan driver with VK_KHR_external_semaphore_fd (an NVIDIA driver, or Mesa lavapipe >= 24.3; "
        "on Debian bookworm run `make system-deps`, which unpacks bookworm-backports' lavapipe into .vulkan/), "
        "plus the Vulkan loader (libvulkan1); or set VK_ICD_FILENAMES to the driver's ICD json"
    )


def _import_maniskill() -> None:
    ensure_vulkan_icd()
    # Never let ManiSkill stop at an interactive download prompt: a missing asset is reported by us instead.
    os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")
    try:
        import mani_skill.envs  # noqa: F401  (registers the tasks with Gymnasium)
    except ImportError as exc:
        raise EnvSetupError(f"ManiSkill is not installed ({exc}): pip install mani-skill") from exc


def check_maniskill_assets(env_id: str) -> None:
    """Raise EnvSetupError naming the asset and its download command when a ManiSkill task's assets are missing."""
    _import_maniskill()
    from mani_skill.utils import assets
    from mani_skill.utils.registration import REGISTERED_ENVS

    spec = REGISTERED_ENVS.get(env_id)
    wanted = list(maniskill_assets(env_id)) + list((spec.asset_download_ids or []) if spec else [])
    missing: list[str] = []
    for asset_id in dict.fromkeys(wanted):
        if asset_id in assets.DATA_GROUPS:
            sources = assets.expand_data_group_into_individual_data_source_ids(asset_id)
        elif asset_id in assets.DATA_SOURCES:
            sources = [asset_id]
        else:
            continue
        if not all(assets.is_data_source_downloaded(s) for s in sources):
            missing.append(asset_id)
    if missing:
        from mani_skill import ASSET_DIR

        commands = "; ".join(f"python -m mani_skill.utils.download_asset {a}" for a in missing)
        raise EnvSetupError(
            f"ManiSkill task '{env_id}' needs asset(s) {', '.join(repr(a) for a in missing)}, not found under "
            f"{ASSET_DIR} (MS_ASSET_DIR); download with: {commands}"
        )


def _resolve_device(device: torch.device | str) -> torch.device:
    return torch.device(device)


def _gym_kwargs(env_cfg: EnvConfig) -> dict[str, Any]:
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
        return _StaggeredFirstEpisode(env, self.stagger_limit) if self.stagger_limit is not None else env


def _make_gymnasium(
    env_cfg: EnvConfig, *, num_envs: int, device: torch.device, for_eval: bool
) -> NumpyVecEnv:
    kwargs = _gym_kwargs(env_cfg)
    try:
        spec = gym.spec(env_cfg.id)
    except gym.error.Error as exc:
        raise EnvSetupError(f"cannot make '{env_cfg.id}': {exc}") from exc
    horizon = env_cfg.max_episode_steps or spec.max_episode_steps
    stagger = _stagger_limits(num_envs, horizon) if env_cfg.staggered_reset and not for_eval else None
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


def _maniskill_kwargs(env_cfg: EnvConfig, *, for_eval: bool) -> dict[str, Any]:
    kwargs: dict[str, Any] = {"obs_mode": "state", **_gym_kwargs(env_cfg)}
    if for_eval:
        # ManiSkill's advice for evaluation: new object layouts every episode, fixed-length episodes.
        kwargs.setdefault("reconfiguration_freq", 1)
    return kwargs


def _make_maniskill(env_cfg: EnvConfig, *, num_envs: int, device: torch.device, for_eval: bool) -> VecEnv:
    check_maniskill_assets(env_cfg.id)
    ignore_terminations = env_cfg.ignore_terminations or for_eval
    kwargs = _maniskill_kwargs(env_cfg, for_eval=for_eval)
    use_gpu = env_cfg.sim_backend == "gpu" or (env_cfg.sim_backend == "auto" and torch.cuda.is_available())
    if env_cfg.sim_backend == "gpu" and not torch.cuda.is_available():
        raise EnvSetupError(f"env.sim_backend is 'gpu' but CUDA is not available for '{env_cfg.id}'")
    stagger_horizon = env_cfg.max_episode_steps or gym.spec(env_cfg.id).max_episode_steps
    stagger = _stagger_limits(num_envs, stagger_horizon) if env_cfg.staggered_reset and not for_eval else None
    try:
        if use_gpu:
            from mani_skill.vector.wrappers.gymnasium import ManiSkillVectorEnv

            env = gym.make(env_cfg.id, num_envs=num_envs, sim_backend="physx_cuda", **kwargs)
            vec = ManiSkillVectorEnv(
                env, num_envs, ignore_terminations=ignore_terminations, record_metrics=True, auto_reset=True
            )
            return ManiSkillGPUVecEnv(
                vec, device=torch.device("cuda"), reward_scale=env_cfg.reward_scale, stagger=stagger
            )
        from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper

        kwargs.setdefault("render_backend", "none")

        def env_fn(index: int) -> Callable[[], gym.Env]:
            def make() -> gym.Env:
                env = gym.make(env_cfg.id, num_envs=1, sim_backend="physx_cpu", **kwargs)
                env = CPUGymWrapper(env, ignore_terminations=ignore_terminations)
                return _StaggeredFirstEpisode(env, stagger[index]) if stagger is not None else env

            return make

        fns = [env_fn(i) for i in range(num_envs)]
        mode = env_cfg.vectorization
        if mode == "auto":
            mode = "sync" if num_envs == 1 else "async"
        if mode == "async":
            vec_cpu: Any = AsyncVectorEnv(fns, context="fork", autoreset_mode=AutoresetMode.SAME_STEP)
        else:
            vec_cpu = SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)
    except RuntimeError as exc:
        if any(marker in str(exc) for marker in _VULKAN_ERRORS):
            raise _vulkan_help(exc) from exc
        raise
    return NumpyVecEnv(
        vec_cpu,
        device=device,
        reward_scale=env_cfg.reward_scale,
        for_eval=for_eval,
        max_episode_steps=stagger_horizon,
        picklable=False,
        stagger=stagger,
    )


def make_envs(
    env_cfg: EnvConfig, *, num_envs: int, seed: int, device: torch.device | str, for_eval: bool = False
) -> VecEnv:
    """Build `num_envs` copies of the configured env behind the VecEnv interface; the first reset() uses `seed`."""
    if num_envs < 1:
        raise ValueError(f"num_envs must be at least 1, got {num_envs}")
    try:
        validate_env_id(env_cfg.id, env_cfg.backend)
    except ValueError as exc:
        raise EnvSetupError(str(exc)) from exc
    dev = _resolve_device(device)
    use_maniskill = env_cfg.backend == "maniskill" or (env_cfg.backend == "auto" and is_maniskill(env_cfg.id))
    if use_maniskill:
        envs = _make_maniskill(env_cfg, num_envs=num_envs, device=dev, for_eval=for_eval)
    else:
        envs = _make_gymnasium(env_cfg, num_envs=num_envs, device=dev, for_eval=for_eval)
    envs._pending_seed = seed
    return envs
