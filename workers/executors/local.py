"""The local executor: each job trains in its own `python -m workers.child` subprocess on this machine."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
from collections.abc import Mapping
from typing import IO

from rl.sink import StopReason
from workers.claimed import ClaimedJob, TrainingTask
from workers.control import ControlFiles, new_attempt_directory
from workers.loop import ChildExit


class LocalExecution:
    """A training child running as a subprocess in its own session (so it can be killed with its helpers)."""

    def __init__(self, process: subprocess.Popen[bytes], files: ControlFiles, logs: list[IO[bytes]]) -> None:
        self.process = process
        self.files = files
        self._logs = logs

    @property
    def pid(self) -> int:
        return self.process.pid

    def poll(self) -> int | None:
        return self.process.poll()

    def request_stop(self, reason: StopReason) -> None:
        # The file says what; the signal makes the child look now instead of at its next poll.
        self.files.request_stop(reason)
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.process.pid, signal.SIGUSR1)

    def kill(self) -> None:
        # The child leads its own process group: this also ends env subprocesses it started.
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.process.pid, signal.SIGKILL)

    def last_step(self) -> int | None:
        return self.files.read_progress()

    def collect(self) -> ChildExit:
        returncode = self.process.wait()
        for handle in self._logs:
            handle.close()
        return ChildExit(
            returncode=returncode, result=self.files.read_result(), stderr_tail=self.files.stderr_tail()
        )


class LocalExecutor:
    """Starts each job's training child as a subprocess, handing it its TrainingTask on stdin."""

    def __init__(
        self,
        *,
        server: str,
        token: str | None,
        python: str = sys.executable,
        env: Mapping[str, str] | None = None,
    ) -> None:
        self.server = server
        self.token = token
        self.python = python
        self.env = dict(env) if env is not None else None

    def start(self, job: ClaimedJob) -> LocalExecution:
        """Start the child for `job` with a fresh attempt directory under the job's artifact_dir."""
        directory = new_attempt_directory(job)
        files = ControlFiles(directory)

        env = dict(os.environ if self.env is None else self.env)
        env["PYTHONUNBUFFERED"] = "1"
        # numpy/BLAS read these at import, before training sets torch's thread count.
        env.setdefault("OMP_NUM_THREADS", job.thread_count)
        env.setdefault("MKL_NUM_THREADS", job.thread_count)
        task = TrainingTask(
            job=job, server=self.server, token=self.token, control_dir=directory, parent_pid=os.getpid()
        )
        stdout = files.stdout.open("wb")
        stderr = files.stderr.open("wb")
        process = subprocess.Popen(
            [self.python, "-m", "workers.child"],
            stdin=subprocess.PIPE,
            stdout=stdout,
            stderr=stderr,
            env=env,
            start_new_session=True,
        )
        assert process.stdin is not None
        try:
            # The token goes on stdin, not argv, so `ps` never shows it.
            process.stdin.write(json.dumps(task.to_wire()).encode())
            process.stdin.close()
        except BrokenPipeError:
            pass  # the child died at once; poll() and its stderr say why
        return LocalExecution(process, files, [stdout, stderr])
