"""Sweeps as the API serves them: submit (checked whole, then its first points queued), list, detail, cancel.

The search itself is the driver's (`server.sweeps.driver`); this module turns a request into a sweep row and
a sweep into the answer a page draws from (points, trials, per-point metric with its interval, best point,
importance).
"""

from __future__ import annotations

import math
import uuid
from collections import Counter
from collections.abc import Sequence
from datetime import datetime
from pathlib import Path
from typing import Any
from urllib.parse import urlencode

import yaml
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from rl.sweep_spec import SweepSpec, parse_sweep_spec
from rl.yaml_load import YAMLBudgetError, load_yaml, syntax_error_text
from server.errors import ConflictError, InvalidInputError, NotFoundError, ServiceError
from server.job_states import JobStatus
from server.models import Job, Run
from server.services import configs as configs_service
from server.services import jobs as jobs_service
from server.settings import Settings
from server.sweeps import scoring
from server.sweeps.driver import (
    ENDED_STATUSES,
    PAUSED,
    SweepDriver,
    is_dropped,
    is_paused,
    seats_of,
    sweep_tag,
)
from server.sweeps.tables import POINT_STATES, Sweep, SweepPoint, SweepTrial

CONFIGS_PREFIX = "configs/"
TRIAL_OUTCOMES = (
    "queued",
    "running",
    "stopping",
    "paused",
    "succeeded",
    "stopped",
    "pruned",
    "failed",
    "cancelled",
)


def read_spec_text(raw: bytes) -> Any:
    """A spec sent as YAML (or JSON) text, as data; 422 naming the body when it is not readable."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InvalidInputError(
            f"the spec is not UTF-8 text ({exc.reason} at byte {exc.start})", loc=("body",)
        ) from exc
    try:
        return load_yaml(text)
    except YAMLBudgetError as exc:
        raise InvalidInputError(f"too much YAML for a sweep spec: {exc}", loc=("body",)) from exc
    except yaml.YAMLError as exc:
        raise InvalidInputError(syntax_error_text(exc), loc=("body",)) from exc


def base_reader(directory: Path) -> Any:
    """Reads a `base` named as a file of the server's configs/ folder (`configs/pendulum_sac.yaml`)."""

    def read(name: str) -> dict[str, Any]:
        file_name = name[len(CONFIGS_PREFIX) :] if name.startswith(CONFIGS_PREFIX) else name
        try:
            found = configs_service.read_config(directory=directory, name=file_name)
        except NotFoundError:
            raise ValueError(
                f"'{name}' is not a config file of this server's configs/ folder; send the run config inline "
                "(`canary sweep` does so for a file next to the spec)"
            ) from None
        except ServiceError as exc:
            raise ValueError(str(exc)) from None
        config: dict[str, Any] = found["config"]
        return config

    return read


def _server_checks(spec: SweepSpec, settings: Settings) -> None:
    """What the server refuses of a run config besides its shape (env ids, webhook addresses), per value."""
    maniskill_dir = jobs_service.maniskill_dir_to_check(
        check=settings.maniskill_asset_check, configured=settings.maniskill_asset_dir
    )

    def check(config: Any, loc: tuple[str | int, ...]) -> None:
        try:
            jobs_service.check_env(config, allowed_modules=settings.env_modules, maniskill_dir=maniskill_dir)
            jobs_service.check_webhooks(config, allow_private=settings.webhook_allow_private)
        except InvalidInputError as exc:
            raise InvalidInputError(str(exc), loc=loc) from exc

    check(spec.base, ("body", "base"))
    for path, parameter in spec.parameters.items():
        if not path.startswith(("env.", "collapse.webhooks")):
            continue
        for where, value in parameter.probe_values():
            check(spec.point_config({path: value}), ("body", "parameters", path, *where))


def create_sweep(
    session: Session, *, driver: SweepDriver, body: Any, settings: Settings, now: datetime, configs_dir: Path
) -> Sweep:
    """Check a spec whole (ValidationError or InvalidInputError naming each problem), store it, queue its first points."""
    if not isinstance(body, dict):
        raise InvalidInputError(
            f"a sweep spec is a mapping (base, parameters, metric, …), not {type(body).__name__}",
            loc=("body",),
        )
    base_source = body["base"] if isinstance(body.get("base"), str) else None
    spec = parse_sweep_spec(body, read_base=base_reader(configs_dir))
    _server_checks(spec, settings)
    sweep = Sweep(
        name=spec.name,
        state="running",
        spec=spec.model_dump(mode="json", exclude_unset=True),
        base_source=str(base_source)[:300] if base_source is not None else None,
        study_name=f"canary-sweep-{uuid.uuid4().hex}",
        planned_points=spec.planned_points(),
        created_at=now,
    )
    session.add(sweep)
    session.flush()
    driver.create_study(sweep, spec)
    driver.advance(session, sweep_id=sweep.id, now=now)
    return sweep


def get_sweep(session: Session, sweep_id: int) -> Sweep:
    """The sweep with this id, or NotFoundError."""
    sweep = session.get(Sweep, sweep_id)
    if sweep is None:
        raise NotFoundError("sweep", sweep_id)
    return sweep


def cancel_sweep(session: Session, *, driver: SweepDriver, sweep_id: int, now: datetime) -> Sweep:
    """Cancel a running sweep (its unfinished trials are cancelled, keeping what they logged); 409 once it ended."""
    sweep = session.scalars(select(Sweep).where(Sweep.id == sweep_id).with_for_update()).one_or_none()
    if sweep is None:
        raise NotFoundError("sweep", sweep_id)
    if sweep.state != "running":
        raise ConflictError(
            f"sweep {sweep_id} is already {sweep.state}; only a running sweep can be cancelled"
        )
    driver.cancel(session, sweep=sweep, now=now)
    return sweep


# -- answers -------------------------------------------------------------------------------------------


def _finite(value: float | None) -> float | None:
    return value if value is not None and math.isfinite(value) else None


def _metric_out(spec: SweepSpec) -> dict[str, Any]:
    metric = spec.metric
    ttt = metric.score == "time_to_threshold"
    return {
        "name": metric.name,
        "goal": metric.goal,
        "score": metric.score,
        "threshold": metric.threshold,
        "axis": metric.axis if ttt else None,
    }


def _compare_query(spec: SweepSpec, **selection: str) -> str:
    metric = spec.metric
    query = {**selection, "metric": metric.name}
    if metric.score == "time_to_threshold":
        assert metric.threshold is not None
        query["x"] = "step" if metric.axis == "env_steps" else "train_time"
        query["threshold"] = f"{metric.threshold:g}"
        query["direction"] = "above" if metric.goal == "maximize" else "below"
    return "/compare?" + urlencode(query)


def _outcome(trial: SweepTrial, job: Job) -> str:
    """A trial's status, `pruned` for one that ended because its point was pruned, `paused` for one held at
    its point's pending rung."""
    reason = trial.reason or ""
    if reason.startswith(PAUSED) and job.status in (JobStatus.CANCELLED.value, JobStatus.STOPPING.value):
        return "paused"
    return "pruned" if reason.startswith("pruned") and job.status in ENDED_STATUSES else job.status


def _counts(session: Session, sweep: Sweep, points: Sequence[SweepPoint]) -> dict[str, Any]:
    trials: Counter[str] = Counter()
    for trial, job in session.execute(
        select(SweepTrial, Job).join(Job, Job.id == SweepTrial.job_id).where(SweepTrial.sweep_id == sweep.id)
    ).all():
        trials[_outcome(trial, job)] += 1
    states = Counter(p.state for p in points)
    return {
        "points": {"planned": sweep.planned_points, **{s: states.get(s, 0) for s in POINT_STATES}},
        "trials": {o: trials.get(o, 0) for o in TRIAL_OUTCOMES},
    }


def _best_score(spec: SweepSpec, points: Sequence[SweepPoint]) -> SweepPoint | None:
    scored = [p for p in points if p.state == "done" and _finite(p.score) is not None]
    if not scored:
        return None
    maximize = spec.metric.goal == "maximize" and spec.metric.score != "time_to_threshold"
    return sorted(scored, key=lambda p: (-(p.score or 0.0) if maximize else (p.score or 0.0), p.number))[0]


def _summary(session: Session, driver: SweepDriver, sweep: Sweep) -> dict[str, Any]:
    spec = driver.spec_of(sweep)
    points = list(session.scalars(select(SweepPoint).where(SweepPoint.sweep_id == sweep.id)))
    best = _best_score(spec, points)
    return {
        "id": sweep.id,
        "name": sweep.name,
        "state": sweep.state,
        "reason": sweep.reason,
        "method": spec.method,
        "metric": _metric_out(spec),
        "parameters": list(spec.parameters),
        "seeds": spec.seed_list(),
        "planned_points": sweep.planned_points,
        "max_parallel": spec.max_parallel,
        "counts": _counts(session, sweep, points),
        "best_score": best.score if best is not None else None,
        "created_at": sweep.created_at,
        "finished_at": sweep.finished_at,
    }


def list_sweeps(
    session: Session, *, driver: SweepDriver, limit: int, offset: int
) -> tuple[list[dict[str, Any]], int]:
    """Sweeps, newest first, each with its counts and best score so far, and how many there are."""
    total = session.scalar(select(func.count()).select_from(Sweep)) or 0
    sweeps = session.scalars(select(Sweep).order_by(Sweep.id.desc()).limit(limit).offset(offset)).all()
    return [_summary(session, driver, s) for s in sweeps], total


def _point_answer(session: Session, spec: SweepSpec, point: SweepPoint) -> dict[str, Any]:
    seats = seats_of(session, point.id)
    axis = scoring.score_axis(spec.metric)
    kept = [s for s in seats if not is_dropped(s)]
    curves = {s.trial.id: scoring.read_curve(session, s.run.id, spec.metric.name, axis) for s in kept}
    metric = scoring.point_metric([curves[s.trial.id] for s in kept], spec.metric)
    run_ids = [s.run.id for s in seats]
    return {
        "id": point.id,
        "number": point.number,
        "state": point.state,
        "params": point.params,
        "score": _finite(point.score),
        "reason": point.reason,
        "rungs": point.rungs or [],
        "metric": {
            "center": metric.center,
            "low": metric.low,
            "high": metric.high,
            "n": metric.n,
            "per_seed": metric.per_seed,
            "reached": metric.reached,
            "notes": metric.notes,
            "partial": any(s.job.status not in ENDED_STATUSES or is_paused(s) for s in seats),
        },
        "trials": [
            {
                "run_id": s.run.id,
                "job_id": s.job.id,
                "seed": s.trial.seed,
                "status": s.job.status,
                "pruned": (s.trial.reason or "").startswith("pruned"),
                "paused": is_paused(s),
                "last_step": s.run.last_step,
                "total_timesteps": s.run.total_timesteps,
                "score": scoring.seed_score(curves[s.trial.id], spec.metric)
                if s.trial.id in curves
                else None,
                "reason": s.trial.reason or _stop_reason(s.run, s.job),
            }
            for s in seats
        ],
        "compare_url": _compare_query(spec, run_ids=",".join(str(i) for i in run_ids)),
        "created_at": point.created_at,
        "finished_at": point.finished_at,
    }


def _stop_reason(run: Run, job: Job) -> str | None:
    if job.status not in ("stopped", "stopping", "cancelled"):
        return None
    reason = (run.summary or {}).get("stop_reason")
    return str(reason) if reason else None


def sweep_detail(session: Session, *, driver: SweepDriver, sweep_id: int) -> dict[str, Any]:
    """One sweep as its page draws it (see server.sweeps.schemas.SweepDetail)."""
    sweep = get_sweep(session, sweep_id)
    spec = driver.spec_of(sweep)
    points = list(
        session.scalars(select(SweepPoint).where(SweepPoint.sweep_id == sweep.id).order_by(SweepPoint.number))
    )
    answers = [_point_answer(session, spec, p) for p in points]
    best = _best_score(spec, points)
    best_answer = None
    if best is not None:
        found = next(a for a in answers if a["id"] == best.id)
        best_answer = {
            "point_id": best.id,
            "number": best.number,
            "params": best.params,
            "score": best.score,
            "metric": found["metric"],
            "run_ids": [t["run_id"] for t in found["trials"]],
            "compare_url": found["compare_url"],
        }
    return {
        **_summary(session, driver, sweep),
        "spec": sweep.spec,
        "base_source": sweep.base_source,
        "tag": sweep_tag(sweep.id),
        "compare_url": _compare_query(spec, tag=sweep_tag(sweep.id), group_by=",".join(spec.parameters)),
        "points": answers,
        "best": best_answer,
        "importance": driver.importance(sweep, spec),
    }
