"""Checkpoint files: one dict per file, written atomically so a crash never leaves a half-written checkpoint.

The dict a trainer writes holds (keys by convention): "algo", "config" (RunConfig as a dict), "step",
"models" / "optimizers" (state dicts), "normalizers", "rng" (rl.seeding.get_rng_state), "env_state"
(pickled vector-env state where the env allows it, else None), "clock" (rl.timing.TrainClock state),
"replay" (SAC, when checkpoint.save_replay), and algorithm-specific extras.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import torch


class CheckpointError(Exception):
    """A checkpoint file that is missing, unreadable or not a Canary checkpoint."""


def save_checkpoint(state: dict[str, Any], path: str | Path) -> Path:
    """Write `state` to `path` atomically (temp file in the same directory, fsync, rename) and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            torch.save(state, handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    return path


def load_checkpoint(path: str | Path, *, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint dict written by save_checkpoint (tensors mapped to `map_location`)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        # weights_only=False: the dict carries RNG states and pickled env state, not only tensors. Only load
        # checkpoints this installation wrote.
        state = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as exc:
        raise CheckpointError(f"cannot read checkpoint {path}: {exc}") from exc
    if not isinstance(state, dict) or "step" not in state:
        raise CheckpointError(f"{path} is not a Canary checkpoint (expected a dict with a 'step')")
    return state
