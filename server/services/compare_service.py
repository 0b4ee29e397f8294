"""Compare groups of runs: select runs, group them by config fields, read their series, call the statistics.

The statistics live in `server.compare`; this module only decides which numbers go in. Each group is computed
from its own runs alone (its own grid, its own bootstrap seed), so showing or hiding other runs never moves
a group's curve or band.
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
import threading
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Literal

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from server import compare
from server.compare import CompareInputError, Curve
from server.errors import InvalidInputError, NotFoundError, ServiceError
from server.metrics import compare_reads
from server.metrics.compare_reads import SeriesSummary, known_keys, prefetch, series_summaries
from server.metrics.series import X_AXES, XAxis
from server.models import Run
from server.services import runs as runs_service
from server.services.export import spreadsheet_text

CENTERS: tuple[str, ...] = ("mean", "iqm")
BANDS: tuple[str, ...] = ("t95", "bootstrap95", "none")
ROLLOUT_TIME = "time/rollout_time"
UPDATE_TIME = "time/update_time"
X_LABELS = {
    "step": "environment steps",
    "train_time": "training wall time (s, rollout + update)",
    "wall_time": "clock time since the run started (s)",
}
MAX_POINTS = 5_000
MAX_RUNS = 500
# Series are read through server.metrics.compare_reads, cached by their summary, which every ingest changes:
# a cached read is never stale, and re-asking with another centre, band or threshold reads nothing.
# The bootstrap is the one cost that grows with the query (resamples × runs × grid points): the settings'
# compare_max_cost caps it; its results are cached by a digest of the very numbers they summarize, so a
# repeated comparison is never resampled again and a cached band can never belong to other data.
DEFAULT_MAX_COST = 100_000_000
SUMMARY_CACHE_SIZE = 128
# Run attributes a group_by path may name when the config does not hold it (runs logged by the SDK).
RUN_FIELDS = {
    "group": "group",
    "name": "name",
    "algo": "algo",
    "env.id": "env_id",
    "seed": "seed",
    "status": "status",
}


@dataclass(frozen=True)
class CompareQuery:
    """What to compare and how: the parsed query of GET /api/compare."""

    metric: str
    run_ids: tuple[int, ...] = ()
    group: str | None = None
    tag: str | None = None
    status: tuple[str, ...] = ()
    group_by: tuple[str, ...] = ()
    x: XAxis = "step"
    center: compare.Center = "mean"
    band: compare.Band = "t95"
    points: int = 200
    threshold: float | None = None
    direction: Literal["above", "below"] = "above"
    traces: bool = False
    resamples: int = compare.DEFAULT_RESAMPLES


@dataclass
class _RunCurve:
    run: Run
    curve: Curve | None
    reason: str | None = None


@dataclass
class _Group:
    key: dict[str, Any]
    label: str
    runs: list[Run] = field(default_factory=list)


class NoRunsMatchError(ServiceError):
    """Filters that select no run at all: nothing to compare."""

    status_code = 404


def parse_query(
    *,
    metric: str | None,
    run_ids: str | None = None,
    group: str | None = None,
    tag: str | None = None,
    status: str | None = None,
    group_by: str | None = None,
    x: str = "step",
    center: str = "mean",
    band: str | None = None,
    points: int = 200,
    threshold: float | None = None,
    direction: str = "above",
    traces: bool = False,
    resamples: int = compare.DEFAULT_RESAMPLES,
) -> CompareQuery:
    """Check the raw query parameters and build a CompareQuery; each bad value raises naming its parameter."""
    if not metric or not metric.strip():
        raise InvalidInputError("metric is required (e.g. metric=eval/success_once)", loc=("query", "metric"))
    ids = _parse_ids(run_ids)
    if x not in X_AXES:
        raise InvalidInputError(f"x={x!r} is not an axis; use one of {', '.join(X_AXES)}", loc=("query", "x"))
    if center not in CENTERS:
        raise InvalidInputError(f"center={center!r} is unknown; use mean or iqm", loc=("query", "center"))
    chosen_band = band or ("t95" if center == "mean" else "bootstrap95")
    if chosen_band not in BANDS:
        raise InvalidInputError(
            f"band={chosen_band!r} is unknown; use t95, bootstrap95 or none", loc=("query", "band")
        )
    if center == "iqm" and chosen_band == "t95":
        raise InvalidInputError(
            "band=t95 is an interval for the mean; with center=iqm use band=bootstrap95 (or none)",
            loc=("query", "band"),
        )
    if not 2 <= points <= MAX_POINTS:
        raise InvalidInputError(
            f"points must be between 2 and {MAX_POINTS}, got {points}", loc=("query", "points")
        )
    if threshold is not None and not math.isfinite(threshold):
        raise InvalidInputError("threshold must be a finite number", loc=("query", "threshold"))
    if direction not in ("above", "below"):
        raise InvalidInputError(
            f"direction={direction!r} is unknown; use above or below", loc=("query", "direction")
        )
    if not 200 <= resamples <= 50_000:
        raise InvalidInputError(
            f"resamples must be between 200 and 50000, got {resamples}", loc=("query", "resamples")
        )
    paths = tuple(p.strip() for p in (group_by or "").split(",") if p.strip())
    statuses = tuple(s.strip() for s in (status or "").split(",") if s.strip())
    return CompareQuery(
        metric=metric.strip(),
        run_ids=ids,
        group=group or None,
        tag=tag or None,
        status=statuses,
        group_by=paths,
        x=x,  # type: ignore[arg-type]
        center=center,  # type: ignore[arg-type]
        band=chosen_band,  # type: ignore[arg-type]
        points=points,
        threshold=threshold,
        direction=direction,  # type: ignore[arg-type]
        traces=traces,
        resamples=resamples,
    )


def compare_cost(query: CompareQuery, n_runs: int) -> int:
    """What a comparison costs in bootstrap draws: resamples × runs × grid points (0 without a bootstrap)."""
    return query.resamples * n_runs * query.points if query.band == "bootstrap95" else 0


def check_cost(query: CompareQuery, n_runs: int, *, max_cost: int) -> None:
    """Refuse, before anything is read, a comparison whose bootstrap costs more than `max_cost`."""
    cost = compare_cost(query, n_runs)
    if cost > max_cost:
        raise InvalidInputError(
            f"this comparison would cost {cost:,} bootstrap draws (resamples {query.resamples} × "
            f"{n_runs} runs × points {query.points}), over the server's budget of {max_cost:,}: "
            "lower resamples or points, or compare fewer runs",
            loc=("query", "resamples"),
        )


def compare_runs(
    session: Session, *, query: CompareQuery, max_cost: int = DEFAULT_MAX_COST
) -> dict[str, Any]:
    """The Compare answer: per group the grid, centre, band, n per point, warnings, and time-to-threshold.

    A bootstrap costing more than `max_cost` (compare_cost) is an InvalidInputError naming resamples.
    """
    runs = select_runs(session, run_ids=query.run_ids, group=query.group, tag=query.tag, status=query.status)
    check_cost(query, len(runs), max_cost=max_cost)
    groups = group_runs(runs, query.group_by)
    counts = series_summaries(session, [r.id for r in runs], [query.metric, ROLLOUT_TIME, UPDATE_TIME])
    if not any(key == query.metric for _, key in counts):
        known = known_keys(session, [r.id for r in runs])
        raise InvalidInputError(
            f"metric {query.metric!r} is not logged by any of the {len(runs)} selected runs"
            + (_suggest(query.metric, known) if known else "; they have logged no metric yet"),
            loc=("query", "metric"),
        )
    read = prefetch(session, _wanted(runs, query, counts), query.points)
    curves = {rc.run.id: rc for rc in (_read_curve(run, query, counts, read) for run in runs)}
    if all(rc.curve is None for rc in curves.values()):
        reasons = sorted({rc.reason or "" for rc in curves.values()})
        raise InvalidInputError(
            f"none of the {len(runs)} selected runs has data for metric {query.metric!r} on x={query.x}: "
            + "; ".join(reasons),
            loc=("query", "metric"),
        )
    out_groups = [_group_answer(g, curves, query) for g in groups]
    answer: dict[str, Any] = {
        "method": _method(query),
        "metric": query.metric,
        "x_axis": query.x,
        "x_label": X_LABELS[query.x],
        "group_by": list(query.group_by) or ["group"],
        "groups": out_groups,
    }
    if query.threshold is not None:
        answer["threshold"] = {"value": query.threshold, "direction": query.direction, "x": query.x}
    return answer


def select_runs(
    session: Session,
    *,
    run_ids: Sequence[int] = (),
    group: str | None = None,
    tag: str | None = None,
    status: Sequence[str] = (),
) -> list[Run]:
    """The runs a comparison is over: the given ids (all must exist) or those matching the Runs filters."""
    if run_ids:
        if len(run_ids) > MAX_RUNS:
            raise InvalidInputError(
                f"at most {MAX_RUNS} runs per comparison, got {len(run_ids)}", loc=("query", "run_ids")
            )
        found = {r.id: r for r in session.scalars(select(Run).where(Run.id.in_(run_ids)))}
        missing = [i for i in run_ids if i not in found]
        if missing:
            raise NotFoundError("runs" if len(missing) > 1 else "run", ", ".join(str(i) for i in missing))
        chosen = [found[i] for i in dict.fromkeys(run_ids)]
    else:
        if not (group or tag or status):
            raise InvalidInputError(
                "choose runs: give run_ids=1,2,3 or a filter (group=, tag=, status=)",
                loc=("query", "run_ids"),
            )
        # The Runs page's own filters (tags matched in SQL), on the statuses as stored.
        where = runs_service.run_filters(session, group=group or None, tag=tag or None, status=list(status))
        chosen = list(session.scalars(select(Run).where(*where).order_by(Run.id)))
        if not chosen:
            raise NoRunsMatchError(f"no runs match {_describe_filters(group=group, tag=tag, status=status)}")
        if len(chosen) > MAX_RUNS:
            raise InvalidInputError(
                f"{len(chosen)} runs match; at most {MAX_RUNS} per comparison: narrow the filter",
                loc=("query", "group"),
            )
    return chosen


def group_runs(runs: Sequence[Run], paths: Sequence[str]) -> list[_Group]:
    """Split runs into groups by the values of config paths; with no paths, by the run's group (or alone)."""
    groups: dict[str, _Group] = {}
    if paths:
        for path in paths:
            if not any(_lookup(run, path)[0] for run in runs):
                raise InvalidInputError(
                    f"group_by path {path!r} is in none of the selected runs' configs"
                    + _suggest(path, _config_paths(runs)),
                    loc=("query", "group_by"),
                )
    for run in runs:
        if paths:
            key = {p: _lookup(run, p)[1] for p in paths}
            label = ", ".join(f"{k}={'—' if v is None else v}" for k, v in key.items())
        elif run.group:
            key, label = {"group": run.group}, run.group
        else:
            # A run with no group is its own group rather than being pooled with unrelated runs.
            key, label = {"group": None, "run": run.id}, run.name or f"run {run.id}"
        ident = repr(sorted(key.items(), key=lambda kv: kv[0]))
        groups.setdefault(ident, _Group(key=key, label=label)).runs.append(run)
    return sorted(groups.values(), key=lambda g: g.label)


def to_csv(answer: dict[str, Any]) -> str:
    """The Compare answer as CSV: one row per group and grid point (the per-group threshold table follows)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    key_names = list(dict.fromkeys(k for g in answer["groups"] for k in g["key"]))
    method = answer["method"]
    writer.writerow(["label", *(_csv_value(k) for k in key_names), "x", "center", "low", "high", "n"])
    for g in answer["groups"]:
        keys = [_csv_value(g["key"].get(k)) for k in key_names]
        for row in zip(g["x"], g["center"], g["low"], g["high"], g["n"], strict=True):
            writer.writerow([_csv_value(g["label"]), *keys, *(_csv_value(v) for v in row)])
    if "threshold" in answer:
        writer.writerow([])
        writer.writerow(["label", "threshold", "direction", "reached", "n_runs", "mean", "low", "high"])
        for g in answer["groups"]:
            t = g["time_to_threshold"]
            writer.writerow(
                [
                    _csv_value(g["label"]),
                    answer["threshold"]["value"],
                    answer["threshold"]["direction"],
                    t["reached"],
                    t["n_runs"],
                ]
                + [_csv_value(t[k]) for k in ("mean", "low", "high")]
            )
    writer.writerow([])
    writer.writerow(
        ["# method", f"center={method['center']}", f"band={method['band']}", f"x={answer['x_axis']}"]
    )
    return buf.getvalue()


def _group_answer(group: _Group, curves: dict[int, _RunCurve], query: CompareQuery) -> dict[str, Any]:
    used = [curves[r.id] for r in group.runs if curves[r.id].curve is not None]
    excluded = [
        {"run_id": curves[r.id].run.id, "reason": curves[r.id].reason}
        for r in group.runs
        if curves[r.id].curve is None
    ]
    base: dict[str, Any] = {
        "label": group.label,
        "key": group.key,
        "run_ids": [rc.run.id for rc in used],
        "runs": [_run_brief(rc) for rc in used],
        "excluded": excluded,
        "n_runs": len(used),
    }
    if not used:
        base.update(
            x=[], center=[], low=[], high=[], n=[], warning="no run in this group has data for this metric"
        )
        if query.threshold is not None:
            base["time_to_threshold"] = _threshold_answer(
                compare.time_to_threshold([], query.threshold, direction=query.direction)
            )
        return base
    run_curves = [rc.curve for rc in used if rc.curve is not None]
    grid = compare.make_grid(run_curves, query.points)
    aligned = compare.align(run_curves, grid)
    summary = summarize_cached(
        aligned,
        center=query.center,
        band=query.band,
        resamples=query.resamples,
        seed=compare.group_seed([rc.run.id for rc in used]),
    )
    base.update(
        x=_floats(grid),
        center=_floats(summary.center),
        low=_floats(summary.low),
        high=_floats(summary.high),
        n=summary.n.tolist(),
    )
    warning = compare.small_n_warning(len(used), summary.n)
    if warning:
        base["warning"] = warning
    if query.traces:
        base["traces"] = [
            {"run_id": rc.run.id, "name": rc.run.name, "y": _floats(row)}
            for rc, row in zip(used, aligned, strict=True)
        ]
    if query.threshold is not None:
        result = compare.time_to_threshold(run_curves, query.threshold, direction=query.direction)
        base["time_to_threshold"] = _threshold_answer(result, [rc.run.id for rc in used])
    return base


def _threshold_answer(result: compare.ThresholdResult, run_ids: Sequence[int] = ()) -> dict[str, Any]:
    return {
        "reached": result.reached,
        "n_runs": result.n_runs,
        "mean": result.mean,
        "low": result.low,
        "high": result.high,
        "per_run": [{"run_id": rid, "x": v} for rid, v in zip(run_ids, result.per_run, strict=True)],
        "method": "first logged x at which the metric reaches the threshold; Student-t 95% interval over the runs that reached it",
        "notes": result.notes,
    }


def _method(query: CompareQuery) -> dict[str, Any]:
    center = "mean" if query.center == "mean" else "interquartile mean (25% trimmed each side)"
    band = {
        "t95": "Student-t 95% confidence interval of the mean, per grid point",
        "bootstrap95": f"percentile bootstrap 95% interval over seeds ({query.resamples} resamples, seeded)",
        "none": "no interval",
    }[query.band]
    return {
        "center": query.center,
        "band": query.band,
        "confidence": None if query.band == "none" else compare.CONFIDENCE,
        "resamples": query.resamples if query.band == "bootstrap95" else None,
        "points": query.points,
        "description": f"{center}; {band}",
        "alignment": (
            "each run is linearly interpolated onto its group's grid, only between its own first and last x; "
            "n counts the runs present at each point and the band uses only them"
        ),
        "small_n": compare.SMALL_N,
    }


# The series read cache, by the name the benchmark clears it under for its cold requests.
_cache = compare_reads.READS
_summaries_lock = threading.Lock()
_summaries: OrderedDict[tuple[Any, ...], compare.Summary] = OrderedDict()


def summarize_cached(
    aligned: np.ndarray, *, center: compare.Center, band: compare.Band, resamples: int, seed: int
) -> compare.Summary:
    """compare.summarize, remembered by a digest of `aligned` and the method: the same numbers, the same band."""
    digest = hashlib.blake2b(np.ascontiguousarray(aligned, dtype=np.float64).tobytes(), digest_size=16)
    ident = (digest.hexdigest(), aligned.shape, center, band, resamples if band == "bootstrap95" else 0, seed)
    with _summaries_lock:
        hit = _summaries.get(ident)
        if hit is not None:
            _summaries.move_to_end(ident)
            return hit
    summary = compare.summarize(aligned, center=center, band=band, resamples=resamples, seed=seed)
    with _summaries_lock:
        _summaries[ident] = summary
        while len(_summaries) > SUMMARY_CACHE_SIZE:
            _summaries.popitem(last=False)
    return summary


def _wanted(
    runs: Sequence[Run], query: CompareQuery, counts: dict[tuple[int, str], SeriesSummary]
) -> list[tuple[int, str, str, SeriesSummary]]:
    """The (run, key, x, summary) series a comparison reads: the metric, and the time keys for train_time."""
    x = "wall_time" if query.x == "wall_time" else "step"
    keys = [query.metric, ROLLOUT_TIME, UPDATE_TIME] if query.x == "train_time" else [query.metric]
    return [(r.id, k, x, counts[(r.id, k)]) for r in runs for k in keys if (r.id, k) in counts]


def _read_curve(
    run: Run,
    query: CompareQuery,
    counts: dict[tuple[int, str], SeriesSummary],
    read: dict[tuple[int, str, str], tuple[np.ndarray, np.ndarray]],
) -> _RunCurve:
    """One run's metric against the chosen x axis (from the prefetched series), or why it cannot be drawn."""
    summary = counts.get((run.id, query.metric))
    if summary is None:
        return _RunCurve(run, None, f"run {run.id} has no metric {query.metric!r}")
    if query.x == "step":
        xs, values = read[(run.id, query.metric, "step")]
    elif query.x == "train_time":
        if (run.id, ROLLOUT_TIME) not in counts or (run.id, UPDATE_TIME) not in counts:
            return _RunCurve(run, None, f"run {run.id} logs no {ROLLOUT_TIME} and {UPDATE_TIME}")
        steps, values = read[(run.id, query.metric, "step")]
        rs, rv = read[(run.id, ROLLOUT_TIME, "step")]
        us, uv = read[(run.id, UPDATE_TIME, "step")]
        xs = _train_time_at(steps, Curve.from_points(rs, rv), Curve.from_points(us, uv))
    else:
        wall, values = read[(run.id, query.metric, "wall_time")]
        xs = wall - _origin(run, wall)
    curve = Curve.from_points(xs, values)
    if curve.empty:
        return _RunCurve(run, None, f"run {run.id} has no finite {query.metric!r} point on x={query.x}")
    return _RunCurve(run, curve)


def _train_time_at(steps: np.ndarray, rollout: Curve, update: Curve) -> np.ndarray:
    """Cumulative rollout + update seconds at the given steps, by linear interpolation in step.

    Each time series is interpolated only inside its own logged steps (NaN elsewhere, so those points are
    dropped): the same rule the series store applies to its train_time axis.
    """
    out = np.full(steps.shape, np.nan)
    if rollout.empty or update.empty:
        return out
    inside = (steps >= max(rollout.x[0], update.x[0])) & (steps <= min(rollout.x[-1], update.x[-1]))
    out[inside] = np.interp(steps[inside], rollout.x, rollout.y) + np.interp(
        steps[inside], update.x, update.y
    )
    return out


def _origin(run: Run, wall: np.ndarray) -> float:
    """When the run's clock starts: its start (or creation) time, never after its first point."""
    first = float(np.nanmin(wall)) if wall.size else 0.0
    start: datetime | None = run.started_at or run.created_at
    return min(start.timestamp(), first) if start is not None else first


def _run_brief(rc: _RunCurve) -> dict[str, Any]:
    run = rc.run
    assert rc.curve is not None
    return {
        "id": run.id,
        "name": run.name,
        "seed": run.seed,
        "status": run.status,
        "points": int(rc.curve.x.size),
        "x_first": float(rc.curve.x[0]),
        "x_last": float(rc.curve.x[-1]),
    }


def _lookup(run: Run, path: str) -> tuple[bool, Any]:
    """A config path's value in a run (dots walk nested sections), falling back to the run's own fields."""
    node: Any = run.config or {}
    found = True
    for part in path.split("."):
        if isinstance(node, dict) and part in node:
            node = node[part]
        else:
            found = False
            break
    if found:
        return True, _hashable(node)
    if path in RUN_FIELDS:
        value = getattr(run, RUN_FIELDS[path])
        return value is not None, value
    return False, None


def _config_paths(runs: Iterable[Run]) -> set[str]:
    paths: set[str] = set(RUN_FIELDS)

    def walk(node: Any, prefix: str) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                name = f"{prefix}{k}"
                paths.add(name)
                walk(v, name + ".")

    for run in runs:
        walk(run.config or {}, "")
    return paths


def _suggest(path: str, known: set[str]) -> str:
    import difflib

    close = difflib.get_close_matches(path, sorted(known), n=3)
    return f"; did you mean {', '.join(close)}?" if close else ""


def _hashable(value: Any) -> Any:
    if isinstance(value, dict | list):
        import json

        return json.dumps(value, sort_keys=True)
    return value


def _describe_filters(*, group: str | None, tag: str | None, status: Sequence[str]) -> str:
    parts = [f"group={group!r}"] if group else []
    if tag:
        parts.append(f"tag={tag!r}")
    if status:
        parts.append(f"status={','.join(status)}")
    return " ".join(parts)


def _parse_ids(raw: str | None) -> tuple[int, ...]:
    if not raw or not raw.strip():
        return ()
    ids = []
    for part in raw.split(","):
        part = part.strip()
        if not part:
            continue
        if not (part.isascii() and part.isdigit()):  # "²".isdigit() too, which int() cannot read
            raise InvalidInputError(
                f"run_ids must be comma-separated integers; {part!r} is not one", loc=("query", "run_ids")
            )
        if int(part) > 2**63 - 1:  # beyond any 64-bit id; the database driver could not even bind it
            raise InvalidInputError(
                f"run_ids: {part} is beyond 64 bits, no run has it", loc=("query", "run_ids")
            )
        ids.append(int(part))
    return tuple(ids)


def _floats(arr: np.ndarray) -> list[float | None]:
    return [float(v) if math.isfinite(v) else None for v in arr.tolist()]


def _csv_value(v: Any) -> Any:
    """A cell of the Compare CSV: text escaped as every CSV the server writes is (spreadsheet_text)."""
    if v is None:
        return ""
    return spreadsheet_text(v) if isinstance(v, str) else v


__all__ = ["CompareInputError", "CompareQuery", "compare_runs", "parse_query", "select_runs", "to_csv"]
