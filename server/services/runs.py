"""Runs: the list and detail views, SDK-created runs, and finishing them."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime, timedelta
from typing import Any, Literal

from sqlalchemy import ColumnElement, and_, cast, exists, false, func, literal_column, not_, or_, select
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.orm import Session, defer

from server import queue
from server.errors import InvalidInputError, NotFoundError
from server.job_states import JobStatus
from server.metrics.series import latest_values
from server.models import Alert, Job, Run

SORTS: dict[str, Any] = {
    "created_at": Run.created_at,
    "started_at": Run.started_at,
    "finished_at": Run.finished_at,
    "name": Run.name,
    "status": Run.status,
    "last_step": Run.last_step,
    "id": Run.id,
    "algo": Run.algo,
    "env": Run.env_id,
}
# A status no row stores: a run logged from a script (no lease watches it) still "running" but silent for
# longer than the server's crashed_after_s is shown as crashed, and is running again with its next batch.
CRASHED = "crashed"
RUN_STATUSES = (*(s.value for s in JobStatus), CRASHED)


def _silent(now: datetime, crashed_after: float) -> ColumnElement[bool]:
    """The runs shown as crashed at `now`: running, not a queued job's run, and nothing heard for a while."""
    return and_(
        Run.status == JobStatus.RUNNING.value,
        Run.source != "job",
        func.coalesce(Run.last_seen_at, Run.created_at) < now - timedelta(seconds=crashed_after),
    )


def shown_status(run: Run, *, now: datetime | None, crashed_after: float | None) -> str:
    """The status a person sees: the stored one, or crashed for a script's run gone silent (see _silent)."""
    if now is None or crashed_after is None or run.source == "job":
        return run.status
    seen = run.last_seen_at or run.created_at
    if run.status == JobStatus.RUNNING.value and seen < now - timedelta(seconds=crashed_after):
        return CRASHED
    return run.status


def _status_is(status: str, *, now: datetime | None, crashed_after: float | None) -> ColumnElement[bool]:
    """The filter for one shown status."""
    if now is None or crashed_after is None:
        return false() if status == CRASHED else Run.status == status
    if status == CRASHED:
        return _silent(now, crashed_after)
    if status == JobStatus.RUNNING.value:
        return and_(Run.status == status, not_(_silent(now, crashed_after)))
    return Run.status == status


def get_run(session: Session, run_id: int) -> Run:
    """The run with this id, or NotFoundError."""
    run = session.get(Run, run_id)
    if run is None:
        raise NotFoundError("run", run_id)
    return run


def _has_tag(session: Session, tag: str) -> ColumnElement[bool]:
    if session.get_bind().dialect.name == "postgresql":
        has: ColumnElement[bool] = cast(Run.tags, JSONB).has_key(tag)
        return has
    each = func.json_each(Run.tags).table_valued("value")
    return exists(select(literal_column("1")).select_from(each).where(each.c.value == tag))


def config_subset(config: dict[str, Any], paths: Sequence[str]) -> dict[str, Any]:
    """The part of a config at these dotted paths, nested as stored (sac.batch_size -> {"sac": {...}})."""
    out: dict[str, Any] = {}
    for path in paths:
        _copy_path(config, out, path)
    return out


def _copy_path(source: dict[str, Any], target: dict[str, Any], path: str) -> bool:
    """Copy the field at `path` from source into target; whether there was one (a key may hold dots itself)."""
    if path in source:
        target[path] = source[path]
        return True
    for key, value in source.items():
        if not (isinstance(value, dict) and path.startswith(f"{key}.")):
            continue
        branch = target.get(key)
        fresh = not isinstance(branch, dict)
        if fresh:
            branch = {}
        assert isinstance(branch, dict)
        if _copy_path(value, branch, path[len(key) + 1 :]):
            if fresh:
                target[key] = branch
            return True
    return False


def _config_view(run: Run, paths: Sequence[str] | None) -> dict[str, Any]:
    """The run's config in full (paths None), at these paths, or none of it (then list_runs never loads it)."""
    if paths is None:
        return run.config or {}
    return config_subset(run.config or {}, paths) if paths else {}


def _describe(
    session: Session,
    runs: Sequence[Run],
    *,
    now: datetime | None,
    crashed_after: float | None,
    config_paths: Sequence[str] | None = None,
    latest_keys: Sequence[str] | None = None,
) -> list[dict[str, Any]]:
    ids = [r.id for r in runs]
    counts: dict[int, int] = {}
    jobs: dict[int, int] = {}
    if ids:
        counts = dict(
            session.execute(
                select(Alert.run_id, func.count()).where(Alert.run_id.in_(ids)).group_by(Alert.run_id)
            ).all()
        )
        jobs = dict(
            session.execute(
                select(Job.run_id, func.max(Job.id)).where(Job.run_id.in_(ids)).group_by(Job.run_id)
            ).all()
        )
    latest: dict[int, dict[str, float]] = (
        latest_values(session, ids, None if latest_keys is None else list(latest_keys)) if ids else {}
    )
    out = []
    for run in runs:
        progress = None
        if run.total_timesteps and run.last_step is not None:
            progress = max(0.0, min(1.0, run.last_step / run.total_timesteps))
        out.append(
            {
                **{c.key: getattr(run, c.key) for c in Run.__table__.columns if c.key != "config"},
                "status": shown_status(run, now=now, crashed_after=crashed_after),
                "tags": run.tags or [],
                "config": _config_view(run, config_paths),
                "summary": run.summary or {},
                "progress": progress,
                "alerts_count": counts.get(run.id, 0),
                "latest": latest.get(run.id, {}),
                "job_id": jobs.get(run.id),
            }
        )
    return out


def run_filters(
    session: Session,
    *,
    status: Sequence[str] | None = None,
    group: str | None = None,
    tag: str | None = None,
    q: str | None = None,
    algo: str | None = None,
    env: str | None = None,
    project: str | None = None,
    ids: Sequence[int] | None = None,
    now: datetime | None = None,
    crashed_after: float | None = None,
) -> list[ColumnElement[bool]]:
    """The WHERE terms of the Runs filters, every given one to hold (the Runs list and Compare share them).

    Statuses are matched as shown (see shown_status) with `now` and `crashed_after`, else as stored;
    they are not checked here (list_runs refuses an unknown one).
    """
    where: list[ColumnElement[bool]] = []
    if status:
        where.append(or_(*(_status_is(s, now=now, crashed_after=crashed_after) for s in status)))
    if group is not None:
        where.append(Run.group == group)
    if tag is not None:
        where.append(_has_tag(session, tag))
    if algo is not None:
        where.append(Run.algo == algo)
    if env is not None:
        where.append(Run.env_id == env)
    if project is not None:
        where.append(Run.project == project)
    if ids is not None:
        where.append(Run.id.in_(ids))
    if q:
        # Plain substring search; % and _ typed by the user are matched literally.
        pattern = "%" + q.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_") + "%"
        where.append(
            or_(
                Run.name.ilike(pattern, escape="\\"),
                Run.group.ilike(pattern, escape="\\"),
                Run.project.ilike(pattern, escape="\\"),
                Run.env_id.ilike(pattern, escape="\\"),
                Run.algo.ilike(pattern, escape="\\"),
            )
        )
    return where


def list_runs(
    session: Session,
    *,
    status: list[str] | None = None,
    group: str | None = None,
    tag: str | None = None,
    q: str | None = None,
    algo: str | None = None,
    env: str | None = None,
    project: str | None = None,
    ids: list[int] | None = None,
    sort: str = "-created_at",
    limit: int = 100,
    offset: int = 0,
    now: datetime | None = None,
    crashed_after: float | None = None,
    config_paths: Sequence[str] | None = None,
    latest_keys: Sequence[str] | None = None,
) -> tuple[list[dict[str, Any]], int]:
    """Runs matching every given filter, sorted (a leading '-' is descending), and the total count.

    With `now` and `crashed_after` (seconds) a silent script's run is shown, and filtered, as crashed.
    `config_paths` and `latest_keys`, when given, keep only those config fields and latest values of each run
    (a table of 1,000 runs needs a few columns of each, not every config in full).
    """
    if status:
        unknown = [s for s in status if s not in RUN_STATUSES]
        if unknown:
            raise InvalidInputError(
                f"unknown run status '{unknown[0]}': expected one of {', '.join(RUN_STATUSES)}",
                loc=("query", "status"),
            )
    where = run_filters(
        session,
        status=status,
        group=group,
        tag=tag,
        q=q,
        algo=algo,
        env=env,
        project=project,
        ids=ids,
        now=now,
        crashed_after=crashed_after,
    )
    descending = sort.startswith("-")
    column = SORTS.get(sort.lstrip("-"))
    if column is None:
        raise InvalidInputError(
            f"unknown sort '{sort}': expected one of {', '.join(SORTS)} (prefix '-' for descending)",
            loc=("query", "sort"),
        )
    order = [
        column.desc().nulls_last() if descending else column.asc().nulls_last(),
        Run.id.desc() if descending else Run.id,
    ]
    total = session.scalar(select(func.count()).select_from(Run).where(*where)) or 0
    query = select(Run).where(*where).order_by(*order).limit(limit).offset(offset)
    if config_paths is not None and not config_paths:
        query = query.options(defer(Run.config, raiseload=True))  # no config asked for: none decoded
    runs = session.scalars(query).all()
    described = _describe(
        session,
        runs,
        now=now,
        crashed_after=crashed_after,
        config_paths=config_paths,
        latest_keys=latest_keys,
    )
    return described, total


def run_detail(
    session: Session, *, run_id: int, now: datetime | None = None, crashed_after: float | None = None
) -> dict[str, Any]:
    """One run as the list shows it."""
    return _describe(session, [get_run(session, run_id)], now=now, crashed_after=crashed_after)[0]


def create_run(
    session: Session,
    *,
    project: str,
    name: str | None,
    group: str | None,
    config: dict[str, Any],
    tags: list[str],
    source: Literal["sdk", "import"],
    now: datetime,
) -> Run:
    """A run logged from outside the queue; it is running from the moment it exists."""
    algo = config.get("algo") if isinstance(config.get("algo"), str) else None
    env = config.get("env")
    env_id = env.get("id") if isinstance(env, dict) and isinstance(env.get("id"), str) else None
    if env_id is None and isinstance(config.get("env_id"), str):
        env_id = config["env_id"]
    seed = (
        config.get("seed")
        if isinstance(config.get("seed"), int) and not isinstance(config.get("seed"), bool)
        else None
    )
    total = config.get("total_timesteps")
    run = Run(
        project=project,
        name=name,
        group=group,
        tags=tags,
        config=config,
        algo=algo,
        env_id=env_id,
        seed=seed,
        status=JobStatus.RUNNING.value,
        source=source,
        total_timesteps=total
        if isinstance(total, int) and not isinstance(total, bool) and total > 0
        else None,
        summary={},
        created_at=now,
        started_at=now,
        last_seen_at=now,
    )
    session.add(run)
    session.flush()
    return run


def edit_run(session: Session, *, run_id: int, changes: dict[str, Any]) -> Run:
    """Set a run's name, tags or notes (the keys of `changes`, already validated); nothing else is touched."""
    run = get_run(session, run_id)
    for field in ("name", "tags", "notes"):
        if field in changes:
            setattr(run, field, changes[field])
    session.flush()
    return run


def projects(session: Session) -> list[dict[str, Any]]:
    """Every project that holds a run, with how many, by name."""
    rows = session.execute(
        select(Run.project, func.count()).group_by(Run.project).order_by(Run.project)
    ).all()
    return [{"name": name, "runs": count} for name, count in rows]


def finish_run(
    session: Session,
    *,
    run_id: int,
    status: str,
    summary: dict[str, Any] | None,
    error: str | None,
    now: datetime,
) -> Run:
    """End an SDK run with its status and summary; a queued run's status stays the queue's to set."""
    run = get_run(session, run_id)
    run.last_seen_at = now
    if summary:
        run.summary = {**(run.summary or {}), **summary}
    if run.source == "job":
        # The worker's training child logs through the SDK too; its finish() must not end the job early.
        session.flush()
        return run
    run.status = status
    run.finished_at = now
    if error is not None:
        run.error_tail = queue.error_tail(error)
    session.flush()
    return run
