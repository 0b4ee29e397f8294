"""The env factory: tensors, autoreset with final_obs, episode records, action rescaling, goal envs, state."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from rl.config import EnvConfig
from rl.envs import EnvSetupError, make_envs


class _Recorder(gym.Env):  # type: ignore[type-arg]
    """Box(-3, 5) actions; the observation is the action the env received; success after 2 steps."""

    def __init__(self) -> None:
        self.action_space = spaces.Box(low=np.array([-3.0, 0.0]), high=np.array([5.0, 1.0]), dtype=np.float32)
        self.observation_space = spaces.Box(-10, 10, shape=(2,), dtype=np.float32)
        self.t = 0

    def reset(self, *, seed: int | None = None, options: Any = None) -> Any:
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, dtype=np.float32), {}

    def step(self, action: np.ndarray) -> Any:
        self.t += 1
        return np.asarray(action, dtype=np.float32), 1.0, False, False, {"success": self.t >= 2}


class _Goal(gym.Env):  # type: ignore[type-arg]
    """A goal-conditioned env: achieved goal = position, reward 0 when within 0.5 of the goal else -1."""

    def __init__(self) -> None:
        box = spaces.Box(-10, 10, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Dict(
            {"desired_goal": box, "achieved_goal": box, "observation": spaces.Box(-10, 10, (3,), np.float32)}
        )
        self.action_space = box
        self.pos = np.zeros(2, dtype=np.float32)

    def _obs(self) -> dict[str, np.ndarray]:
        return {
            "observation": np.array([1.0, 2.0, 3.0], dtype=np.float32),
            "achieved_goal": self.pos.copy(),
            "desired_goal": np.array([4.0, 4.0], dtype=np.float32),
        }

    def reset(self, *, seed: int | None = None, options: Any = None) -> Any:
        super().reset(seed=seed)
        self.pos = np.zeros(2, dtype=np.float32)
        return self._obs(), {}

    def step(self, action: np.ndarray) -> Any:
        self.pos = self.pos + action
        return self._obs(), 0.0, False, False, {}

    def compute_reward(self, achieved: np.ndarray, desired: np.ndarray, info: Any) -> np.ndarray:
        return -(np.linalg.norm(achieved - desired, axis=-1) > 0.5).astype(np.float32)


gym.register("CanaryTestRecorder-v0", entry_point=_Recorder, max_episode_steps=3)
gym.register("CanaryTestGoal-v0", entry_point=_Goal, max_episode_steps=5)


def test_discrete_env_gives_float_tensors_and_takes_integer_actions() -> None:
    envs = make_envs(EnvConfig(id="CartPole-v1"), num_envs=4, seed=0, device="cpu")
    obs = envs.reset()
    assert obs.shape == (4, 4)
    assert obs.dtype == torch.float32
    assert envs.is_discrete
    assert envs.action_dim == 2
    result = envs.step(torch.tensor([0, 1, 0, 1]))
    assert result.reward.shape == (4,)
    assert result.terminated.dtype == torch.bool
    envs.close()


def test_same_seed_gives_same_first_observation() -> None:
    a = make_envs(EnvConfig(id="Pendulum-v1"), num_envs=3, seed=7, device="cpu")
    b = make_envs(EnvConfig(id="Pendulum-v1"), num_envs=3, seed=7, device="cpu")
    assert torch.equal(a.reset(), b.reset())
    assert not torch.equal(a.reset(seed=8), b.reset(seed=9))
    a.close()
    b.close()


@pytest.mark.parametrize("vectorization", ["auto", "sync"])
def test_final_obs_at_truncation_is_the_true_last_observation(vectorization: str) -> None:
    cfg = EnvConfig(id="CartPole-v1", max_episode_steps=5, vectorization=vectorization)  # type: ignore[arg-type]
    envs = make_envs(cfg, num_envs=2, seed=3, device="cpu")
    obs = envs.reset()
    for step in range(5):
        # Alternating pushes keep the pole up for 5 steps, so the episode ends by the time limit.
        result = envs.step(torch.tensor([step % 2, step % 2]))
        if step < 4:
            assert not result.truncated.any()
            assert torch.equal(result.final_obs, result.obs)
            obs = result.obs
    assert result.truncated.all()
    assert not result.terminated.any()
    # The final observation continues the trajectory; the returned obs is a fresh reset (near zero).
    assert not torch.equal(result.final_obs, result.obs)
    assert (result.obs.abs() <= 0.05).all()
    assert (result.final_obs - obs).abs().max() < 0.5
    assert [e["length"] for e in result.episodes] == [5.0, 5.0]
    assert [e["return"] for e in result.episodes] == [5.0, 5.0]
    envs.close()


def test_box_actions_are_rescaled_from_unit_interval_and_records_carry_success() -> None:
    envs = make_envs(
        EnvConfig(id="CanaryTestRecorder-v0", reward_scale=0.5), num_envs=1, seed=0, device="cpu"
    )
    envs.reset()
    assert envs.action_dim == 2
    assert not envs.is_discrete
    r1 = envs.step(torch.tensor([[-1.0, 1.0]]))
    assert r1.obs.tolist() == [[-3.0, 1.0]]
    assert r1.reward.tolist() == [0.5]  # reward_scale applied to what the agent trains on
    r2 = envs.step(torch.tensor([[0.5, 7.0]]))  # out of range: clipped to 1 before rescaling
    assert r2.obs.tolist() == [[3.0, 1.0]]
    r3 = envs.step(torch.tensor([[0.0, -1.0]]))
    assert r3.truncated.tolist() == [True]
    assert r3.final_obs.tolist() == [[1.0, 0.0]]
    assert r3.episodes == [{"return": 3.0, "length": 3.0, "success_once": 1.0, "success_at_end": 1.0}]
    envs.close()


def test_goal_env_is_flattened_with_a_layout_and_computes_rewards() -> None:
    envs = make_envs(EnvConfig(id="CanaryTestGoal-v0"), num_envs=2, seed=0, device="cpu")
    obs = envs.reset()
    layout = envs.goal_layout
    assert layout is not None
    assert obs.shape == (2, 7)
    assert obs[0, layout.observation].tolist() == [1.0, 2.0, 3.0]
    assert obs[0, layout.desired_goal].tolist() == [4.0, 4.0]
    result = envs.step(torch.ones(2, 2))  # actions in [-1, 1] rescaled to the Box(-10, 10) bounds
    assert result.obs[0, layout.achieved_goal].tolist() == [10.0, 10.0]
    achieved = torch.tensor([[4.0, 4.2], [0.0, 0.0]])
    desired = torch.tensor([[4.0, 4.0], [4.0, 4.0]])
    assert envs.compute_reward(achieved, desired, None).tolist() == [0.0, -1.0]
    envs.close()


def test_staggered_resets_spread_first_episode_ends_and_are_not_reported() -> None:
    cfg = EnvConfig(id="Pendulum-v1", max_episode_steps=8, staggered_reset=True)
    envs = make_envs(cfg, num_envs=4, seed=0, device="cpu")
    envs.reset()
    first_end: dict[int, int] = {}
    reported = []
    for t in range(1, 17):
        result = envs.step(torch.zeros(4, 1))
        for i in torch.nonzero(result.truncated).flatten().tolist():
            first_end.setdefault(i, t)
        reported.extend(result.episodes)
    assert first_end == {0: 2, 1: 4, 2: 6, 3: 8}
    # Only full-length episodes appear: env 3's first (8 steps, a real time limit) and later ones.
    assert reported
    assert all(e["length"] == 8.0 for e in reported)
    envs.close()


def test_env_state_round_trips_for_exact_resume() -> None:
    envs = make_envs(EnvConfig(id="Pendulum-v1"), num_envs=2, seed=0, device="cpu")
    envs.reset()
    envs.step(torch.zeros(2, 1))
    state = envs.get_state()
    assert state is not None
    after = [envs.step(torch.full((2, 1), 0.3)).obs for _ in range(3)]
    envs.set_state(state)
    again = [envs.step(torch.full((2, 1), 0.3)).obs for _ in range(3)]
    assert all(torch.equal(a, b) for a, b in zip(after, again, strict=True))
    envs.close()


def test_unknown_env_id_fails_with_suggestion() -> None:
    with pytest.raises(EnvSetupError, match="did you mean 'Pendulum-v1'"):
        make_envs(EnvConfig(id="Pendulum-v9"), num_envs=1, seed=0, device="cpu")


def test_num_envs_must_be_positive() -> None:
    with pytest.raises(ValueError, match="num_envs"):
        make_envs(EnvConfig(id="Pendulum-v1"), num_envs=0, seed=0, device="cpu")


def _as_written_before_the_envs_package(state: bytes) -> bytes:
    """An env snapshot naming its classes the way one written when rl/envs.py was a single module does."""
    import pickle

    text = pickle.dumps(pickle.loads(state), protocol=0)  # protocol 0 spells each class "c<module>\n<name>"
    for new, old in (
        (b"crl.envs.gymnasium_backend\n_GymnasiumFactory\n", b"crl.envs\n_GymnasiumFactory\n"),
        (b"crl.envs.gymnasium_backend\n_CartPoleSameStep\n", b"crl.envs\n_CartPoleSameStep\n"),
        (b"crl.envs.stagger\nStaggeredFirstEpisode\n", b"crl.envs\n_StaggeredFirstEpisode\n"),
    ):
        text = text.replace(new, old)
    assert b"crl.envs.gymnasium_backend" not in text
    assert b"crl.envs.stagger" not in text
    return text


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "CartPole-v1"])
def test_an_env_snapshot_from_before_the_envs_package_still_resumes(env_id: str) -> None:
    """Checkpoints written before rl.envs became a package name its classes as `rl.envs._GymnasiumFactory`, …"""
    cfg = EnvConfig(id=env_id, max_episode_steps=8, staggered_reset=env_id == "Pendulum-v1")
    envs = make_envs(cfg, num_envs=2, seed=0, device="cpu")
    envs.reset()
    act = torch.zeros(2, 1) if env_id == "Pendulum-v1" else torch.zeros(2, dtype=torch.long)
    envs.step(act)
    state = envs.get_state()
    assert state is not None
    old = _as_written_before_the_envs_package(state)
    after = [envs.step(act).obs for _ in range(5)]
    envs.set_state(old)
    again = [envs.step(act).obs for _ in range(5)]
    assert all(torch.equal(a, b) for a, b in zip(after, again, strict=True))
    envs.close()
