"""Tie a process's life to its parent's, so killing a worker (or `canary up`) leaves nothing running.

Both `canary up` (for the server and workers it starts) and the worker's training child use it, so it sits
below both, beside the SDK.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Callable

_PR_SET_PDEATHSIG = 1


def set_parent_death_signal(sig: int = signal.SIGTERM) -> bool:
    """Ask Linux to send `sig` to this process when its parent dies; False where that is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def new_session_dying_with_parent() -> None:
    """A `preexec_fn` for subprocesses: own session (no terminal Ctrl-C), SIGTERM when the parent dies."""
    os.setsid()
    set_parent_death_signal(signal.SIGTERM)


def watch_parent(
    parent_pid: int, on_orphan: Callable[[], None], *, grace_seconds: float, poll_seconds: float = 1.0
) -> threading.Thread:
    """Call `on_orphan` when the parent is gone, then end the process after `grace_seconds` if still alive.

    Covers systems without PR_SET_PDEATHSIG and the race where the parent died before prctl ran.
    """

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_seconds)
        on_orphan()
        time.sleep(grace_seconds)
        os._exit(1)

    thread = threading.Thread(target=watch, name="canary-parent-watch", daemon=True)
    thread.start()
    return thread
