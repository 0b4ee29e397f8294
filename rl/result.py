"""How a training ended: the record every algorithm's `train()` returns to the entry point (rl.train)."""

from __future__ import annotations

from dataclasses import dataclass, field

from rl.sink import StopReason


@dataclass
class TrainResult:
    """How a training ended: where, with which last evaluation, why, and how long it took."""

    final_step: int
    eval_metrics: dict[str, float] = field(default_factory=dict)
    stop_reason: StopReason | None = None
    """None when the run used its whole budget; otherwise what sink.should_stop() answered."""
    rollout_time: float = 0.0
    update_time: float = 0.0
    wall_time: float = 0.0
    """Seconds from start to return, evaluation and checkpoints included."""

    @property
    def train_time(self) -> float:
        """Rollout plus update seconds: the training wall time runs are compared on."""
        return self.rollout_time + self.update_time
