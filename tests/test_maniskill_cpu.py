"""ManiSkill on the CPU backend: PPO trains PickCube-v1 briefly and logs eval/success_once; missing assets fail fast."""

from __future__ import annotations

import pytest

from rl.config import EnvConfig, RunConfig
from rl.envs import VULKAN_ICD, EnvSetupError, make_envs
from rl.sink import MemorySink
from rl.train import train

pytestmark = pytest.mark.skipif(
    not VULKAN_ICD.is_file(),
    reason="no Vulkan ICD in .vulkan/ (run `make system-deps`): SAPIEN needs a Vulkan device even for state obs",
)


def test_ppo_trains_pickcube_on_cpu_backend() -> None:
    config = RunConfig.model_validate(
        {
            "algo": "ppo",
            "env": {"id": "PickCube-v1", "num_envs": 1, "sim_backend": "cpu"},
            "total_timesteps": 2_000,
            "seed": 1,
            "ppo": {
                "num_steps": 100,
                "num_minibatches": 4,
                "update_epochs": 2,
                "gamma": 0.8,
                "gae_lambda": 0.9,
            },
            "eval": {"every_steps": 1_000, "episodes": 1, "num_envs": 1},
        }
    )
    sink = MemorySink()
    result = train(config, sink)
    assert result.final_step == 2_000
    success = sink.series("eval/success_once")
    assert [step for step, _ in success] == [1_000, 2_000]
    assert all(0.0 <= value <= 1.0 for _, value in success)
    assert sink.series("eval/episode_len")[-1][1] == 50.0  # eval runs fixed-length episodes
    assert sink.series("train/return")


def test_task_with_missing_assets_fails_with_download_command() -> None:
    with pytest.raises(EnvSetupError) as info:
        make_envs(EnvConfig(id="PickSingleYCB-v1"), num_envs=1, seed=0, device="cpu")
    message = str(info.value)
    assert "'ycb'" in message
    assert "python -m mani_skill.utils.download_asset ycb" in message
