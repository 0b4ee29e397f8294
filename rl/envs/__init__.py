"""The env factory: Gymnasium and ManiSkill behind one batched torch interface (see docs/internals.md).

`make_envs(env_cfg, num_envs=, seed=, device=)` returns a `VecEnv` whose observations, rewards and flags are
torch tensors on `device`, whatever simulates underneath. The package, one job per module:

- `interface`: `VecEnv`, `StepResult`, `GoalLayout`, `EnvSetupError`, and the conventions agents rely on;
- `conversion`: Dict observations flattened, Box actions rescaled from [-1, 1];
- `stagger`: the staggered-reset option;
- `numpy_vec`: `NumpyVecEnv`, the VecEnv over numpy vector envs (Gymnasium, ManiSkill's CPU backend);
- `gymnasium_backend`: Gymnasium ids (CartPole's native vector env, Sync or Async vector envs);
- `maniskill_backend`: ManiSkill ids on the GPU or CPU backend, and the checks that it can run here;
- `vulkan`: the Vulkan device ManiSkill needs, and what to say when there is none;
- `factory`: `make_envs`, which picks the backend.

Everything a caller needs is importable from `rl.envs` itself.
"""

from __future__ import annotations

from rl.envs.factory import make_envs
from rl.envs.gymnasium_backend import _CartPoleSameStep, _GymnasiumFactory
from rl.envs.interface import EnvSetupError, GoalLayout, StepResult, VecEnv
from rl.envs.maniskill_backend import ManiSkillGPUVecEnv, check_maniskill_assets
from rl.envs.numpy_vec import NumpyVecEnv
from rl.envs.stagger import StaggeredFirstEpisode
from rl.envs.vulkan import VULKAN_ICD, ensure_vulkan_icd

# Env snapshots in checkpoints written before rl.envs was a package name these classes by their old home
# (`rl.envs._GymnasiumFactory`, …); these names keep such checkpoints resumable.
_StaggeredFirstEpisode = StaggeredFirstEpisode

__all__ = [
    "VULKAN_ICD",
    "EnvSetupError",
    "GoalLayout",
    "ManiSkillGPUVecEnv",
    "NumpyVecEnv",
    "StaggeredFirstEpisode",
    "StepResult",
    "VecEnv",
    "_CartPoleSameStep",
    "_GymnasiumFactory",
    "_StaggeredFirstEpisode",
    "check_maniskill_assets",
    "ensure_vulkan_icd",
    "make_envs",
]
