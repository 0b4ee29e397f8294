"""A background thread that does one piece of work every few seconds, for the server's housekeeping loops."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any


class Periodic:
    """Calls `work` every `interval_s` seconds on a daemon thread until stopped.

    A call that raises is logged (to `log`, saying `what` failed) and tried again at the next interval: a
    housekeeping pass that fails once must not take the server down. A thread starts only once, so each start
    of the app makes its own.
    """

    def __init__(
        self,
        name: str,
        interval_s: float,
        work: Callable[[], Any],
        *,
        log: logging.Logger,
        what: str,
        join_s: float = 30.0,
    ) -> None:
        self.interval_s = interval_s
        self._work = work
        self._log = log
        self._what = what
        self._join_s = join_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        """Stop after the pass in progress, if any (waiting at most `join_s`)."""
        self._stop.set()
        self._thread.join(timeout=self._join_s)

    def _loop(self) -> None:
        while not self._stop.wait(self.interval_s):
            try:
                self._work()
            except Exception:  # tried again next interval; the server stays up
                self._log.exception("%s failed", self._what)
