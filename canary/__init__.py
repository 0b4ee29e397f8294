"""Canary: log RL training to a Canary server with `canary.init()` and `run.log()`."""

__version__ = "0.1.0"

from canary.sdk import Run, init  # noqa: E402  (after __version__, which the client reads)

__all__ = ["Run", "__version__", "init"]
