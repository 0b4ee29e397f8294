"""`make_envs`: the one env factory, picking Gymnasium or ManiSkill for a config's env id."""

from __future__ import annotations

import torch

from rl.config import EnvConfig
from rl.env_catalog import is_maniskill, validate_env_id
from rl.envs.gymnasium_backend import make_gymnasium
from rl.envs.interface import EnvSetupError, VecEnv
from rl.envs.maniskill_backend import make_maniskill


def _resolve_device(device: torch.device | str) -> torch.device:
    return torch.device(device)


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
        envs = make_maniskill(env_cfg, num_envs=num_envs, device=dev, for_eval=for_eval)
    else:
        envs = make_gymnasium(env_cfg, num_envs=num_envs, device=dev, for_eval=for_eval)
    envs._pending_seed = seed
    return envs
