"""Jobs for tests that run real workers: a tiny PPO config, the terminal states, and waiting on a condition."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

TERMINAL = ("succeeded", "stopped", "failed", "cancelled")


def ppo_config(
    total: int, checkpoint_every: int | None = None, *, resources: dict[str, Any] | None = None
) -> dict[str, Any]:
    """A CartPole PPO job small enough to train in seconds on one core."""
    config: dict[str, Any] = {
        "algo": "ppo",
        "env": {"id": "CartPole-v1", "num_envs": 2},
        "total_timesteps": total,
        "seed": 1,
        "ppo": {"num_steps": 64, "update_epochs": 1, "num_minibatches": 2, "hidden_sizes": [16, 16]},
        "eval": {"every_steps": 512, "episodes": 1},
    }
    if resources is not None:
        config["resources"] = resources
    if checkpoint_every:
        config["checkpoint"] = {"every_steps": checkpoint_every}
    return config


def wait_for(predicate: Callable[[], Any], timeout: float, what: str) -> Any:
    """Poll `predicate` until it returns something truthy and return that; fail the test after `timeout` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.3)
    raise AssertionError(f"timed out waiting for {what}")
