"""`python -m workers.child`: train one job (read as JSON on stdin) and exit; started by the worker.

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
from collections.abc import Mapping
from dataclasses import asdict, is_dataclass
from pathlib import Path
from types import FrameType
from typing import Any

import torch
from pydantic import ValidationError

import canary
from canary.client import CanaryClient
from rl.checkpoint import CheckpointError, confined_checkpoint, load_checkpoint
from rl.config import RunConfig
from rl.envs import EnvSetupError
from rl.sink import StopReason
from rl.train import train
from workers.control import ControlFiles, write_atomic
from workers.lifetime import set_parent_death_signal, watch_parent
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


def parse_config(raw: Any) -> RunConfig:
    """The job's RunConfig, or CannotStart naming the bad field."""
    if not isinstance(raw, Mapping):
        raise CannotStart(f"the job has no run config (got {type(raw).__name__})")
    try:
        return RunConfig.model_validate(dict(raw))
    except ValidationError as exc:
        raise CannotStart(_validation_line(exc)) from exc


# Exceptions that mean "this job cannot run here" rather than "training broke": one line, exit 2.
START_ERRORS: tuple[type[BaseException], ...] = (CannotStart, CheckpointError, EnvSetupError)


def _summary(result: Any, sink: WorkerSink) -> dict[str, Any]:
    """A JSON-able summary of the training result for the run's summary column."""
    summary: dict[str, Any] = {}
    if is_dataclass(result) and not isinstance(result, type):
        raw = asdict(result)
    elif isinstance(result, Mapping):
        raw = dict(result)
    else:
        raw = {}
    for key, value in raw.items():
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


def train_job(payload: Mapping[str, Any]) -> int:
    """Train the job described by `payload` (what the local executor writes on stdin); returns the exit code."""
    files = ControlFiles(payload["control_dir"])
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
    set_parent_death_signal(signal.SIGTERM)
    watch_parent(
        int(payload["parent_pid"]), lambda: stop.force("release"), grace_seconds=ORPHAN_GRACE_SECONDS
    )
    return run_training(payload, files=files, stop=stop)


def run_training(payload: Mapping[str, Any], *, files: ControlFiles, stop: StopFlag) -> int:
    """The training entry point every executor shares: train the payload's job, write result.json, return 0.

    `payload` is `{job, server, token, control_dir}`; how the stop flag gets set (signals and a control
    file, or the control file alone) is the caller's. Failures propagate; `describe_failure` maps them.
    """
    job = payload["job"]
    config = parse_config(job.get("config"))
    if job.get("rollback"):
        config = apply_rollback_mitigation(config)

    torch.set_num_threads(config.torch_threads)
    resume: dict[str, Any] | None = None
    if job.get("resume"):
        resume = load_checkpoint(confined_checkpoint(job["resume"]["path"], artifact_stores(job)))
        if wants_critic_reset(config, resume, rollback=bool(job.get("rollback"))):
            resume["reset_critic"] = True

    server, token = payload["server"], payload.get("token")
    run_id = int(job["run_id"])
    run = canary.init(project=str(job.get("project") or "default"), run_id=run_id, server=server, token=token)
    client = CanaryClient(server, token)
    sink = WorkerSink(
        run=run,
        registry=client,
        run_id=run_id,
        checkpoint_dir=job["artifact_dir"],
        files=files,
        stop=stop,
    )
    try:
        result = train(config, sink, resume=resume)
    finally:
        # Whatever happened, the points logged so far reach the server (or the spool) before we exit; the
        # run's status is the worker's to report, so the run is closed, not finished.
        run.close()
        client.close()
    outcome: StopReason | str = result.stop_reason or sink.obeyed or "finished"
    files.write_result(outcome, step=sink.last_step, summary=_summary(result, sink))
    return EXIT_OK


def artifact_stores(job: Mapping[str, Any]) -> list[Path]:
    """The artifact stores a job may resume from: the root above its artifact_dir (`<root>/runs/<id>`), and
    the server's when the worker writes under its own root."""
    dirs = [job.get("artifact_dir"), job.get("server_artifact_dir")]
    return [Path(d).parent.parent for d in dirs if d]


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
        payload = json.loads(sys.stdin.read())
        if (
            not isinstance(payload, dict)
            or not {"job", "server", "parent_pid", "control_dir"} <= payload.keys()
        ):
            raise CannotStart(
                "expected the job as a JSON object on stdin (this module is started by the worker)"
            )
        Path(payload["control_dir"]).mkdir(parents=True, exist_ok=True)
    except (ValueError, CannotStart) as exc:
        print(f"cannot start: {exc}", file=sys.stderr)
        return EXIT_CANNOT_START
    try:
        return train_job(payload)
    except Exception as exc:
        code, text = describe_failure(exc)
        write_failure(ControlFiles(payload["control_dir"]), code, text)
        print(text, file=sys.stderr)
        return code


if __name__ == "__main__":
    sys.exit(main())
