"""Job submission and queue views: what POST/GET /api/jobs do, over server.queue."""

from __future__ import annotations

import importlib.util
from collections.abc import Sequence
from datetime import datetime
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from sqlalchemy import ColumnElement, func, select
from sqlalchemy.orm import Session

from rl.config import RunConfig
from rl.env_catalog import is_maniskill, maniskill_data_dir, missing_maniskill_assets, validate_env_id
from server import queue
from server.errors import InvalidInputError
from server.job_states import JobStatus
from server.models import Job, JobEvent, Run
from server.resume import resolve_resume_from
from server.services.warm_start import check_warm_start
from server.webhooks import WebhookURLError, check_webhook_url

REWARD_FIELDS = {"env": "env.id", "reward_scale": "env.reward_scale", "reward_kwargs": "env.reward_kwargs"}
ENV_ID_LOC = ("body", "config", "env", "id")
# Gymnasium imports the module a 'module:Env-v0' id names, on the worker; only these (and the settings') may be.
TRUSTED_ENV_MODULES = ("gymnasium", "mani_skill")
NAME_MAX = 200  # runs.name


def env_plugin_modules() -> list[str]:
    """The top-level packages of the Gymnasium plug-ins installed as entry points (group `gymnasium.envs`)."""
    return sorted({ep.module.split(".")[0] for ep in entry_points(group="gymnasium.envs")})


def env_id_module(env_id: str) -> str | None:
    """The module a 'module:Env-v0' id makes Gymnasium import; None for a plain registered id."""
    if ":" not in env_id:
        return None
    import gymnasium

    if env_id in gymnasium.envs.registry:
        return None
    return env_id.split(":", 1)[0]


def check_env_module(env_id: str, *, allowed: Sequence[str] = ()) -> None:
    """Refuse an env id that would import a module outside Gymnasium, ManiSkill, the plug-ins and `allowed`."""
    module = env_id_module(env_id)
    if module is None:
        return
    trusted = [*TRUSTED_ENV_MODULES, *env_plugin_modules(), *allowed]
    if any(module == name or module.startswith(name + ".") for name in trusted):
        return
    raise InvalidInputError(
        f"env id '{env_id}' would make the worker import module '{module}', which this server does not allow: "
        f"a 'module:Env-v0' id may name {', '.join(trusted)} (or their submodules); the server's env_modules "
        "setting (CANARY_ENV_MODULES) allows more",
        loc=ENV_ID_LOC,
    )


def maniskill_dir_to_check(*, check: bool, configured: Path | None) -> Path | None:
    """The ManiSkill data dir submissions are checked against, or None where the server cannot know."""
    if not check:
        return None
    if configured is not None:
        return configured
    # With ManiSkill installed beside the server, this machine is where the workers run (`canary up`).
    return maniskill_data_dir() if importlib.util.find_spec("mani_skill") is not None else None


def check_env_assets(config: RunConfig, *, data_dir: Path | None) -> None:
    """Refuse a ManiSkill task whose downloadable assets are missing from `data_dir` (None: not checked)."""
    if data_dir is None or config.env.backend == "gymnasium" or not is_maniskill(config.env.id):
        return
    missing = missing_maniskill_assets(config.env.id, data_dir)
    if missing:
        commands = "; ".join(f"python -m mani_skill.utils.download_asset {a}" for a in missing)
        raise InvalidInputError(
            f"ManiSkill task '{config.env.id}' needs asset(s) {', '.join(repr(a) for a in missing)}, not "
            f"installed in {data_dir}; download with: {commands}",
            loc=ENV_ID_LOC,
        )


def check_env(
    config: RunConfig, *, allowed_modules: Sequence[str] = (), maniskill_dir: Path | None = None
) -> None:
    """Refuse (naming env.id) an unknown env id, one importing an untrusted module, or missing ManiSkill assets."""
    check_env_module(config.env.id, allowed=allowed_modules)
    try:
        validate_env_id(config.env.id, config.env.backend)
    except ValueError as exc:
        raise InvalidInputError(str(exc), loc=ENV_ID_LOC) from exc
    check_env_assets(config, data_dir=maniskill_dir)


def check_webhooks(config: RunConfig, *, allow_private: bool) -> None:
    """Refuse, naming the entry, a `collapse.webhooks` URL the address policy forbids (server/webhooks.py)."""
    for index, url in enumerate(config.collapse.webhooks):
        try:
            # A name that does not resolve now is let through: every post checks the address again.
            check_webhook_url(url, allow_private=allow_private, must_resolve=False)
        except WebhookURLError as exc:
            raise InvalidInputError(str(exc), loc=("body", "config", "collapse", "webhooks", index)) from exc


def reward_change(session: Session, *, config: RunConfig) -> dict[str, Any] | None:
    """How the reward settings of `config` differ from those of the checkpoint its resume_from names.

    None when the config does not resume or nothing changed; otherwise `{code, message, changed, …}` with
    `changed` mapping each config path to `{"checkpoint": old, "config": new}`. 422 when resume_from names
    nothing the server knows of a run id or a `checkpoint:<id>`.
    """
    spec = config.resume_from
    if not spec:
        return None
    ckpt, source = resolve_resume_from(session, spec)
    loc = ("body", "config", "resume_from")
    if source is None:
        if spec.strip().isdigit() or spec.strip().startswith(("checkpoint:", "ckpt:")):
            raise InvalidInputError(f"resume_from '{spec}': no such run or checkpoint", loc=loc)
        return {
            "code": "resume_unverified",
            "message": f"resume_from '{spec}' is not a checkpoint this server registered; "
            "its reward settings could not be compared",
            "changed": {},
        }
    try:
        old = RunConfig.model_validate(source.config).reward_signature()
    except ValueError:
        return {
            "code": "resume_unverified",
            "message": f"resume_from '{spec}': run {source.id} has no run config to compare reward settings with",
            "changed": {},
        }
    new = config.reward_signature()
    changed = {
        REWARD_FIELDS.get(k, k): {"checkpoint": old.get(k), "config": new.get(k)}
        for k in sorted(set(old) | set(new))
        if old.get(k) != new.get(k)
    }
    if not changed:
        return None
    what = ", ".join(f"{path}: {v['checkpoint']!r} -> {v['config']!r}" for path, v in changed.items())
    reset = config.collapse.mitigation.reset_critic
    advice = (
        "collapse.mitigation.reset_critic is set: the critic is to be reset on resume"
        if reset
        else "the critic is calibrated to the old reward; set collapse.mitigation.reset_critic to reset it, "
        "or expect an episode-length or return crash soon after the resume"
    )
    return {
        "code": "reward_change",
        "message": f"reward change on resume from {spec} (run {source.id}): {what}; {advice}",
        "changed": changed,
        "source_run_id": source.id,
        "checkpoint_id": ckpt.id if ckpt is not None else None,
        "reset_critic": reset,
    }


def default_run_name(config: RunConfig) -> str:
    """The name a submitted run gets when its config names none: `sac-Pendulum-v1-s1` (algo, env id, seed)."""
    return f"{config.algo}-{config.env.id}-s{config.seed}"[:NAME_MAX]


def submit(
    session: Session,
    *,
    config: RunConfig,
    seeds: list[int] | None,
    priority: int,
    group: str | None,
    max_attempts: int,
    now: datetime,
    warnings: list[dict[str, Any]] | None = None,
    allow_private_webhooks: bool = False,
    allowed_env_modules: Sequence[str] = (),
    maniskill_dir: Path | None = None,
) -> list[Job]:
    """Create one run and one queued job per seed (the caller's transaction makes it all or nothing).

    A run the config names nothing gets default_run_name; its total_timesteps is what the trainer will
    really run (RunConfig.steps_to_run: whole rollouts), so its progress ends at 100%, not past it.
    A reward change on resume is appended to `warnings` (when given) and recorded as a job event.
    `allowed_env_modules` and `maniskill_dir` are the server's env checks (see `check_env`).
    """
    check_env(config, allowed_modules=allowed_env_modules, maniskill_dir=maniskill_dir)
    check_webhooks(config, allow_private=allow_private_webhooks)
    check_warm_start(session, config=config)
    change = reward_change(session, config=config)
    if warnings is not None:
        warnings.extend([change] if change is not None else [])
        warnings.extend(config.config_warnings())
    jobs: list[Job] = []
    for seed in seeds if seeds is not None else [config.seed]:
        seeded = config.with_seed(seed)
        if group is not None:
            seeded = seeded.model_copy(update={"group": group})
        run = Run(
            project="default",
            name=seeded.name or default_run_name(seeded),
            group=seeded.group,
            tags=list(seeded.tags),
            config=seeded.model_dump(mode="json"),
            algo=seeded.algo,
            env_id=seeded.env.id,
            seed=seed,
            status=JobStatus.QUEUED.value,
            source="job",
            total_timesteps=seeded.steps_to_run(),
            summary={},
            created_at=now,
        )
        session.add(run)
        session.flush()
        job = Job(
            run_id=run.id,
            status=JobStatus.QUEUED.value,
            priority=priority,
            max_attempts=max_attempts,
            created_at=now,
        )
        session.add(job)
        session.flush()
        session.add(
            JobEvent(
                job_id=job.id,
                from_status=None,
                to_status=JobStatus.QUEUED.value,
                reason="submitted",
                at=now,
                detail={"seed": seed, "priority": priority},
            )
        )
        if change is not None:
            queue.record_event(session, job, reason=change["code"].replace("_", " "), now=now, detail=change)
        jobs.append(job)
    session.flush()
    return jobs


def job_refs(session: Session, jobs: Sequence[Job]) -> list[dict[str, Any]]:
    """What a submission answers per job: its id, run, status, seed and the run's name."""
    refs = []
    for job in jobs:
        run = session.get(Run, job.run_id)  # just created in this session: no query
        assert run is not None
        refs.append(
            {"id": job.id, "run_id": job.run_id, "status": job.status, "seed": run.seed, "run_name": run.name}
        )
    return refs


def stop(session: Session, *, job_id: int, now: datetime) -> Job:
    """Ask a running job to stop cleanly: its trainer writes a final checkpoint and the job ends stopped."""
    return queue.request_action(session, job_id=job_id, action="stop", now=now, reason="stop asked by user")


def attempt_number(job: Job) -> int:
    """The attempt a job is on (queued: will be on next; ended: ended on), from 1 as the worker logs it.

    `attempts` counts lost leases, not tries: the stored 0 of a job on its first try is attempt 1.

    Each lost lease adds one to `attempts` and the next claim is attempt attempts + 1; a job failed for
    losing its lease max_attempts times ended on attempt max_attempts.
    """
    return max(1, min(job.attempts + 1, job.max_attempts))


def _with_run(job: Job, run: Run) -> dict[str, Any]:
    return {
        **{c.key: getattr(job, c.key) for c in Job.__table__.columns},
        "attempt": attempt_number(job),
        "run_name": run.name,
        "algo": run.algo,
        "env_id": run.env_id,
        "seed": run.seed,
        "group": run.group,
        "last_step": run.last_step,
        "total_timesteps": run.total_timesteps,
    }


def list_jobs(
    session: Session,
    *,
    status: list[str] | None = None,
    run_id: int | None = None,
    worker_id: str | None = None,
    limit: int = 100,
    offset: int = 0,
) -> tuple[list[dict[str, Any]], int]:
    """Jobs (newest first) matching the filters, each with its run's headline fields, and the total count."""
    where: list[ColumnElement[bool]] = []
    if status:
        unknown = [s for s in status if s not in JobStatus.__members__.values()]
        if unknown:
            raise InvalidInputError(
                f"unknown job status '{unknown[0]}': expected one of {', '.join(s.value for s in JobStatus)}",
                loc=("query", "status"),
            )
        where.append(Job.status.in_(status))
    if run_id is not None:
        where.append(Job.run_id == run_id)
    if worker_id is not None:
        where.append(Job.worker_id == worker_id)
    total = session.scalar(select(func.count()).select_from(Job).where(*where)) or 0
    rows = session.execute(
        select(Job, Run)
        .join(Run, Run.id == Job.run_id)
        .where(*where)
        .order_by(Job.id.desc())
        .limit(limit)
        .offset(offset)
    ).all()
    return [_with_run(job, run) for job, run in rows], total


def job_detail(session: Session, *, job_id: int) -> dict[str, Any]:
    """One job with its events, its config and its run's error tail."""
    job = queue.get_job(session, job_id)
    run = session.get(Run, job.run_id)
    assert run is not None
    events = session.scalars(select(JobEvent).where(JobEvent.job_id == job.id).order_by(JobEvent.id)).all()
    return {**_with_run(job, run), "events": events, "error_tail": run.error_tail, "config": run.config}
