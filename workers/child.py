"""`python -m workers.child`: train one job and exit; started by the worker's local executor.

The job comes on stdin as one JSON object, its TrainingTask (workers/claimed.py says what it holds).

Exit codes the worker reads:
  0  training returned; `result.json` in the attempt directory says whether it finished or obeyed a stop
  1  training raised: the traceback
  2  the job cannot start (bad config, unknown or uninstalled env, missing checkpoint): one line

On 1 and 2 the child writes that text as `{"outcome": "failed", "error": …}` in `result.json`, and the worker
reports it as the job's error. Stderr gets it too, for the log, but stderr also holds whatever libraries
printed (a first run's font-cache notice, a deprecation warning), so it is only the fallback for a child
that died before it could say why.

The child dies with its worker: PR_SET_PDEATHSIG asks Linux for SIGTERM when the parent goes, and a
watchdog thread that polls the parent pid covers other systems and the race before prctl ran. Either way
the trainer is told to stop ("release"), writes a final checkpoint, and the child exits; if it cannot do that
within the grace period, the watchdog ends the process.
"""

from __future__ import annotations

import json
import logging
import signal
import sys
import traceback
from collections.abc import Callable, Mapping
from dataclasses import asdict
from pathlib import Path
from types import FrameType
from typing import Any

from pydantic import ValidationError

import canary
from canary.client import CanaryClient
from canary.lifetime import set_parent_death_signal, watch_parent
from rl.checkpoint import CheckpointError, confined_checkpoint, load_checkpoint
from rl.config import RunConfig
from rl.demos import DemosError
from rl.envs import EnvSetupError
from rl.init_from import InitFromError
from rl.result import TrainResult
from rl.sink import StopReason
from rl.train import train
from workers.claimed import ClaimedJob, ClaimError, TrainingTask
from workers.control import ControlFiles, write_atomic
from workers.sink import StopFlag, WorkerSink

EXIT_OK = 0
EXIT_TRAINING_ERROR = 1
EXIT_CANNOT_START = 2
ORPHAN_GRACE_SECONDS = 60.0

log = logging.getLogger("canary.worker.child")


class CannotStart(Exception):
    """The job cannot start at all; the message is the one line the user sees."""


def _validation_line(exc: ValidationError) -> str:
    parts = []
    for error in exc.errors():
        loc = ".".join(str(p) for p in error.get("loc", ()))
        parts.append(f"{loc}: {error.get('msg')}" if loc else str(error.get("msg")))
    return "invalid run config: " + "; ".join(parts)


def parse_config(raw: Mapping[str, Any]) -> RunConfig:
    """The job's RunConfig, or CannotStart naming the bad field."""
    try:
        return RunConfig.model_validate(dict(raw))
    except ValidationError as exc:
        raise CannotStart(_validation_line(exc)) from exc


# Exceptions that mean "this job cannot run here" rather than "training broke": one line, exit 2.
START_ERRORS: tuple[type[BaseException], ...] = (
    CannotStart,
    ClaimError,
    CheckpointError,
    EnvSetupError,
    DemosError,
    InitFromError,
)


def read_run_checkpoint(
    client: CanaryClient, job: ClaimedJob, run_id: int, *, source: str, best: bool = False
) -> tuple[dict[str, Any], dict[str, Any]]:
    """A checkpoint of another run from the artifact stores this job may read, and the server's row for it:
    the newest, or with `best` the one the server keeps as the run's best (its eval metric) where it records
    one, else the newest. `source` starts the one-line CannotStart when the run has none left."""
    live = [c for c in client.list_checkpoints(run_id) if not c.get("deleted_at")]
    if not live:
        raise CannotStart(f"{source}: run {run_id} has no checkpoint left")
    newest = max(live, key=lambda c: (int(c["step"]), int(c["id"])))
    marked = [c for c in live if "best" in str(c.get("kept_reason") or "").split(",")]
    row = marked[-1] if best and marked else newest
    return load_checkpoint(confined_checkpoint(row["path"], job.artifact_stores())), row


def run_replay_reader(client: CanaryClient, job: ClaimedJob) -> Callable[[int], dict[str, Any]]:
    """What reads the saved replay of a run that `warm_start.replay_from` names (`run:ID`): its newest
    checkpoint on the server, from the artifact stores this job may read."""

    def read(run_id: int) -> dict[str, Any]:
        source = f"replay_from 'run:{run_id}'"
        state, newest = read_run_checkpoint(client, job, run_id, source=source)
        replay = state.get("replay")
        if not isinstance(replay, dict):
            raise CannotStart(
                f"{source}: its checkpoint {newest['id']} (step {newest['step']}) holds no replay buffer"
            )
        return {**replay, "from_checkpoint": {"id": newest["id"], "step": newest["step"]}}

    return read


def run_weights_reader(client: CanaryClient, job: ClaimedJob) -> Callable[[int], dict[str, Any]]:
    """What reads the checkpoint a run that `warm_start.init_from` names (`run:ID`) starts from: its best
    (where the server records one), else its newest, from the artifact stores this job may read."""

    def read(run_id: int) -> dict[str, Any]:
        state, row = read_run_checkpoint(client, job, run_id, source=f"init_from 'run:{run_id}'", best=True)
        chosen = {"id": row["id"], "step": row["step"], "kept_reason": row.get("kept_reason")}
        return {**state, "from_checkpoint": chosen}

    return read


def _summary(result: TrainResult, sink: WorkerSink) -> dict[str, Any]:
    """A JSON-able summary of the training result for the run's summary column."""
    summary: dict[str, Any] = {}
    for key, value in asdict(result).items():
        if isinstance(value, bool | int | float | str) or value is None:
            summary[key] = value
        elif isinstance(value, Mapping) and all(isinstance(v, int | float) for v in value.values()):
            summary[key] = dict(value)
    for key, value in sink.last_eval.items():
        summary.setdefault(key, value)
    if sink.last_step is not None:
        summary.setdefault("last_step", sink.last_step)
    summary["checkpoints"] = len(sink.checkpoints)
    return summary


def apply_rollback_mitigation(config: RunConfig) -> RunConfig:
    """The config a rolled-back run restarts with: the collapse policy's mitigation folded in."""
    mitigation = config.collapse.mitigation
    updated = config.model_copy(deep=True)
    if mitigation.alpha_floor is not None and updated.sac is not None:
        updated.sac.alpha_floor = max(updated.sac.alpha_floor or 0.0, mitigation.alpha_floor)
    if mitigation.lr_scale is not None:
        if updated.sac is not None:
            updated.sac.policy_lr *= mitigation.lr_scale
            updated.sac.q_lr *= mitigation.lr_scale
            if updated.sac.alpha_lr is not None:
                updated.sac.alpha_lr *= mitigation.lr_scale
        elif updated.ppo is not None:
            updated.ppo.learning_rate *= mitigation.lr_scale
    return updated


def wants_critic_reset(config: RunConfig, checkpoint: Mapping[str, Any], *, rollback: bool) -> bool:
    """True when the config asks to reset the critic and this start is a rollback or changes the reward."""
    if not config.collapse.mitigation.reset_critic:
        return False
    if rollback:
        return True
    try:
        previous = RunConfig.model_validate(checkpoint.get("config") or {})
    except ValueError:
        return True  # the checkpoint's settings cannot be compared: treat the reward as changed
    return previous.reward_signature() != config.reward_signature()


def train_job(task: TrainingTask) -> int:
    """Train the task the local executor wrote on stdin, dying with the worker; returns the exit code."""
    files = ControlFiles(task.control_dir)
    stop = StopFlag(files)

    def on_signal(signum: int, frame: FrameType | None) -> None:
        if signum == signal.SIGUSR1:
            stop.poke()
        else:
            stop.force("release")

    signal.signal(signal.SIGUSR1, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    # Linux sends SIGTERM (handled above as "release") when the worker dies; the watchdog covers the rest.
    if task.parent_pid is not None:
        set_parent_death_signal(signal.SIGTERM)
        watch_parent(task.parent_pid, lambda: stop.force("release"), grace_seconds=ORPHAN_GRACE_SECONDS)
    return run_training(task, files=files, stop=stop)


def run_training(task: TrainingTask, *, files: ControlFiles, stop: StopFlag) -> int:
    """The training entry point every executor shares: train the task's job, write result.json, return 0.

    How the stop flag gets set (signals and a control file, or the control file alone) is the caller's.
    Torch's threads and the device are set by rl.train.train. Failures propagate; `describe_failure` maps them.
    """
    job = task.job
    if not job.artifact_dir:
        raise CannotStart(f"job {job.id} came without an artifact_dir; is the server a Canary server?")
    config = parse_config(job.config)
    if job.rollbacks:
        config = apply_rollback_mitigation(config)

    resume: dict[str, Any] | None = None
    if job.resume is not None:
        resume = load_checkpoint(confined_checkpoint(job.resume.path, job.artifact_stores()))
        if wants_critic_reset(config, resume, rollback=job.rollbacks > 0):
            resume["reset_critic"] = True

    # Attaching to the job's run by id: the run already has its project, so the name given here is unused.
    run = canary.init(project="default", run_id=job.run_id, server=task.server, token=task.token)
    client = CanaryClient(task.server, task.token)
    sink = WorkerSink(
        run=run,
        registry=client,
        run_id=job.run_id,
        checkpoint_dir=job.artifact_dir,
        files=files,
        stop=stop,
    )
    try:
        result = train(
            config,
            sink,
            resume=resume,
            run_replay=run_replay_reader(client, job),
            run_weights=run_weights_reader(client, job),
        )
    finally:
        # Whatever happened, the points logged so far reach the server (or the spool) before we exit; the
        # run's status is the worker's to report, so the run is closed, not finished.
        run.close()
        client.close()
    outcome: StopReason | str = result.stop_reason or sink.obeyed or "finished"
    files.write_result(outcome, step=sink.last_step, summary=_summary(result, sink))
    return EXIT_OK


def write_failure(files: ControlFiles, code: int, text: str) -> None:
    """Record why the job failed in `result.json`, where the worker reads the job's error from."""
    payload = {"outcome": "failed", "exit_code": code, "error": text}
    try:
        write_atomic(files.result, json.dumps(payload))
    except OSError as exc:  # the worker falls back to the end of stderr
        log.warning("cannot write the failure to %s: %s", files.result, exc)


def describe_failure(exc: BaseException) -> tuple[int, str]:
    """The exit code and stderr text for a failed job: one line if it cannot start, else the traceback."""
    if isinstance(exc, START_ERRORS):
        return EXIT_CANNOT_START, f"cannot start: {exc}"
    return EXIT_TRAINING_ERROR, "".join(traceback.format_exception(exc)).rstrip()


def main() -> int:
    """Entry point: read the job, train it, and map failures to the exit codes in the module docstring."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    # One line per HTTP request would bury the traceback the worker reports.
    logging.getLogger("httpx").setLevel(logging.WARNING)
    try:
        task = TrainingTask.from_wire(json.loads(sys.stdin.read()))
        if task.parent_pid is None:
            raise ClaimError("parent_pid: missing")
        Path(task.control_dir).mkdir(parents=True, exist_ok=True)
    except (ValueError, ClaimError) as exc:
        print(
            f"cannot start: expected the job as a JSON object on stdin (this module is started by the worker): {exc}",
            file=sys.stderr,
        )
        return EXIT_CANNOT_START
    try:
        return train_job(task)
    except Exception as exc:
        code, text = describe_failure(exc)
        write_failure(ControlFiles(task.control_dir), code, text)
        print(text, file=sys.stderr)
        return code


if __name__ == "__main__":
    sys.exit(main())
