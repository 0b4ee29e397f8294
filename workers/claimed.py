"""The job a worker claimed, typed once, and the one way it reaches the training child.

`ClaimedJob.from_claim` builds it from the server's answer to `POST /api/workers/claim` (the fields of
`server.schemas.ClaimedJob`); the worker loop, the executors and the child all read that one object and
never the raw answer. What changes on the way is made explicit with copies: `under_artifact_root` (a
directory every worker mounts) and `rolled_back_to` (a rollback restarts the job from a checkpoint).

A training child gets a `TrainingTask`: the job, the server to log to and the attempt's control directory.
It is serialized one way, `TrainingTask.to_wire()`, a JSON object

    {"job": {"id", "run_id", "attempt", "config", "artifact_dir", "resume", ...},
     "server": URL, "token": T, "control_dir": DIR, "parent_pid": PID or null}

written on the child's stdin by the local executor (so `ps` never shows the token) and passed as the task's
argument by the Ray executor; `TrainingTask.from_wire` reads it back. The run config stays the dict the
server sent: the child validates it, so that a bad config fails the job with one line naming the field.
"""

from __future__ import annotations

from collections.abc import Mapping
from datetime import datetime
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError

from canary.errors import CanaryError


class ClaimError(CanaryError):
    """A claim answer or a training task that is not what a worker expects; the message names the field."""


def _one_line(what: str, exc: ValidationError) -> str:
    parts = []
    for error in exc.errors():
        loc = ".".join(str(p) for p in error.get("loc", ()))
        parts.append(f"{loc}: {error.get('msg')}" if loc else str(error.get("msg")))
    return f"{what}: " + "; ".join(parts)


class _Frozen(BaseModel):
    # Fields a newer server adds are ignored rather than refused, so an older worker keeps claiming.
    model_config = ConfigDict(frozen=True, extra="ignore")


class Resume(_Frozen):
    """The checkpoint a job starts from: where the claim (or a rollback) says to resume."""

    checkpoint_id: int | None = None
    path: str
    step: int


class ClaimedJob(_Frozen):
    """One claimed job, as the worker, its executor and the training child all see it."""

    id: int
    run_id: int
    attempt: int = 0
    config: dict[str, Any]
    """The run config as submitted; the child validates it (rl.config.RunConfig)."""
    artifact_dir: str | None = None
    """Where the job's checkpoints and attempt directories go (the server's, or under the worker's root)."""
    server_artifact_dir: str | None = None
    """The server's artifact_dir when the worker writes under its own root: a resume may still name it."""
    resume: Resume | None = None
    lease_expires_at: datetime | None = None
    heartbeat_seconds: float | None = None
    rollbacks: int = 0
    """How many times this claim was rolled back; the child applies the collapse mitigation when non-zero."""

    @classmethod
    def from_claim(cls, answer: Mapping[str, Any]) -> ClaimedJob:
        """The job in the server's claim answer; ClaimError names the field that is missing or wrong."""
        try:
            return cls.model_validate(dict(answer))
        except ValidationError as exc:
            raise ClaimError(
                _one_line("the server's claim answer is not a job this worker can run", exc)
            ) from exc

    def under_artifact_root(self, root: str | Path | None) -> ClaimedJob:
        """This job with its artifact_dir under `root` (a directory every worker mounts) instead of the server's.

        Checkpoints are registered with the absolute paths the child writes, so any worker that mounts `root`
        at the same path resumes from them; without `root` the server's artifact_dir is used as given.
        """
        if root is None:
            return self
        local = str(Path(root).expanduser().resolve() / "runs" / str(self.run_id))
        # The server's directory stays known: a resume may still name a checkpoint written there.
        return self.model_copy(update={"artifact_dir": local, "server_artifact_dir": self.artifact_dir})

    def rolled_back_to(self, target: Resume | None, *, rollbacks: int) -> ClaimedJob:
        """This job restarted from `target` (None: from the start), the `rollbacks`-th time in this claim."""
        return self.model_copy(update={"resume": target, "rollbacks": rollbacks})

    def artifact_stores(self) -> list[Path]:
        """The artifact stores this job may resume from: the root above its artifact_dir (`<root>/runs/<id>`),
        and the server's when the worker writes under its own root."""
        dirs = [self.artifact_dir, self.server_artifact_dir]
        return [Path(d).parent.parent for d in dirs if d]

    @property
    def thread_count(self) -> str:
        """The config's torch_threads as given (1 if absent), for the BLAS variables set before the child starts."""
        return str(self.config.get("torch_threads", 1))


class TrainingTask(_Frozen):
    """What a training child is handed: the job, the server it logs to, and its attempt's control directory."""

    job: ClaimedJob
    server: str
    token: str | None = None
    control_dir: str
    parent_pid: int | None = None
    """The worker's pid, which the local child watches so that it dies with the worker; None on Ray."""

    def to_wire(self) -> dict[str, Any]:
        """The task as the JSON object of the module docstring."""
        return self.model_dump(mode="json")

    @classmethod
    def from_wire(cls, data: Any) -> TrainingTask:
        """The task a child was handed (the JSON object `to_wire` made); ClaimError names what is wrong."""
        if not isinstance(data, Mapping):
            raise ClaimError(f"a training task is a JSON object, got {type(data).__name__}")
        try:
            return cls.model_validate(dict(data))
        except ValidationError as exc:
            raise ClaimError(_one_line("not a training task", exc)) from exc
