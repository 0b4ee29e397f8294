"""PPO solves CartPole-v1 within a bounded number of steps (stopping as soon as an evaluation reaches 475)."""

from __future__ import annotations

from collections.abc import Mapping

from rl.config import RunConfig
from rl.sink import MemorySink, StopReason
from rl.train import train


class _StopWhenSolved(MemorySink):
    def __init__(self, threshold: float) -> None:
        super().__init__()
        self.threshold = threshold
        self.solved_at: int | None = None

    def log(self, metrics: Mapping[str, float], *, step: int) -> None:
        super().log(metrics, step=step)
        if self.solved_at is None and metrics.get("eval/return", float("-inf")) >= self.threshold:
            self.solved_at = step

    def should_stop(self) -> StopReason | None:
        return "stop" if self.solved_at is not None else None


def test_ppo_solves_cartpole() -> None:
    config = RunConfig.model_validate(
        {
            "algo": "ppo",
            "env": {"id": "CartPole-v1", "num_envs": 8},
            "total_timesteps": 80_000,
            "seed": 1,
            "ppo": {
                "num_steps": 32,
                "learning_rate": 1e-3,
                "anneal_lr": True,
                "gamma": 0.98,
                "gae_lambda": 0.8,
                "num_minibatches": 1,
                "update_epochs": 20,
            },
            "eval": {"every_steps": 5_000, "episodes": 10},
        }
    )
    sink = _StopWhenSolved(475.0)
    result = train(config, sink)
    assert sink.solved_at is not None, f"eval/return never reached 475: {sink.series('eval/return')}"
    assert result.stop_reason == "stop"
    names = {key for _, key, _ in sink.points}
    assert names >= {
        "train/return",
        "train/episode_len",
        "losses/value_loss",
        "losses/policy_loss",
        "losses/entropy",
        "losses/approx_kl",
        "losses/clip_fraction",
        "losses/explained_variance",
        "losses/grad_norm",
        "time/rollout_time",
        "time/update_time",
        "time/sps",
        "eval/return",
        "eval/episode_len",
    }
    assert "train/action_saturation" not in names  # discrete actions have no saturation


def test_ppo_continuous_logs_action_saturation() -> None:
    config = RunConfig.model_validate(
        {
            "algo": "ppo",
            "env": {"id": "Pendulum-v1", "num_envs": 2},
            "total_timesteps": 256,
            "ppo": {"num_steps": 64, "num_minibatches": 2, "update_epochs": 1},
            "eval": {"every_steps": 10_000, "episodes": 1},
        }
    )
    sink = MemorySink()
    train(config, sink)
    saturation = sink.series("train/action_saturation")
    assert len(saturation) == 2
    assert all(0.0 <= v <= 1.0 for _, v in saturation)
    assert sink.series("eval/return")[-1][0] == 256  # the final evaluation at the end of the budget
