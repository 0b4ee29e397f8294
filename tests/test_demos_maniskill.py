"""ManiSkill's own demonstrations (issue 16) converted to demos files, and used only where task and control mode match.

The trajectory files are written here the way mani_skill.utils' RecordEpisode lays them out (`traj_<id>`
groups of obs, actions, terminated, truncated, success, rewards; a JSON of env_info and episodes), so the
test needs no simulator.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
import torch
from fastapi.testclient import TestClient

from canary.cli import main
from rl.config import RunConfig
from rl.demos import DemosError, load_demos, read_maniskill_trajectories
from rl.offline_replay import load_offline_replay

OBS_DIM, ACTION_DIM = 5, 3


def write_trajectories(
    path: Path,
    lengths: tuple[int, ...] = (4, 3),
    *,
    control_mode: str = "pd_ee_delta_pos",
    obs_mode: str = "state",
    rewards: bool = True,
    dict_obs: bool = False,
    action_scale: float = 1.0,
) -> Path:
    """A ManiSkill-style trajectory file and its JSON; episode i's last step is a success that terminates."""
    episodes = []
    with h5py.File(path, "w") as handle:
        for index, length in enumerate(lengths):
            group = handle.create_group(f"traj_{index}")
            obs = (
                np.arange((length + 1) * OBS_DIM, dtype=np.float32).reshape(length + 1, OBS_DIM) + 100 * index
            )
            if dict_obs:
                group.create_group("obs").create_dataset("agent", data=obs)
            else:
                group.create_dataset("obs", data=obs)
            actions = np.linspace(-1, 1, length * ACTION_DIM, dtype=np.float32).reshape(length, ACTION_DIM)
            group.create_dataset("actions", data=actions * action_scale)
            done = np.zeros(length, dtype=bool)
            done[-1] = index == 0  # episode 0 terminates on success; episode 1 was cut by the recorder
            group.create_dataset("terminated", data=done)
            group.create_dataset("truncated", data=np.zeros(length, dtype=bool))
            group.create_dataset("success", data=done)
            if rewards:
                group.create_dataset("rewards", data=np.full(length, 0.25 * (index + 1), dtype=np.float32))
            episodes.append(
                {
                    "episode_id": index,
                    "control_mode": control_mode,
                    "elapsed_steps": length,
                    "success": bool(done[-1]),
                }
            )
    meta = {
        "env_info": {
            "env_id": "PickCube-v1",
            "env_kwargs": {"obs_mode": obs_mode, "control_mode": control_mode},
            "max_episode_steps": 50,
        },
        "source_type": "motionplanning",
        "episodes": episodes,
    }
    path.with_suffix(".json").write_text(json.dumps(meta))
    return path


def test_maniskill_trajectories_convert_step_for_step(tmp_path: Path) -> None:
    demos = read_maniskill_trajectories(write_trajectories(tmp_path / "pick.h5"))
    assert list(demos.episode_lengths) == [4, 3]
    assert demos.obs_shape == (OBS_DIM,)
    assert demos.action_shape == (ACTION_DIM,)
    with h5py.File(tmp_path / "pick.h5") as raw:
        np.testing.assert_array_equal(demos.observations[:5], raw["traj_0/obs"][:])
        np.testing.assert_array_equal(demos.observations[5:], raw["traj_1/obs"][:])
        np.testing.assert_array_equal(demos.actions[4:], raw["traj_1/actions"][:])
    assert demos.rewards.tolist() == [0.25] * 4 + [0.5] * 3
    assert demos.terminations.tolist() == [False, False, False, True, False, False, False]
    assert demos.truncations.tolist() == [False] * 6 + [True]  # cut by the recorder: the MDP goes on
    assert demos.success_once.tolist() == [True, False]  # type: ignore[union-attr]
    assert demos.metadata["env"] == {
        "id": "PickCube-v1",
        "kwargs": {"obs_mode": "state", "control_mode": "pd_ee_delta_pos"},
    }
    assert demos.metadata["source"]["kind"] == "maniskill"
    assert demos.metadata["source"]["source_type"] == "motionplanning"
    assert read_maniskill_trajectories(tmp_path / "pick.h5", episodes=1).num_episodes == 1


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"dict_obs": True, "obs_mode": "state_dict"}, "dict observations \\(obs_mode 'state_dict'\\)"),
        ({"rewards": False}, "recorded without rewards: convert with python -m mani_skill"),
        (
            {"action_scale": 2.0, "control_mode": "pd_joint_pos"},
            "actions \\(pd_joint_pos\\) are not in \\[-1, 1\\]",
        ),
    ],
)
def test_maniskill_trajectories_canary_cannot_train_on_say_how_to_convert_them(
    tmp_path: Path, options: dict[str, Any], message: str
) -> None:
    with pytest.raises(DemosError, match=message):
        read_maniskill_trajectories(write_trajectories(tmp_path / "pick.h5", **options))
    (tmp_path / "pick.json").unlink()
    with pytest.raises(DemosError, match=r"pick\.json is missing"):
        read_maniskill_trajectories(tmp_path / "pick.h5")


def test_canary_demos_converts_a_maniskill_trajectory_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source = write_trajectories(tmp_path / "pick.h5")
    assert main(["demos", str(source), "--out", str(tmp_path / "pick.npz")]) == 0
    assert "2 episodes, 7 steps" in capsys.readouterr().err
    converted = load_demos(tmp_path / "pick.npz")
    assert converted.metadata["canary_version"]
    assert converted.metadata["action"]["shape"] == [ACTION_DIM]
    assert (
        main(
            [
                "demos",
                str(write_trajectories(tmp_path / "bad.h5", rewards=False)),
                "--out",
                str(tmp_path / "x.npz"),
            ]
        )
        != 0
    )
    assert "recorded without rewards" in capsys.readouterr().err


def pickcube(**kwargs: Any) -> RunConfig:
    return RunConfig.model_validate(
        {"algo": "sac", "env": {"id": "PickCube-v1", "kwargs": kwargs}, "total_timesteps": 1000,
         "sac": {"learning_starts": 100, "buffer_size": 1000}, "warm_start": {"replay_from": ["demos:X"]}}
    )  # fmt: skip


def test_maniskill_demos_train_only_a_run_of_the_same_task_and_control_mode(tmp_path: Path) -> None:
    assert (
        main(["demos", str(write_trajectories(tmp_path / "pick.h5")), "--out", str(tmp_path / "p.npz")]) == 0
    )
    path = tmp_path / "p.npz"

    def load(config: RunConfig) -> Any:
        config.warm_start.replay_from = [f"demos:{path}"]
        return load_offline_replay(
            config, obs_dim=OBS_DIM, action_shape=(ACTION_DIM,), discrete=False, device=torch.device("cpu")
        )

    offline = load(pickcube(control_mode="pd_ee_delta_pos"))
    assert offline is not None
    assert len(offline) == 7
    assert int(offline.stop_bootstrap.sum()) == 1  # episode 0's termination
    wrong = "control mode 'pd_ee_delta_pos', the run's env.kwargs.control_mode is 'pd_joint_delta_pos'"
    with pytest.raises(DemosError, match=re.escape(wrong)):
        load(pickcube(control_mode="pd_joint_delta_pos"))
    with pytest.raises(
        DemosError, match=re.escape("is none (the task's default): set env.kwargs.control_mode")
    ):
        load(pickcube())
    other = pickcube(control_mode="pd_ee_delta_pos").model_copy(deep=True)
    other.env.id = "PushCube-v1"
    with pytest.raises(DemosError, match="demonstrations of PickCube-v1, the run's env is PushCube-v1"):
        load(other)


def test_submission_refuses_maniskill_demos_of_another_control_mode(
    client: TestClient, tmp_path: Path
) -> None:
    assert (
        main(["demos", str(write_trajectories(tmp_path / "pick.h5")), "--out", str(tmp_path / "p.npz")]) == 0
    )
    config = pickcube(control_mode="pd_joint_delta_pos").model_dump(mode="json")
    config["warm_start"]["replay_from"] = [f"demos:{tmp_path / 'p.npz'}"]
    answer = client.post("/api/jobs", json={"config": config}, headers=client.auth_headers)  # type: ignore[attr-defined]
    assert answer.status_code == 422, answer.text
    assert "recorded with control mode 'pd_ee_delta_pos'" in answer.text
