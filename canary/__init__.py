"""Canary: log RL training to a Canary server with `canary.init()` and `run.log()`."""

__version__ = "0.1.0"
