"""Demonstration files (issue 16): the .npz format, recording a checkpoint's policy, and `canary demos`.

The format is checked on hand-made episodes (every array back as written, inconsistent files refused with
the reason); the recorder on a checkpoint of a few SAC steps on Pendulum, whose recorded actions, replayed
in a fresh env of the same seed, give back the recorded observations and rewards exactly.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from canary.cli import main
from rl.checkpoint import save_checkpoint
from rl.config import RunConfig
from rl.demo_recorder import record_demos
from rl.demos import Demos, DemosError, env_shapes, load_demos, read_demos_header, save_demos
from rl.envs import make_envs
from rl.sac import train as train_sac
from rl.sink import MemorySink

torch.set_num_threads(1)


def hand_made(episodes: tuple[int, ...] = (3, 2), obs_dim: int = 2) -> Demos:
    """Episodes of the given lengths, every value distinct, the last one truncated and the others terminated."""
    steps = sum(episodes)
    ends = np.cumsum(episodes) - 1
    terminations = np.zeros(steps, dtype=bool)
    truncations = np.zeros(steps, dtype=bool)
    terminations[ends[:-1]] = True
    truncations[ends[-1]] = True
    return Demos(
        observations=np.arange((steps + len(episodes)) * obs_dim, dtype=np.float32).reshape(-1, obs_dim),
        actions=np.linspace(-1, 1, steps, dtype=np.float32).reshape(-1, 1),
        rewards=np.arange(steps, dtype=np.float32) * 0.5,
        terminations=terminations,
        truncations=truncations,
        episode_lengths=np.asarray(episodes, dtype=np.int64),
        metadata={"env": {"id": "Made-v0"}, "source": {"kind": "test"}},
        success_once=np.asarray([True, False]),
        success_at_end=np.asarray([False, False]),
    )


def test_a_demos_file_reads_back_every_array_and_its_metadata(tmp_path: Path) -> None:
    demos = hand_made()
    path = save_demos(demos, tmp_path / "d.npz")
    back = load_demos(path)
    for name in ("observations", "actions", "rewards", "terminations", "truncations", "episode_lengths"):
        np.testing.assert_array_equal(getattr(back, name), getattr(demos, name))
        assert getattr(back, name).dtype == getattr(demos, name).dtype
    np.testing.assert_array_equal(back.success_once, demos.success_once)
    header = read_demos_header(path)
    assert header["format"] == "canary-demos"
    assert header["format_version"] == 1
    assert header["observation"] == {"shape": [2], "dtype": "float32"}
    assert header["action"] == {"shape": [1], "dtype": "float32"}
    assert (header["episodes"], header["transitions"]) == (2, 5)
    assert header["env"] == {"id": "Made-v0"}


def test_a_demos_file_opens_with_numpy_alone(tmp_path: Path) -> None:
    path = save_demos(hand_made(), tmp_path / "d.npz")
    with np.load(path, allow_pickle=False) as raw:
        metadata = json.loads(str(raw["metadata"]))
        assert raw["observations"].shape == (7, 2)  # 5 steps + one final observation per episode
    assert metadata["transitions"] == 5


def test_transitions_pair_each_step_with_its_own_next_observation() -> None:
    steps = hand_made().transitions()
    # Episode 0: rows 0..3 (3 steps + final); episode 1: rows 4..6. Step 3 is episode 1's first.
    np.testing.assert_array_equal(steps["obs"][:, 0], [0, 2, 4, 8, 10])
    np.testing.assert_array_equal(steps["next_obs"][:, 0], [2, 4, 6, 10, 12])


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"rewards": np.zeros(4, dtype=np.float32)}, "rewards has 4 rows; the episodes hold 5 steps"),
        ({"observations": np.zeros((6, 2), dtype=np.float32)}, "observations has 6 rows"),
        ({"episode_lengths": np.asarray([2, 3])}, "episode 0 does not end with a termination or truncation"),
        ({"terminations": np.ones(5, dtype=bool)}, "inside an episode"),
        ({"success_once": np.asarray([True])}, "one flag per episode"),
    ],
)
def test_an_inconsistent_demos_file_is_refused_naming_what_is_wrong(
    tmp_path: Path, change: dict[str, Any], message: str
) -> None:
    demos = hand_made()
    for name, value in change.items():
        setattr(demos, name, value)
    with pytest.raises(DemosError, match=message):
        save_demos(demos, tmp_path / "bad.npz")


def test_a_file_that_is_not_a_demos_file_is_refused_without_unpickling(tmp_path: Path) -> None:
    plain = tmp_path / "plain.npz"
    np.savez(plain, observations=np.zeros((2, 2)))
    with pytest.raises(DemosError, match="no 'metadata' entry"):
        read_demos_header(plain)
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, metadata=np.array([{"format": "canary-demos"}], dtype=object))
    with pytest.raises(DemosError, match="not a plain string"):
        read_demos_header(pickled)
    text = tmp_path / "text.npz"
    text.write_text("hello")
    with pytest.raises(DemosError, match=r"not a NumPy \.npz"):
        load_demos(text)
    with pytest.raises(DemosError, match="demos file not found"):
        load_demos(tmp_path / "absent.npz")


def test_env_shapes_are_the_flat_observation_and_the_action_shape() -> None:
    config = RunConfig.model_validate({"algo": "sac", "env": {"id": "Pendulum-v1"}, "total_timesteps": 1})
    shapes = env_shapes(config.env)
    assert shapes is not None
    assert (shapes.obs_shape, shapes.action_shape) == ((3,), (1,))
    cartpole = RunConfig.model_validate({"algo": "ppo", "env": {"id": "CartPole-v1"}, "total_timesteps": 1})
    found = env_shapes(cartpole.env)
    assert found is not None
    assert (found.obs_shape, found.action_shape) == ((4,), ())


SAC_CONFIG = {
    "algo": "sac",
    "env": {"id": "Pendulum-v1", "num_envs": 1, "max_episode_steps": 20},
    "total_timesteps": 40,
    "seed": 3,
    "sac": {"batch_size": 16, "buffer_size": 200, "learning_starts": 20, "hidden_sizes": [16, 16]},
    "eval": {"every_steps": 40, "episodes": 1},
}


@pytest.fixture(scope="module")
def sac_checkpoint() -> dict[str, Any]:
    """The final checkpoint of 40 SAC steps on Pendulum (a policy that is trained a little)."""
    sink = MemorySink()
    train_sac(RunConfig.model_validate(SAC_CONFIG), sink, device=torch.device("cpu"))
    return sink.checkpoints[-1][1]


def test_recorded_actions_replayed_in_the_env_give_back_the_recorded_episodes(
    sac_checkpoint: dict[str, Any],
) -> None:
    demos = record_demos(sac_checkpoint, episodes=2, seed=11, source={"checkpoint": "mem"})
    assert demos.num_episodes == 2
    assert list(demos.episode_lengths) == [20, 20]
    assert demos.truncations.sum() == 2
    assert not demos.terminations.any()
    assert demos.metadata["source"]["policy"] == "deterministic"
    assert demos.metadata["source"]["checkpoint"] == "mem"
    assert demos.metadata["action"]["env_low"] == [-2.0]
    assert demos.metadata["env"]["id"] == "Pendulum-v1"
    config = RunConfig.model_validate(SAC_CONFIG)
    envs = make_envs(config.env, num_envs=1, seed=11, device="cpu", for_eval=True)
    try:
        obs = envs.reset(seed=11)
        steps = demos.transitions()
        for t in range(demos.num_transitions):
            np.testing.assert_array_equal(obs.numpy()[0], steps["obs"][t])
            result = envs.step(torch.as_tensor(steps["actions"][t : t + 1]))
            np.testing.assert_array_equal(result.final_obs.numpy()[0], steps["next_obs"][t])
            assert float(result.reward[0]) == float(steps["rewards"][t])
            obs = result.obs
    finally:
        envs.close()


def test_the_stochastic_policy_records_other_actions_than_the_deterministic_one(
    sac_checkpoint: dict[str, Any],
) -> None:
    mode = record_demos(sac_checkpoint, episodes=1, seed=5)
    sampled = record_demos(sac_checkpoint, episodes=1, seed=5, stochastic=True)
    assert sampled.metadata["source"]["policy"] == "stochastic"
    assert not np.array_equal(mode.actions, sampled.actions)
    assert np.abs(sampled.actions).max() <= 1.0
    again = record_demos(sac_checkpoint, episodes=1, seed=5, stochastic=True)
    np.testing.assert_array_equal(again.actions, sampled.actions)  # seeded: the same samples


def test_parallel_envs_record_whole_episodes_only(sac_checkpoint: dict[str, Any]) -> None:
    demos = record_demos(sac_checkpoint, episodes=3, seed=1, num_envs=2)
    assert demos.num_episodes == 3
    assert list(demos.episode_lengths) == [20, 20, 20]
    demos.check()


def test_canary_demos_records_from_a_checkpoint_directory(
    sac_checkpoint: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    save_checkpoint(sac_checkpoint, tmp_path / "ck" / "step_000000000040.pt")
    out = tmp_path / "demos.npz"
    assert main(["demos", str(tmp_path / "ck"), "--episodes", "2", "--out", str(out), "--seed", "4"]) == 0
    assert "wrote" in capsys.readouterr().err
    header = read_demos_header(out)
    assert header["episodes"] == 2
    assert header["canary_version"]
    assert header["source"]["checkpoint"].endswith("step_000000000040.pt")
    assert header["source"]["checkpoint_step"] == 40


def test_canary_demos_says_what_is_missing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demos", str(tmp_path / "none.pt"), "--episodes", "1", "--out", str(tmp_path / "o")]) != 0
    assert "checkpoint not found" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["demos", str(tmp_path / "empty"), "--episodes", "1", "--out", str(tmp_path / "o")]) != 0
    assert "holds no checkpoint" in capsys.readouterr().err
