"""ManiSkill ids behind the VecEnv interface, with its setup checks (installed, assets downloaded, Vulkan).

The GPU backend (all envs batched on CUDA) where CUDA exists, else the CPU backend: one env per process
(`physx_cpu`, no renderer for state observations) under `AsyncVectorEnv` with the "fork" start method
(measured fastest here).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import torch
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

from rl.config import EnvConfig
from rl.env_catalog import maniskill_assets
from rl.envs.conversion import ActionAdapter, flat_observation_space
from rl.envs.gymnasium_backend import gym_kwargs
from rl.envs.interface import EnvSetupError, StepResult, VecEnv
from rl.envs.numpy_vec import NumpyVecEnv
from rl.envs.stagger import StaggeredFirstEpisode, stagger_limits
from rl.envs.vulkan import VULKAN_ERRORS, ensure_vulkan_icd, vulkan_help
from rl.seeding import env_seeds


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
        self.single_observation_space, self.goal_layout, _ = flat_observation_space(
            env.single_observation_space
        )
        self.single_action_space = env.single_action_space
        self._actions = ActionAdapter(self.single_action_space)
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


def _maniskill_kwargs(env_cfg: EnvConfig, *, for_eval: bool) -> dict[str, Any]:
    kwargs: dict[str, Any] = {"obs_mode": "state", **gym_kwargs(env_cfg)}
    if for_eval:
        # ManiSkill's advice for evaluation: new object layouts every episode, fixed-length episodes.
        kwargs.setdefault("reconfiguration_freq", 1)
    return kwargs


def make_maniskill(env_cfg: EnvConfig, *, num_envs: int, device: torch.device, for_eval: bool) -> VecEnv:
    check_maniskill_assets(env_cfg.id)
    ignore_terminations = env_cfg.ignore_terminations or for_eval
    kwargs = _maniskill_kwargs(env_cfg, for_eval=for_eval)
    use_gpu = env_cfg.sim_backend == "gpu" or (env_cfg.sim_backend == "auto" and torch.cuda.is_available())
    if env_cfg.sim_backend == "gpu" and not torch.cuda.is_available():
        raise EnvSetupError(f"env.sim_backend is 'gpu' but CUDA is not available for '{env_cfg.id}'")
    stagger_horizon = env_cfg.max_episode_steps or gym.spec(env_cfg.id).max_episode_steps
    stagger = stagger_limits(num_envs, stagger_horizon) if env_cfg.staggered_reset and not for_eval else None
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
                return StaggeredFirstEpisode(env, stagger[index]) if stagger is not None else env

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
        if any(marker in str(exc) for marker in VULKAN_ERRORS):
            raise vulkan_help(exc) from exc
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
