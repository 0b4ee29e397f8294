"""Training wall time split as the fast-SAC study measures it: rollout and update, evaluation excluded."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import torch


class TrainClock:
    """Accumulates rollout and update seconds; a CUDA synchronize at each boundary makes the split true on a GPU.

    Anything outside `rollout()` and `update()` (evaluation, checkpointing, logging) is not counted, so
    time/rollout_time + time/update_time is the "training wall time" axis the dashboard compares runs on.
    """

    def __init__(self, device: torch.device | str = "cpu") -> None:
        self.device = torch.device(device)
        self.rollout_time = 0.0
        self.update_time = 0.0
        self._sync = self.device.type == "cuda"

    def _synchronize(self) -> None:
        if self._sync:
            torch.cuda.synchronize(self.device)

    @contextmanager
    def _measure(self, attr: str) -> Iterator[None]:
        self._synchronize()
        start = time.perf_counter()
        try:
            yield
        finally:
            self._synchronize()
            setattr(self, attr, getattr(self, attr) + time.perf_counter() - start)

    def rollout(self) -> Any:
        """Context manager: time spent stepping envs and choosing actions."""
        return self._measure("rollout_time")

    def update(self) -> Any:
        """Context manager: time spent on gradient updates."""
        return self._measure("update_time")

    @property
    def train_time(self) -> float:
        """Rollout plus update seconds: the training wall time."""
        return self.rollout_time + self.update_time

    def metrics(self, env_steps: int) -> dict[str, float]:
        """time/rollout_time, time/update_time (cumulative seconds) and time/sps (env steps per training second)."""
        total = self.train_time
        return {
            "time/rollout_time": self.rollout_time,
            "time/update_time": self.update_time,
            "time/sps": env_steps / total if total > 0 else 0.0,
        }

    def state_dict(self) -> dict[str, float]:
        return {"rollout_time": self.rollout_time, "update_time": self.update_time}

    def load_state_dict(self, state: dict[str, float]) -> None:
        """Continue the cumulative sums after a resume, so a resumed run's time axis does not restart at zero."""
        self.rollout_time = float(state["rollout_time"])
        self.update_time = float(state["update_time"])
