"""SAC end to end on real envs: it learns Pendulum and CartPole, resumes bit for bit, stops when asked,
and runs with prioritized and hindsight replay (HER on a small goal-conditioned env defined here)."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from rl import sac
from rl.config import RunConfig, load_config
from rl.sink import MemorySink

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
# rl.train.train sets torch's threads from the config; these tests call rl.sac.train directly.
torch.set_num_threads(1)


def _config(**overrides: Any) -> RunConfig:
    base: dict[str, Any] = {
        "algo": "sac",
        "env": {"id": "Pendulum-v1", "num_envs": 4},
        "total_timesteps": 2000,
        "seed": 3,
        "log_every_steps": 200,
        "sac": {
            "batch_size": 64,
            "learning_starts": 200,
            "hidden_sizes": [32, 32],
            "grad_steps_per_iteration": 1,
        },
        "eval": {"every_steps": 800, "episodes": 2},
    }
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            base[key] = {**base[key], **value}
        else:
            base[key] = value
    return RunConfig.model_validate(base)


def test_pendulum_learns_within_budget() -> None:
    # The tuned example config, cut to a budget it reaches reliably; eval return >= -400 (random: about -1200).
    # Evaluated every 1,000 steps, seeds 1 and 2 first pass -400 at 6,000 steps and reach -99 and -178 by 8,000.
    config = load_config(CONFIGS / "pendulum_sac.yaml")
    config = config.model_copy(
        update={"total_timesteps": 8000, "eval": config.eval.model_copy(update={"every_steps": 2000})}
    )
    sink = MemorySink()
    result = sac.train(config, sink)
    returns = [value for _, value in sink.series("eval/return")]
    assert max(returns) >= -400, returns
    assert result.final_step == 8000
    keys = {key for _, key, _ in sink.points}
    for name in (
        "losses/qf_loss", "losses/qf_mean_values", "losses/actor_loss", "losses/alpha", "losses/alpha_loss",
        "losses/entropy", "losses/grad_norm", "train/action_saturation", "train/return", "train/episode_len",
        "time/rollout_time", "time/update_time", "time/sps", "eval/return", "eval/episode_len",
    ):  # fmt: skip
        assert name in keys, name
    assert all(np.isfinite(v) for _, _, v in sink.points)


def test_discrete_sac_improves_on_cartpole() -> None:
    # 6,000 steps: evaluated every 1,000 steps, seeds 1-3 of this config first pass 150 at 2,000-4,000 steps
    # and their best of the evaluations at 2,000, 4,000 and 6,000 is 222 to 352.
    config = load_config(CONFIGS / "cartpole_sac.yaml")
    config = config.model_copy(
        update={"total_timesteps": 6000, "eval": config.eval.model_copy(update={"every_steps": 2000})}
    )
    sink = MemorySink()
    sac.train(config, sink)
    returns = [value for _, value in sink.series("eval/return")]
    # A random policy lasts about 22 steps; the learned one balances far longer.
    assert max(returns) >= 150, returns
    assert "train/action_saturation" not in {key for _, key, _ in sink.points}


def _after(points: list[tuple[int, str, float]], step: int) -> list[tuple[int, str, float]]:
    return [p for p in points if p[0] > step and not p[1].startswith("time/")]


@pytest.mark.parametrize("replay", ["uniform", "prioritized"])
def test_resume_is_bit_for_bit(replay: str) -> None:
    config = _config(
        total_timesteps=1600,
        checkpoint={"save_replay": True},
        sac={"replay": {"kind": replay}, "obs_normalization": True},
    )
    full = MemorySink()
    sac.train(config, full)
    step, state, _ = full.checkpoints[0]
    assert step == 800
    assert state["replay"] is not None
    resumed = MemorySink()
    result = sac.train(config, resumed, resume=state)
    assert result.final_step == 1600
    expected = _after(full.points, step)
    assert expected
    assert _after(resumed.points, step) == expected
    # Both runs end with identical weights.
    final_full, final_resumed = full.checkpoints[-1][1], resumed.checkpoints[-1][1]
    for name, tensor in final_full["models"]["actor"].items():
        assert torch.equal(tensor, final_resumed["models"]["actor"][name])


def test_should_stop_writes_a_final_checkpoint_and_returns() -> None:
    sink = MemorySink(stop_at_step=600)
    result = sac.train(_config(), sink)
    assert result.stop_reason == "stop"
    assert result.final_step == 600
    step, state, _ = sink.checkpoints[-1]
    assert step == 600
    assert state["step"] == 600
    assert state["algo"] == "sac"
    assert {"actor", "critic", "critic_target", "log_alpha"} <= set(state["models"])
    assert state["replay"] is None  # save_replay is off by default


def test_ensemble_of_five_with_random_pair_min_trains() -> None:
    sink = MemorySink()
    result = sac.train(_config(total_timesteps=800, sac={"num_q": 5, "min_q": 2}), sink)
    assert result.final_step == 800
    assert all(np.isfinite(v) for _, v in sink.series("losses/qf_loss"))


def test_her_needs_a_goal_env() -> None:
    with pytest.raises(ValueError, match="goal-conditioned"):
        sac.train(_config(sac={"replay": {"kind": "her"}}), MemorySink())


class PointReach(gym.Env):  # type: ignore[type-arg]
    """A 2-D point that moves by its action toward a random goal; sparse reward 0 within 0.1, else -1."""

    # A class attribute: gymnasium reads it off the class, before any instance exists.
    metadata: dict[str, Any] = {}  # noqa: RUF012

    def __init__(self) -> None:
        box = spaces.Box(-2.0, 2.0, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Dict({"observation": box, "achieved_goal": box, "desired_goal": box})
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.pos = np.zeros(2, dtype=np.float32)
        self.goal = np.zeros(2, dtype=np.float32)

    def _obs(self) -> dict[str, np.ndarray]:
        return {
            "observation": self.pos.copy(),
            "achieved_goal": self.pos.copy(),
            "desired_goal": self.goal.copy(),
        }

    def compute_reward(self, achieved: np.ndarray, desired: np.ndarray, info: Any) -> np.ndarray:
        return -(np.linalg.norm(achieved - desired, axis=-1) > 0.1).astype(np.float32)

    def reset(
        self, *, seed: int | None = None, options: Any = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        self.goal = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        self.pos = np.clip(self.pos + 0.2 * np.asarray(action, dtype=np.float32), -2, 2).astype(np.float32)
        reward = float(self.compute_reward(self.pos, self.goal, None))
        return self._obs(), reward, False, False, {"is_success": reward == 0.0}


gym.register("CanaryPointReach-v0", entry_point=PointReach, max_episode_steps=20)


def test_her_trains_on_a_goal_env() -> None:
    config = _config(
        env={"id": "CanaryPointReach-v0", "num_envs": 4},
        total_timesteps=4000,
        sac={
            "replay": {"kind": "her", "her_k": 4},
            "gamma": 0.9,
            "batch_size": 128,
            "grad_steps_per_iteration": 2,
            "learning_starts": 400,
            "q_lr": 1e-3,
            "policy_lr": 1e-3,
        },
        eval={"every_steps": 2000, "episodes": 10},
    )
    sink = MemorySink()
    sac.train(config, sink)
    success = [value for _, value in sink.series("eval/success_once")]
    # A random walk of 20 steps rarely lands within 0.1 of the goal; relabelled goals teach reaching.
    assert success
    assert max(success) >= 0.5, success
    assert sink.series("train/success_once")


# configs/sweep_*.yaml are sweep specs (tests/test_sweep_spec.py validates them), not run configs
SAC_CONFIGS = sorted(p for p in CONFIGS.glob("*_sac*.yaml") if not p.name.startswith("sweep_"))


@pytest.mark.parametrize("path", SAC_CONFIGS, ids=lambda p: p.name)
def test_example_configs_validate(path: Path) -> None:
    config = load_config(path)
    assert config.algo == "sac"
    assert config.sac is not None
    assert config.sac.min_q <= config.sac.num_q


@pytest.mark.slow
def test_sac_on_maniskill_pickcube_cpu_logs_success() -> None:
    config = load_config(CONFIGS / "pickcube_sac_cpu.yaml")
    config = config.model_copy(
        update={
            "total_timesteps": 2000,
            "log_every_steps": 500,
            "env": config.env.model_copy(update={"num_envs": 2}),
            "sac": config.sac.model_copy(update={"learning_starts": 500, "batch_size": 128}),
            "eval": config.eval.model_copy(update={"every_steps": 1000, "episodes": 2, "num_envs": 2}),
        }
    )
    sink = MemorySink()
    result = sac.train(config, sink)
    assert result.final_step == 2000
    assert sink.series("eval/success_once")
    assert sink.series("train/success_once")
    assert all(np.isfinite(v) for _, v in sink.series("losses/qf_loss"))


def test_her_episodes_do_not_run_on_across_a_resume_that_starts_fresh_episodes() -> None:
    """Without the envs' state a resume resets them; the buffer's running episodes must end at the checkpoint,
    or "future" goals of those transitions would be drawn from the unrelated episode after it."""
    config = _config(
        env={"id": "CanaryPointReach-v0", "num_envs": 2},
        total_timesteps=600,
        sac={"replay": {"kind": "her"}, "learning_starts": 100},
        eval={"every_steps": 10_000, "episodes": 1},
        checkpoint={"every_steps": 210, "save_replay": True},
    )
    first = MemorySink()
    sac.train(config, first)
    step, state, _ = first.checkpoints[0]
    state = copy.deepcopy(state)
    rows = state["replay"]["episode_end"].shape[0]
    assert (state["replay"]["episode_end"][rows - 1] == -1).any()  # episodes were running at the checkpoint
    state["env_state"] = None  # as for envs that cannot be pickled (async vectorization, ManiSkill)
    resumed = MemorySink()
    sac.train(config, resumed, resume=state)
    later = next(st for s, st, _ in resumed.checkpoints if s > step)["replay"]
    per_env = step // 2  # vector steps stored before the resume
    before = later["episode_end"][:per_env]
    assert (before >= 0).all()
    assert (before < per_env).all()  # every episode stored before the resume ended before it
