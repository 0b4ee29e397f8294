"""The one protocol a trainer talks to the outside world through.

The worker, `canary train` and the tests each plug in their own sink; the trainer never knows who listens.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal, Protocol

StopReason = Literal["stop", "cancel", "release", "rollback"]


class TrainingSink(Protocol):
    """Where a trainer sends metrics and checkpoints, and whom it asks whether to go on."""

    def log(self, metrics: Mapping[str, float], *, step: int) -> None:
        """Record scalar metrics at an env step (wall time is taken by the sink)."""

    def save_checkpoint(self, state: dict[str, Any], *, step: int, metrics: Mapping[str, float]) -> None:
        """Persist a checkpoint dict (see rl.checkpoint) written at `step`, with the eval metrics of that moment."""

    def should_stop(self) -> StopReason | None:
        """None to go on; otherwise the trainer writes a final checkpoint and returns."""


class MemorySink:
    """A sink that keeps every point and checkpoint in memory: for tests."""

    def __init__(self, stop_at_step: int | None = None) -> None:
        self.points: list[tuple[int, str, float]] = []
        self.checkpoints: list[tuple[int, dict[str, Any], dict[str, float]]] = []
        self.stop_at_step = stop_at_step
        self._last_step = 0

    def log(self, metrics: Mapping[str, float], *, step: int) -> None:
        self._last_step = step
        self.points.extend((step, key, float(value)) for key, value in metrics.items())

    def save_checkpoint(self, state: dict[str, Any], *, step: int, metrics: Mapping[str, float]) -> None:
        self.checkpoints.append((step, state, dict(metrics)))

    def should_stop(self) -> StopReason | None:
        if self.stop_at_step is not None and self._last_step >= self.stop_at_step:
            return "stop"
        return None

    def series(self, key: str) -> list[tuple[int, float]]:
        return [(step, value) for step, k, value in self.points if k == key]
