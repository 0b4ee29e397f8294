"""Canary: log RL training to a Canary server with `canary.init()` and `run.log()`."""

from canary.sdk import Run, init
from canary.version import __version__

__all__ = ["Run", "__version__", "init"]
