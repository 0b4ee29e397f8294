"""The Ray executor: each job trains as a Ray task, placed by Ray on a node with the resources it asks for.

The worker still claims, heartbeats and reports (workers/loop.py); only where training runs changes. The
task runs the same entry point as the local child (`workers.child.run_training`) and logs through the SDK
over HTTP, so every Ray node must reach the server's URL. Its attempt directory (stop request, progress,
result) sits under the job's artifact_dir, which on a cluster is a directory every node mounts at the same
path (`canary worker --artifact-dir`): the same place its checkpoints go, so a requeued job resumes on any
node.

- a stop, cancel or release is written to the control file, which the task reads every second; a task that
  has not stopped within the worker's grace period is ended with `ray.cancel(force=True)`;
- a task whose process or node dies is *lost*: the worker reports nothing, the lease expires and the
  server requeues the job, which the next claim resumes from its last checkpoint (Ray's own retries are off
  so that the lease, with its attempt count, decides).
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Mapping
from typing import Any

import ray
from pydantic import ValidationError

from rl.config import RunConfig
from rl.sink import StopReason
from workers.claimed import ClaimedJob, TrainingTask
from workers.control import ControlFiles, new_attempt_directory
from workers.loop import ChildExit

log = logging.getLogger("canary.worker.ray")

STOP_POLL_SECONDS = 1.0
PID_FILE = "pid"


def _train_task(wire: dict[str, Any]) -> dict[str, Any]:
    """Body of the Ray task: train one job (its TrainingTask.to_wire()) in this Ray worker process.

    Returns {returncode, stderr}, with the local child's exit codes (workers.child).
    """
    from workers.child import EXIT_OK, describe_failure, run_training
    from workers.sink import StopFlag

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)
    try:
        task = TrainingTask.from_wire(wire)
        files = ControlFiles(task.control_dir)
        (files.directory / PID_FILE).write_text(str(os.getpid()))
        # No parent to signal this process: the control file is read on a short timer instead.
        stop = StopFlag(files, poll_every=STOP_POLL_SECONDS)
        return {"returncode": run_training(task, files=files, stop=stop) or EXIT_OK, "stderr": ""}
    except Exception as exc:
        code, text = describe_failure(exc)
        return {"returncode": code, "stderr": text}


def task_options(config: Any) -> dict[str, Any]:
    """Ray placement options from a run config's `resources` (cpus, gpus, memory_mb); defaults if invalid."""
    try:
        resources = RunConfig.model_validate(dict(config or {})).resources
    except (ValidationError, TypeError, ValueError):
        # The task reports the bad config itself (exit 2 naming the field); place it like any small job.
        return {"num_cpus": 1}
    options: dict[str, Any] = {"num_cpus": resources.cpus, "num_gpus": resources.gpus}
    if resources.memory_mb is not None:
        options["memory"] = resources.memory_mb * 1024 * 1024
    return options


class RayExecution:
    """One job's Ray task, seen through the same interface as a local child process."""

    def __init__(self, ref: ray.ObjectRef[dict[str, Any]], files: ControlFiles) -> None:
        self.ref = ref
        self.files = files
        self._exit: ChildExit | None = None
        self._cancelled = False

    @property
    def pid(self) -> int | None:
        """The pid of the Ray worker process running the task (on its node), once it has started."""
        try:
            return int((self.files.directory / PID_FILE).read_text())
        except (FileNotFoundError, ValueError):
            return None

    def poll(self) -> int | None:
        if self._exit is None:
            ready, _ = ray.wait([self.ref], timeout=0)
            if not ready:
                return None
            self._exit = self._finish()
        return self._exit.returncode

    def _finish(self) -> ChildExit:
        try:
            answer = ray.get(self.ref)
        except ray.exceptions.TaskCancelledError:
            return ChildExit(returncode=-9, result=None, stderr_tail="the Ray task was cancelled")
        except ray.exceptions.RayError as exc:
            # The worker process or its node died (or Ray could not run the task at all).
            reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            return ChildExit(
                returncode=-9, result=None, stderr_tail=f"{type(exc).__name__}: {reason}", lost=True
            )
        return ChildExit(
            returncode=int(answer.get("returncode", 1)),
            result=self.files.read_result(),
            stderr_tail=str(answer.get("stderr") or "")[-4000:],
        )

    def request_stop(self, reason: StopReason) -> None:
        self.files.request_stop(reason)

    def kill(self) -> None:
        if not self._cancelled:
            self._cancelled = True
            with contextlib.suppress(ray.exceptions.RayError, ValueError):
                ray.cancel(self.ref, force=True)

    def last_step(self) -> int | None:
        return self.files.read_progress()

    def collect(self) -> ChildExit:
        if self._exit is None:
            ray.wait([self.ref])
            self._exit = self._finish()
        return self._exit


class RayExecutor:
    """Submits each job as a Ray task with the resources its config asks for."""

    def __init__(
        self,
        *,
        server: str,
        token: str | None,
        address: str | None = None,
        init_options: Mapping[str, Any] | None = None,
    ) -> None:
        self.server = server
        self.token = token
        self.address = address
        self.init_options = dict(init_options or {})
        self._remote = ray.remote(max_retries=0, retry_exceptions=False)(_train_task)

    def connect(self) -> None:
        """Join the Ray cluster at `address` (or start a local instance without one), once per process."""
        if not ray.is_initialized():
            ray.init(address=self.address, **self.init_options)

    def start(self, job: ClaimedJob) -> RayExecution:
        """Submit the job's task with a fresh attempt directory under the job's artifact_dir."""
        directory = new_attempt_directory(job)
        os.chmod(directory, 0o755)
        self.connect()
        threads = job.thread_count
        env_vars = {"PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads}
        if os.environ.get("CANARY_SPOOL_DIR"):
            env_vars["CANARY_SPOOL_DIR"] = os.environ["CANARY_SPOOL_DIR"]
        options = {**task_options(job.config), "runtime_env": {"env_vars": env_vars}}
        task = TrainingTask(job=job, server=self.server, token=self.token, control_dir=directory)
        ref = self._remote.options(**options).remote(task.to_wire())
        log.info("job %s submitted to Ray with %s", job.id, task_options(job.config))
        return RayExecution(ref, ControlFiles(directory))
