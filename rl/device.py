"""Which torch device a run config's `device` names on this machine.

The training entry point (rl.train.train) resolves it once and hands the device to the algorithm.
"""

from __future__ import annotations

import torch


def resolve_device(requested: str) -> torch.device:
    """The torch device for a config's `device` ("auto": CUDA where available, else CPU)."""
    if requested == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("device 'cuda' requested but CUDA is not available on this machine")
    if requested == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(requested)
