"""Checkpoint files: one dict per file, written atomically so a crash never leaves a half-written checkpoint.

The dict a trainer writes holds (keys by convention): "algo", "config" (RunConfig as a dict), "step",
"models" / "optimizers" (state dicts), "normalizers", "rng" (rl.seeding.get_rng_state), "env_state"
(pickled vector-env state where the env allows it, else None), "clock" (rl.timing.TrainClock state),
"replay" (SAC, when checkpoint.save_replay), and algorithm-specific extras.

That is tensors, dicts, lists, tuples, numbers, strings, bytes and numeric NumPy arrays (the NumPy RNG
state), so a checkpoint is read with `torch.load(weights_only=True)`: a file that asks the unpickler for
anything else (a class to build, a function to call) is refused instead of run. A worker resumes only from
a path inside the artifact store (`confined_checkpoint`), so a registered path cannot point it at any file.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rl.atomic_file import write_atomically

try:
    from numpy._core.multiarray import _reconstruct
except ImportError:  # NumPy 1.x (pyproject allows >= 1.26)
    from numpy.core.multiarray import _reconstruct  # type: ignore[no-redef]

# What a NumPy array needs from the unpickler beyond torch's own allowlist: numeric dtypes only (an object
# array would need arbitrary classes, and stays refused).
_NUMPY_DTYPES = (
    "BoolDType",
    "Int8DType",
    "Int16DType",
    "Int32DType",
    "Int64DType",
    "LongLongDType",
    "UInt8DType",
    "UInt16DType",
    "UInt32DType",
    "UInt64DType",
    "ULongLongDType",
    "Float16DType",
    "Float32DType",
    "Float64DType",
    "LongDoubleDType",
    "Complex64DType",
    "Complex128DType",
)
SAFE_GLOBALS: list[Any] = [
    _reconstruct,
    np.ndarray,
    np.dtype,
    *(getattr(np.dtypes, name) for name in _NUMPY_DTYPES if hasattr(np.dtypes, name)),
]


class CheckpointError(Exception):
    """A checkpoint file that is missing, unreadable or not a Canary checkpoint."""


def save_checkpoint(state: dict[str, Any], path: str | Path) -> Path:
    """Write `state` to `path` atomically (temp file in the same directory, fsync, rename) and return the path."""
    return write_atomically(path, lambda handle: torch.save(state, handle))


def load_checkpoint(path: str | Path, *, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint dict written by save_checkpoint (tensors mapped to `map_location`)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        with torch.serialization.safe_globals(SAFE_GLOBALS):
            state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"cannot read checkpoint {path}: {exc}") from exc
    if not isinstance(state, dict) or "step" not in state:
        raise CheckpointError(f"{path} is not a Canary checkpoint (expected a dict with a 'step')")
    return state


def confined_checkpoint(path: str | Path, roots: Sequence[str | Path]) -> Path:
    """`path` resolved (symlinks too), when it lies in a run's directory `runs/<id>/` under one of `roots`.

    `roots` are artifact stores (the server's, and a worker's own shared root); anything else is a
    CheckpointError, so a resume never reads a file outside them.
    """
    text = str(path)
    if "\x00" in text:
        raise CheckpointError("checkpoint path contains a NUL byte")
    try:
        resolved = Path(text).resolve()
        stores = [Path(root).resolve() for root in roots]
    except (OSError, RuntimeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint path {text!r} cannot be resolved: {exc}") from exc
    for store in stores:
        if not resolved.is_relative_to(store / "runs"):
            continue
        parts = resolved.relative_to(store / "runs").parts
        if len(parts) >= 2 and parts[0].isdigit():
            return resolved
    where = ", ".join(str(s / "runs") for s in stores) or "no artifact store"
    raise CheckpointError(f"checkpoint {text!r} is outside the artifact store ({where}); refusing to load it")
