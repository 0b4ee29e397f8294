"""Checkpoints: atomic files, clear errors, and PPO resume that is bit-for-bit the uninterrupted run."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch

from rl.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from rl.config import RunConfig
from rl.sink import MemorySink
from rl.train import train


def test_save_is_atomic_and_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "ckpt.pt"
    state = {"step": 5, "weights": torch.arange(3.0), "config": {"algo": "ppo"}}
    save_checkpoint(state, path)
    assert [p.name for p in path.parent.iterdir()] == ["ckpt.pt"]  # no temp file left behind
    loaded = load_checkpoint(path)
    assert loaded["step"] == 5
    assert torch.equal(loaded["weights"], torch.arange(3.0))


def test_load_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="checkpoint not found"):
        load_checkpoint(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot read checkpoint"):
        load_checkpoint(bad)
    torch.save([1, 2], tmp_path / "list.pt")
    with pytest.raises(CheckpointError, match="not a Canary checkpoint"):
        load_checkpoint(tmp_path / "list.pt")


def _config(env: dict[str, Any], ppo: dict[str, Any], total: int, every: int) -> RunConfig:
    return RunConfig.model_validate(
        {
            "algo": "ppo",
            "env": env,
            "total_timesteps": total,
            "seed": 3,
            "ppo": ppo,
            "eval": {"every_steps": every, "episodes": 2},
        }
    )


def _untimed(points: list[tuple[int, str, float]], after: int) -> list[tuple[int, str, float]]:
    return [p for p in points if p[0] > after and not p[1].startswith("time/")]


@pytest.mark.parametrize(
    ("env", "ppo"),
    [
        ({"id": "CartPole-v1", "num_envs": 4}, {"num_steps": 16, "num_minibatches": 2, "update_epochs": 2}),
        (
            {"id": "Pendulum-v1", "num_envs": 2, "max_episode_steps": 40},
            {
                "num_steps": 32,
                "num_minibatches": 2,
                "update_epochs": 2,
                "obs_normalization": True,
                "reward_normalization": True,
                "anneal_lr": True,
                "target_kl": 0.05,
            },
        ),
    ],
    ids=["cartpole-native", "pendulum-normalized"],
)
def test_ppo_resume_is_bit_for_bit(tmp_path: Path, env: dict[str, Any], ppo: dict[str, Any]) -> None:
    batch = env["num_envs"] * ppo["num_steps"]
    config = _config(env, ppo, total=batch * 12, every=batch * 3)
    full = MemorySink()
    train(config, full)
    checkpoint_steps = [step for step, _, _ in full.checkpoints]
    assert checkpoint_steps == [batch * 3, batch * 6, batch * 9, batch * 12]
    resume_step, state, _ = full.checkpoints[1]
    path = save_checkpoint(state, tmp_path / "ckpt.pt")
    resumed = MemorySink()
    result = train(config, resumed, resume=load_checkpoint(path))
    assert result.final_step == batch * 12
    expected = _untimed(full.points, resume_step)
    assert expected, "the run logged nothing after the checkpoint"
    assert _untimed(resumed.points, resume_step) == expected  # exact floats, not approx
    assert {k for _, k, _ in expected} >= {"losses/policy_loss", "eval/return", "train/return"}


def test_stop_writes_a_final_checkpoint_and_returns() -> None:
    config = _config(
        {"id": "CartPole-v1", "num_envs": 2}, {"num_steps": 8, "num_minibatches": 1}, 10_000, 5_000
    )
    sink = MemorySink(stop_at_step=32)
    result = train(config, sink)
    assert result.stop_reason == "stop"
    assert result.final_step == 32
    assert [step for step, _, _ in sink.checkpoints] == [32]
    assert sink.checkpoints[0][1]["config"]["algo"] == "ppo"
