"""The training sink a worker's child trains with: metrics through the SDK, checkpoints to the artifact store.

Order matters for the "no point lost, none duplicated" promise: before a checkpoint is registered (and so
becomes the place a reclaimed job resumes from), every point logged up to its step is flushed to the server
or to the SDK's spool. A resumed run then re-logs only steps after the checkpoint, and those overwrite
(idempotent on run, key, step) whatever the lost attempt had sent past it.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol

from canary.errors import ServerError, ServerUnavailable
from rl.checkpoint import save_checkpoint
from rl.sink import StopReason
from workers.control import ControlFiles

log = logging.getLogger("canary.worker.child")


class MetricRun(Protocol):
    """The part of the SDK's run object the sink uses."""

    def log(self, metrics: Mapping[str, float], step: int | None = None) -> None: ...

    def flush(self, timeout: float | None = None) -> bool: ...


class CheckpointRegistry(Protocol):
    """The REST call that records a checkpoint (canary.client.CanaryClient has it)."""

    def register_checkpoint(
        self, run_id: int, step: int, path: str, metrics: Mapping[str, Any], healthy: bool = True
    ) -> int: ...


class StopFlag:
    """The answer to `should_stop()`: set by signals in the child, or read from the parent's control file.

    SIGUSR1 only marks the file as worth reading (a signal handler should do nothing slow); the file is also
    re-read every `poll_every` seconds in case a signal was missed.
    """

    def __init__(
        self, files: ControlFiles, *, clock: Callable[[], float] = time.monotonic, poll_every: float = 2.0
    ) -> None:
        self.files = files
        self.clock = clock
        self.poll_every = poll_every
        self._forced: StopReason | None = None
        self._requested: StopReason | None = None
        self._look = True
        self._last_read = -math.inf

    def poke(self) -> None:
        """The parent signalled: read the control file at the next check."""
        self._look = True

    def force(self, reason: StopReason) -> None:
        """Stop for `reason` whatever the control file says (SIGTERM, or the parent died)."""
        self._forced = reason

    def reason(self) -> StopReason | None:
        """Why training should stop now, or None to go on."""
        if self._forced is not None:
            return self._forced
        now = self.clock()
        if self._look or now - self._last_read >= self.poll_every:
            self._look = False
            self._last_read = now
            self._requested = self.files.stop_request()
        return self._requested


def _finite_metrics(metrics: Mapping[str, Any]) -> dict[str, float]:
    out: dict[str, float] = {}
    for key, value in metrics.items():
        try:
            out[key] = float(value)
        except (TypeError, ValueError):
            continue
    return out


class WorkerSink:
    """A TrainingSink for jobs: logs through the SDK, writes and registers checkpoints, obeys the stop flag."""

    def __init__(
        self,
        *,
        run: MetricRun,
        registry: CheckpointRegistry,
        run_id: int,
        checkpoint_dir: str | Path,
        files: ControlFiles,
        stop: StopFlag,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        progress_every: float = 1.0,
        register_retry_seconds: float = 30.0,
        flush_timeout: float = 30.0,
    ) -> None:
        self.run = run
        self.registry = registry
        self.run_id = run_id
        self.checkpoint_dir = Path(checkpoint_dir)
        self.files = files
        self.stop = stop
        self.clock = clock
        self.sleep = sleep
        self.progress_every = progress_every
        self.register_retry_seconds = register_retry_seconds
        self.flush_timeout = flush_timeout
        self.last_step: int | None = None
        self.obeyed: StopReason | None = None  # the stop reason training was told, if any
        self.checkpoints: list[tuple[int, Path, int | None]] = []  # (step, path, server id)
        self.last_eval: dict[str, float] = {}
        self._progress_at = -math.inf

    def log(self, metrics: Mapping[str, float], *, step: int) -> None:
        self.run.log(dict(metrics), step=step)
        self.last_step = step
        now = self.clock()
        if now - self._progress_at >= self.progress_every:
            self._progress_at = now
            self.files.write_progress(step)

    def save_checkpoint(self, state: dict[str, Any], *, step: int, metrics: Mapping[str, float]) -> None:
        path = save_checkpoint(state, self.checkpoint_dir / f"ckpt_{step}.pt")
        # Points up to `step` must be safe before a resume can start from here (see the module docstring).
        if not self.run.flush(timeout=self.flush_timeout):
            # Undelivered points stay in the SDK's spool and are replayed; the resume cannot lose them.
            log.warning("points up to step %d not yet on the server; they are kept in the spool", step)
        numbers = _finite_metrics(metrics)
        if numbers:
            self.last_eval = numbers
        # A checkpoint written because a rollback was asked is after the collapse: never resume from it.
        healthy = self.stop.reason() != "rollback"
        checkpoint_id = self._register(step, path, numbers, healthy)
        self.checkpoints.append((step, path, checkpoint_id))
        self.last_step = max(step, self.last_step or 0)
        self.files.write_progress(self.last_step)

    def take_recording_request(self) -> str | None:
        """The recording asked for ("after-alert") once after the server asked, else None."""
        return self.files.take_recording_request()

    def should_stop(self) -> StopReason | None:
        reason = self.stop.reason()
        if reason is not None:
            self.obeyed = reason
        return reason

    def _register(self, step: int, path: Path, metrics: dict[str, float], healthy: bool) -> int | None:
        deadline = self.clock() + self.register_retry_seconds
        delay = 0.5
        while True:
            try:
                return self.registry.register_checkpoint(
                    self.run_id, step, str(path), metrics, healthy=healthy
                )
            except ServerUnavailable as exc:
                if self.clock() >= deadline:
                    # Training goes on; a resume will start from an earlier registered checkpoint instead.
                    log.warning("checkpoint at step %d written but not registered (%s)", step, exc)
                    return None
                self.sleep(delay)
                delay = min(delay * 2, 5.0)
            except ServerError as exc:
                log.warning("checkpoint at step %d written but the server refused it: %s", step, exc)
                return None
