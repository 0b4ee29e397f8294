"""Collapse detection for RL training runs: pure Python, torch-free, incremental, with JSON-serializable state.

`Monitor(context).feed(key, step, value) -> list[Alert]` is the entry point for the server (on ingest) and for
`canary doctor` (over a finished log); `replay(points, context)` runs a whole log at once.
"""

from rl.collapse.alerts import ADVICE, INFRASTRUCTURE, TITLES, Alert
from rl.collapse.detectors import RunContext
from rl.collapse.monitor import ALL_SIGNATURES, Monitor, episodes_of, replay

__all__ = [
    "ADVICE",
    "ALL_SIGNATURES",
    "INFRASTRUCTURE",
    "TITLES",
    "Alert",
    "Monitor",
    "RunContext",
    "episodes_of",
    "replay",
]
