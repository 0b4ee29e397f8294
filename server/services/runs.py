"""Runs: the list and detail views, SDK-created runs, and finishing them."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from datetime import datetime, timedelta
from typing import Any, Literal

from sqlalchemy import (
    ColumnElement,
    Text,
    and_,
    case,
    cast,
    exists,
    false,
    func,
    literal,
    literal_column,
    not_,
    or_,
    select,
    type_coerce,
)
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.orm import Session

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
    return _shown(
        status=run.status,
        source=run.source,
        seen=run.last_seen_at or run.created_at,
        now=now,
        crashed_after=crashed_after,
    )


def _shown(
    *, status: str, source: str, seen: datetime, now: datetime | None, crashed_after: float | None
) -> str:
    """shown_status from a run's fields, for the list, which reads columns rather than Run objects."""
    if now is None or crashed_after is None or source == "job":
        return status
    if status == JobStatus.RUNNING.value and seen < now - timedelta(seconds=crashed_after):
        return CRASHED
    return status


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


# A config path is looked up in SQL as every way its dotted parts can group into keys ("a.b.c": a/b/c, a.b/c,
# a/b.c, a.b.c), since a key may hold dots itself; past these sizes the list decodes whole configs in Python.
MAX_SQL_PATH_PARTS = 5
MAX_SQL_LOOKUPS = 256


def _key_splits(path: str) -> list[tuple[str, ...]]:
    """Every grouping of the path's dotted parts into consecutive keys, the whole path as one key first."""
    parts = path.split(".")
    splits: list[tuple[str, ...]] = []
    for cuts in range(2 ** (len(parts) - 1)):
        keys, current = [], parts[0]
        for i, part in enumerate(parts[1:]):
            if cuts >> i & 1:
                keys.append(current)
                current = part
            else:
                current = f"{current}.{part}"
        splits.append((*keys, current))
    return splits


def _sql_pathable(paths: Sequence[str]) -> bool:
    """Whether these paths can be looked up in SQL: few parts, none empty, and no quote or backslash (SQLite's
    JSON path syntax cannot escape them) nor control character or lone surrogate (no database text holds them)."""
    parts = [p.split(".") for p in dict.fromkeys(paths)]
    return (
        all(len(ps) <= MAX_SQL_PATH_PARTS and all(ps) for ps in parts)
        and all(p.isprintable() and '"' not in p and "\\" not in p for p in paths)
        and sum(2 ** (len(ps) - 1) for ps in parts) <= MAX_SQL_LOOKUPS
    )


def _json_at(session: Session, keys: tuple[str, ...]) -> ColumnElement[Any]:
    """The JSON text of the config value at these nested keys, NULL where there is none (JSON null is
    'null'). Only objects are walked into, as config_subset does: a key never indexes an array."""
    stored = Run.__table__.c.config
    if session.get_bind().dialect.name == "postgresql":
        objects = [func.json_typeof(stored) == "object"] + [
            func.json_typeof(func.json_extract_path(stored, *keys[:i])) == "object"
            for i in range(1, len(keys))
        ]
        return case((and_(*objects), cast(func.json_extract_path(stored, *keys), Text)))
    config = type_coerce(stored, Text)  # the stored text, which the JSON type would decode
    # SQLite: a stored config may hold bare NaN/Infinity (Python's json writes them), which its JSON functions
    # refuse with an error; such a row reads NULL here, and _list_configs reads it in Python.
    label = "$" + "".join(f'."{key}"' for key in keys)
    at: ColumnElement[str] = config.op("->", return_type=Text)(literal(label, Text))
    return case((func.json_valid(config) == 1, at))


def _config_columns(
    session: Session, paths: Sequence[str]
) -> tuple[list[ColumnElement[Any]], list[tuple[str, tuple[str, ...]]]]:
    """The SQL columns that read the config at these paths, each with its (path, keys); on SQLite the last
    column says whether the stored config is JSON its functions read (see _json_at)."""
    columns: list[ColumnElement[Any]] = []
    found: list[tuple[str, tuple[str, ...]]] = []
    for path in dict.fromkeys(paths):
        for keys in _key_splits(path):
            columns.append(_json_at(session, keys))
            found.append((path, keys))
    if session.get_bind().dialect.name != "postgresql":
        columns.append(func.json_valid(type_coerce(Run.__table__.c.config, Text)))
    return columns, found


def _subset_from_columns(
    values: Sequence[str | None], found: Sequence[tuple[str, tuple[str, ...]]]
) -> dict[str, Any] | None:
    """config_subset built from the columns _config_columns read, or None where SQL cannot tell: a path
    found under two groupings of its keys (config_subset picks by the config's key order)."""
    out: dict[str, Any] = {}
    seen: set[str] = set()
    for (path, keys), text in zip(found, values, strict=True):
        if text is None:
            continue
        if path in seen:
            return None
        seen.add(path)
        branch = out
        for key in keys[:-1]:
            branch = branch.setdefault(key, {})
        branch[keys[-1]] = json.loads(text)
    return out


def _list_configs(
    session: Session, rows: Sequence[Any], found: Sequence[tuple[str, tuple[str, ...]]], paths: Sequence[str]
) -> dict[int, dict[str, Any]]:
    """Each listed run's config at these paths, from the columns SQL read (see _config_columns); the rare
    run SQL cannot answer for is read in full and cut in Python, to the same result."""
    start, end = len(_FIELDS), len(_FIELDS) + len(found)
    sqlite = session.get_bind().dialect.name != "postgresql"
    out: dict[int, dict[str, Any]] = {}
    unsure: list[int] = []
    for row in rows:
        readable = not sqlite or row[end] == 1
        subset = _subset_from_columns(row[start:end], found) if readable else None
        if subset is None:
            unsure.append(row.id)
        else:
            out[row.id] = subset
    if unsure:
        for run_id, config in session.execute(select(Run.id, Run.config).where(Run.id.in_(unsure))):
            out[run_id] = config_subset(config or {}, paths)
    return out


def _describe(
    session: Session,
    runs: Sequence[Mapping[Any, Any]],
    *,
    configs: Mapping[int, dict[str, Any]],
    now: datetime | None,
    crashed_after: float | None,
    latest_keys: Sequence[str] | None = None,
) -> list[dict[str, Any]]:
    """The API's view of these runs (their columns, config as given) with status, progress, alert counts,
    the last job and the latest metric values, read in one query each for all of them."""
    ids = [r["id"] for r in runs]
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
        total, step = run["total_timesteps"], run["last_step"]
        if total and step is not None:
            progress = max(0.0, min(1.0, step / total))
        run_id = run["id"]
        out.append(
            {
                **{key: run[key] for key in _FIELDS},
                "status": _shown(
                    status=run["status"],
                    source=run["source"],
                    seen=run["last_seen_at"] or run["created_at"],
                    now=now,
                    crashed_after=crashed_after,
                ),
                "tags": run["tags"] or [],
                "config": configs.get(run_id, {}),
                "summary": run["summary"] or {},
                "progress": progress,
                "alerts_count": counts.get(run_id, 0),
                "latest": latest.get(run_id, {}),
                "job_id": jobs.get(run_id),
            }
        )
    return out


# The run's own columns the API shows as they are stored (config is cut to the paths asked for).
_FIELDS = [c.key for c in Run.__table__.columns if c.key != "config"]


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
    # NULLS LAST only where a NULL can be: spelled on a NOT NULL column (created_at, the default) it stops
    # both backends from reading a page straight off the (created_at, id) index, and every run is sorted.
    ordered = column.desc() if descending else column.asc()
    order = [
        ordered.nulls_last() if column.nullable else ordered,
        Run.id.desc() if descending else Run.id,
    ]
    total = session.scalar(select(func.count()).select_from(Run).where(*where)) or 0
    # Columns, not Run objects, and of the config only the paths asked for, read by SQL's JSON functions:
    # decoding 1,000 whole configs in Python to keep three fields of each was most of the list's time.
    columns: list[ColumnElement[Any]] = [Run.__table__.c[key] for key in _FIELDS]
    found: list[tuple[str, tuple[str, ...]]] = []
    whole = config_paths is None or not _sql_pathable(config_paths)
    if whole:
        columns.append(Run.__table__.c.config)
    elif config_paths:
        extra, found = _config_columns(session, config_paths)
        columns.extend(extra)
    query = select(*columns).where(*where).order_by(*order).limit(limit).offset(offset)
    rows = session.execute(query).all()
    if whole:
        configs = {row.id: _cut(row.config, config_paths) for row in rows}
    elif config_paths:
        configs = _list_configs(session, rows, found, config_paths)
    else:
        configs = {}
    described = _describe(
        session,
        [row._mapping for row in rows],
        configs=configs,
        now=now,
        crashed_after=crashed_after,
        latest_keys=latest_keys,
    )
    return described, total


def _cut(config: dict[str, Any] | None, paths: Sequence[str] | None) -> dict[str, Any]:
    """A config in full (paths None) or at these paths."""
    return config or {} if paths is None else config_subset(config or {}, paths)


def run_detail(
    session: Session, *, run_id: int, now: datetime | None = None, crashed_after: float | None = None
) -> dict[str, Any]:
    """One run as the list shows it, with its config in full."""
    run = get_run(session, run_id)
    fields = {key: getattr(run, key) for key in _FIELDS}
    return _describe(
        session, [fields], configs={run.id: run.config or {}}, now=now, crashed_after=crashed_after
    )[0]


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
