"""The small files a worker and its training child share: the stop request, the progress, the result.

They live in one directory per attempt (under the job's artifact_dir), so a stale file from an earlier
attempt can never be mistaken for this one's. Every write is atomic (temp file + rename): a reader sees the
old content or the new one, never half of it.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, cast, get_args

from canary.errors import CanaryError
from rl.sink import StopReason
from workers.claimed import ClaimedJob

STOP_REASONS: tuple[str, ...] = get_args(StopReason)


def write_atomic(path: Path, text: str) -> None:
    """Replace `path` with `text` so a concurrent reader sees either the old file or the new one."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def new_attempt_directory(job: ClaimedJob) -> str:
    """Create a fresh directory for this attempt of `job` under its artifact_dir's `attempts/`; returns its path."""
    if not job.artifact_dir:
        raise CanaryError(f"job {job.id} came without an artifact_dir; is the server a Canary server?")
    attempts = Path(job.artifact_dir) / "attempts"
    try:
        attempts.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CanaryError(f"cannot create the job's artifact directory {attempts}: {exc}") from exc
    return tempfile.mkdtemp(prefix=f"job{job.id}-attempt{job.attempt}-", dir=attempts)


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (FileNotFoundError, ValueError):
        return None
    return data if isinstance(data, dict) else None


class ControlFiles:
    """The shared files of one attempt: `control` (parent → child), `progress.json` and `result.json` (child → parent)."""

    def __init__(self, directory: str | os.PathLike[str]) -> None:
        self.directory = Path(directory)
        self.control = self.directory / "control"
        self.progress = self.directory / "progress.json"
        self.result = self.directory / "result.json"
        self.record = self.directory / "record"
        self.stdout = self.directory / "stdout.log"
        self.stderr = self.directory / "stderr.log"

    def request_stop(self, reason: StopReason) -> None:
        """Ask the child to stop for `reason` (the parent then signals it so it looks at once)."""
        if reason not in STOP_REASONS:
            raise ValueError(f"unknown stop reason {reason!r}; expected one of {', '.join(STOP_REASONS)}")
        write_atomic(self.control, reason)

    def stop_request(self) -> StopReason | None:
        """The stop the parent asked for, if any."""
        try:
            text = self.control.read_text().strip()
        except FileNotFoundError:
            return None
        return cast(StopReason, text) if text in STOP_REASONS else None

    def request_recording(self, reason: str = "after-alert") -> None:
        """Ask the child to record its next evaluation (the server asks after a collapse alert)."""
        write_atomic(self.record, reason)

    def take_recording_request(self) -> str | None:
        """The recording the parent asked for, consumed: the next call answers None until it asks again."""
        try:
            reason = self.record.read_text().strip()
            self.record.unlink()
        except FileNotFoundError:
            return None
        return reason or None

    def write_progress(self, step: int) -> None:
        """Record the last env step the trainer reached (the parent heartbeats with it)."""
        write_atomic(self.progress, json.dumps({"step": int(step)}))

    def read_progress(self) -> int | None:
        """The last step the child recorded, or None before its first log."""
        data = _read_json(self.progress)
        step = data.get("step") if data else None
        return step if isinstance(step, int) else None

    def write_result(self, outcome: str, *, step: int | None, summary: dict[str, Any]) -> None:
        """Record how training ended: `finished`, or the stop reason it obeyed."""
        payload = {"outcome": outcome, "step": step, "summary": summary}
        write_atomic(self.result, json.dumps(payload, default=str))

    def read_result(self) -> dict[str, Any] | None:
        """What the child wrote with write_result, or None when it wrote nothing."""
        return _read_json(self.result)

    def stderr_tail(self, max_chars: int = 4000) -> str:
        """The end of the child's stderr, where a traceback or a one-line error ends up."""
        try:
            with self.stderr.open("rb") as f:
                f.seek(0, os.SEEK_END)
                size = f.tell()
                f.seek(max(0, size - max_chars))
                data = f.read()
        except FileNotFoundError:
            return ""
        text = data.decode("utf-8", errors="replace")
        if size > max_chars:
            # Drop the partial first line so the tail starts cleanly.
            text = text.split("\n", 1)[-1]
        return text.strip()
