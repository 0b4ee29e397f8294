"""The one training entry point: `train(config, sink, resume=)` picks the algorithm and runs it to the end.

It is also the one place a training's process-wide settings are made: torch's thread count and the device,
which it resolves once and hands to the algorithm (rl.sac.train, rl.ppo.train take the device they are given).
"""

from __future__ import annotations

import time
from typing import Any

import torch

from rl import ppo, sac
from rl.config import RunConfig
from rl.device import resolve_device
from rl.init_from import RunWeights
from rl.offline_replay import RunReplay
from rl.result import TrainResult
from rl.sink import TrainingSink

__all__ = ["TrainResult", "resolve_device", "train"]


def train(
    config: RunConfig,
    sink: TrainingSink,
    *,
    resume: dict[str, Any] | None = None,
    run_replay: RunReplay | None = None,
    run_weights: RunWeights | None = None,
) -> TrainResult:
    """Train `config` to its budget (or until the sink says stop), reporting through `sink`.

    `resume` is a checkpoint dict (rl.checkpoint.load_checkpoint) of the same algorithm to continue from;
    `run_replay` reads another run's saved replay where `warm_start.replay_from` names one (`run:ID`),
    `run_weights` another run's best checkpoint where `warm_start.init_from` names one.
    """
    torch.set_num_threads(config.torch_threads)
    device = resolve_device(config.device)  # fails before anything is built when the device is not there
    if resume is not None and resume.get("algo") not in (None, config.algo):
        raise ValueError(f"checkpoint is of algo '{resume.get('algo')}', the config asks for '{config.algo}'")
    started = time.perf_counter()
    if config.algo == "ppo":
        result = ppo.train(config, sink, device=device, resume=resume, run_weights=run_weights)
    elif config.algo == "sac":
        result = sac.train(
            config, sink, device=device, resume=resume, run_replay=run_replay, run_weights=run_weights
        )
    else:  # pragma: no cover - RunConfig allows only the two
        raise ValueError(f"unknown algo '{config.algo}'")
    result.wall_time = time.perf_counter() - started
    return result
