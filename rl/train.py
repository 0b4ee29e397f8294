"""The one training entry point: `train(config, sink, resume=)` picks the algorithm and runs it to the end."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import torch

from rl.config import RunConfig
from rl.sink import StopReason, TrainingSink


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


def resolve_device(requested: str) -> torch.device:
    """The torch device for a config's `device` ("auto": CUDA where available, else CPU)."""
    if requested == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("device 'cuda' requested but CUDA is not available on this machine")
    if requested == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(requested)


def train(config: RunConfig, sink: TrainingSink, *, resume: dict[str, Any] | None = None) -> TrainResult:
    """Train `config` to its budget (or until the sink says stop), reporting through `sink`.

    `resume` is a checkpoint dict (rl.checkpoint.load_checkpoint) of the same algorithm to continue from.
    """
    torch.set_num_threads(config.torch_threads)
    resolve_device(config.device)  # fail before building anything when the device is not there
    if resume is not None and resume.get("algo") not in (None, config.algo):
        raise ValueError(f"checkpoint is of algo '{resume.get('algo')}', the config asks for '{config.algo}'")
    started = time.perf_counter()
    if config.algo == "ppo":
        from rl import ppo

        result = ppo.train(config, sink, resume=resume)
    elif config.algo == "sac":
        from rl import sac

        result = sac.train(config, sink, resume=resume)
    else:  # pragma: no cover - RunConfig allows only the two
        raise ValueError(f"unknown algo '{config.algo}'")
    result.wall_time = time.perf_counter() - started
    return result
