"""Compare groups of runs: select runs, group them by config fields, read their series, call the statistics.

The statistics live in `server.compare`; this module only decides which numbers go in. Each group is computed
from its own runs alone (its own grid, its own bootstrap seed), so showing or hiding other runs never moves
a group's curve or band.

What a comparison is over when the user does not say, and why (each choice is stated in the answer):
- runs: only those whose status is succeeded; the others are listed with their status and left out unless
  `include=` names their status (or `all`), or a `status=` filter asked for them. When none of the selected
  runs has succeeded, all are compared as they are (a comparison of runs still training), and said to be.
- metric: one every compared run logs, returns first (Canary's, Stable-Baselines3's, CleanRL's names, from
  rl.collapse.names), then success, then episode length, then any other.
- groups: the config fields that differ between the compared runs, seed and per-run fields aside; fields that
  split the runs exactly as another does (a `sac.*` field beside `algo`) fold into it. Run groups are kept
  when every run has one and each holds a single configuration (the user's own names for the same split).
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import itertools
import math
import threading
from collections import Counter, OrderedDict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Literal

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from rl.collapse import names
from server import compare
from server.compare import CompareInputError, Curve
from server.errors import InvalidInputError, NotFoundError, ServiceError
from server.job_states import JobStatus
from server.metrics import compare_reads
from server.metrics.compare_reads import (
    ReadCache,
    SeriesRead,
    SeriesSummary,
    clock_read_budget,
    known_keys,
    prefetch,
    read_budget,
    series_summaries,
)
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
SUCCEEDED = JobStatus.SUCCEEDED.value
# Config fields that name, place or seed one run rather than say what was trained: never a reason to split
# runs into groups, nor a parallel-coordinates axis. Matched on a path's last part (`seed`, `env.seed`).
IDENTITY_FIELDS = frozenset(
    {
        "seed",
        "seeds",
        "name",
        "run_name",
        "run_id",
        "group",
        "tags",
        "notes",
        "run_dir",
        "log_dir",
        "logdir",
        "output_dir",
        "out_dir",
        "save_dir",
        "save_path",
        "checkpoint_dir",
        "tensorboard_log",
        "resume_from",
        "wandb_run_id",
        "timestamp",
    }
)
# Among config fields that split the runs the same way, the one a group is named by.
PREFERRED_PATHS = ("algo", "env.id")
_MISSING = ("missing",)


def _keys_of(signal: str) -> tuple[str, ...]:
    """The metric names that feed a canonical signal, evaluation series first (they are the honest ones)."""
    keys = [k for k, s in names.SIGNALS.items() if s.name == signal]
    return tuple(sorted(keys, key=lambda k: names.SIGNALS[k].source != "eval"))


# The default metric's order of preference: returns, then success, then episode length (Canary's, SB3's and
# CleanRL's names alike); any other metric after them, the time/ bookkeeping last.
RETURN_KEYS = _keys_of(names.RETURN)
PREFERRED_METRICS = (*RETURN_KEYS, *_keys_of(names.SUCCESS), *_keys_of(names.EPISODE_LEN))
MAX_PARALLEL_FIELDS = 12


@dataclass(frozen=True)
class CompareQuery:
    """What to compare and how: the parsed query of GET /api/compare."""

    metric: str | None = None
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
    include: tuple[str, ...] = ()

    @property
    def metric_name(self) -> str:
        """The metric compared, once compare_runs has chosen it for a query that named none."""
        if self.metric is None:
            raise ValueError("no metric chosen yet")
        return self.metric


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
    include: str | None = None,
) -> CompareQuery:
    """Check the raw query parameters and build a CompareQuery; each bad value raises naming its parameter.

    No metric and no group_by mean "choose for me" (see the module docstring); a blank metric is an error.
    """
    if metric is not None and not metric.strip():
        raise InvalidInputError(
            "metric is blank: name one (e.g. metric=eval/return), or leave it out and Compare picks a "
            "metric every selected run logs",
            loc=("query", "metric"),
        )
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
    included = tuple(s.strip() for s in (include or "").split(",") if s.strip())
    unknown = [s for s in included if s != "all" and s not in runs_service.RUN_STATUSES]
    if unknown:
        raise InvalidInputError(
            f"include: {', '.join(repr(s) for s in unknown)} is not a run status; use all or any of "
            + ", ".join(runs_service.RUN_STATUSES),
            loc=("query", "include"),
        )
    return CompareQuery(
        metric=metric.strip() if metric is not None else None,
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
        include=included,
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
    session: Session,
    *,
    query: CompareQuery,
    max_cost: int = DEFAULT_MAX_COST,
    now: datetime | None = None,
    crashed_after: float | None = None,
) -> dict[str, Any]:
    """The Compare answer: per group the grid, centre, band, n per point, warnings, and time-to-threshold.

    Also which runs were left out and why, the metric and grouping chosen when the query leaves them open,
    the probability of improvement between groups and the parallel-coordinates table. `now` and
    `crashed_after` show a silent script's run as crashed (runs_service.shown_status). A bootstrap costing
    more than `max_cost` (compare_cost) is an InvalidInputError naming resamples.
    """
    selected = select_runs(
        session, run_ids=query.run_ids, group=query.group, tag=query.tag, status=query.status
    )
    runs, selection = choose_finished(selected, query=query, now=now, crashed_after=crashed_after)
    check_cost(query, len(runs), max_cost=max_cost)
    if query.metric is None:
        metric, metric_choice = default_metric(session, runs)
        query = dataclasses.replace(query, metric=metric)
    else:
        metric_choice = {"metric": query.metric, "default": False, "reason": "asked for"}
    if query.group_by:
        paths, grouping = query.group_by, {"default": False, "reason": "asked for"}
    else:
        paths, grouping = default_group_by(runs)
    groups = group_runs(runs, paths)
    metric = query.metric_name
    counts = series_summaries(session, [r.id for r in runs], [metric, ROLLOUT_TIME, UPDATE_TIME])
    if not any(key == metric for _, key in counts):
        known = known_keys(session, [r.id for r in runs])
        raise InvalidInputError(
            f"metric {metric!r} is not logged by any of the {len(runs)} selected runs"
            + (_suggest(metric, known) if known else "; they have logged no metric yet"),
            loc=("query", "metric"),
        )
    by_id = {r.id: r for r in runs}
    stamps = {summary.key_id: by_id[run_id].last_seen_at for (run_id, _), summary in counts.items()}
    read = prefetch(session, _wanted(runs, query, counts), cache=StampedReads(_cache, stamps))
    curves = {rc.run.id: rc for rc in (_read_curve(run, query, counts, read) for run in runs)}
    if all(rc.curve is None for rc in curves.values()):
        reasons = sorted({rc.reason or "" for rc in curves.values()})
        raise InvalidInputError(
            f"none of the {len(runs)} selected runs has data for metric {metric!r} on x={query.x}: "
            + "; ".join(reasons),
            loc=("query", "metric"),
        )
    out_groups = [_group_answer(g, curves, query) for g in groups]
    answer: dict[str, Any] = {
        "method": _method(query),
        "metric": metric,
        "metric_choice": metric_choice,
        "x_axis": query.x,
        "x_label": X_LABELS[query.x],
        "group_by": list(paths) or ["group"],
        "grouping": {"group_by": list(paths) or ["group"], **grouping},
        "selection": selection,
        "groups": out_groups,
    }
    if query.threshold is not None:
        answer["threshold"] = {"value": query.threshold, "direction": query.direction, "x": query.x}
    improvement = _improvement(groups, curves, query)
    if improvement is not None:
        answer["improvement"] = improvement
    answer["parallel"] = _parallel(groups, curves, query, by_config=bool(paths))
    return answer


def choose_finished(
    runs: Sequence[Run], *, query: CompareQuery, now: datetime | None, crashed_after: float | None
) -> tuple[list[Run], dict[str, Any]]:
    """The runs compared (succeeded, or a status the query names) and the selection's account of the rest.

    A run is compared when its shown status is succeeded, is in `include` (`all` takes every status) or in
    the query's own status filter. When no run is left by that default (no include given), every run is
    compared as it is, and the answer says so.
    """
    shown = {r.id: runs_service.shown_status(r, now=now, crashed_after=crashed_after) for r in runs}
    allowed = {SUCCEEDED, *query.include, *query.status}
    every = "all" in query.include
    kept = [r for r in runs if every or shown[r.id] in allowed]
    left = [r for r in runs if not (every or shown[r.id] in allowed)]
    by_status = dict(sorted(Counter(shown[r.id] for r in left).items()))
    fallback = None
    if not kept and not query.include:
        fallback = (
            f"none of the {len(runs)} selected runs has succeeded ({_count_text(by_status)}), so all are "
            "compared as they are: unfinished runs, not results"
        )
        kept, left = list(runs), []
    elif not kept:
        raise InvalidInputError(
            f"include={','.join(query.include)} leaves none of the {len(runs)} selected runs: they are "
            f"{_count_text(by_status)}; add those statuses to include, or include=all",
            loc=("query", "include"),
        )
    return kept, {
        "selected": len(runs),
        "compared": len(kept),
        "rule": (
            "only runs whose status is succeeded are compared by default; include= brings others in "
            "(include=stopped,running, or include=all)"
        ),
        "include": list(query.include),
        "excluded": [_left_out(r, shown[r.id]) for r in left],
        "excluded_by_status": by_status if not fallback else {},
        "unfinished_compared": [
            {"run_id": r.id, "status": shown[r.id]} for r in kept if shown[r.id] != SUCCEEDED
        ],
        "fallback": fallback,
    }


def default_metric(session: Session, runs: Sequence[Run]) -> tuple[str, dict[str, Any]]:
    """The metric compared when none is asked for: one every run logs, returns first; and why it was chosen."""
    ids = [r.id for r in runs]
    known = known_keys(session, ids)
    if not known:
        raise InvalidInputError(
            f"none of the {len(runs)} selected runs has logged a metric yet: nothing to compare",
            loc=("query", "metric"),
        )
    coverage = Counter(key for _, key in series_summaries(session, ids, sorted(known)))
    if not coverage:
        raise InvalidInputError(
            f"none of the {len(runs)} selected runs has logged a point yet: nothing to compare",
            loc=("query", "metric"),
        )
    metric = min(coverage, key=lambda k: (-coverage[k], _metric_rank(k), k))
    signal = names.signal_for(metric)
    what = {names.RETURN: "the return", names.SUCCESS: "the success rate"}.get(
        signal.name if signal else "", "a metric"
    )
    if coverage[metric] == len(runs):
        every = f"all {len(runs)} compared runs log" if len(runs) > 1 else "the one compared run logs"
        reason = f"{metric} is {what} that {every}"
        if metric not in RETURN_KEYS:
            reason += " (they share no return key)"
    else:
        reason = (
            f"no metric is logged by all {len(runs)} compared runs: {metric} is logged by "
            f"{coverage[metric]} of them"
        )
    return metric, {"metric": metric, "default": True, "reason": reason}


def default_group_by(runs: Sequence[Run]) -> tuple[tuple[str, ...], dict[str, Any]]:
    """The config paths to group by when none are asked for (() for the run groups), and why."""
    varying, ignored = _varying_paths(runs)
    kept, folded = _fold_same_split(runs, varying)
    info: dict[str, Any] = {"default": True, "differing": list(varying), "ignored": ignored}
    aside = ""
    if ignored:
        verb = "differs" if len(ignored) == 1 else "differ"
        aside = f"; {', '.join(ignored)} {verb} too, but name or seed single runs, so make no groups"
    if not kept:
        info["reason"] = (
            "the compared runs' configs do not differ (seed and per-run fields aside), so runs are grouped "
            f"by their run group{aside}"
        )
        return (), info
    homogeneous = all(r.group for r in runs) and all(
        len({_value_key(_lookup(r, p)) for r in members}) == 1
        for members in _by_run_group(runs).values()
        for p in kept
    )
    if homogeneous:
        info["reason"] = (
            f"the configs differ in {', '.join(kept)} and each run group holds one configuration, so runs "
            f"keep their run groups{aside}"
        )
        return (), info
    along = [p for p in varying if p not in kept]
    info["reason"] = (
        f"the compared runs' configs differ in {', '.join(kept)}"
        + (f" ({_short_list(along)} split the runs the same way)" if along else "")
        + aside
    )
    info["folded"] = folded
    return tuple(kept), info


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


def _left_out(run: Run, status: str) -> dict[str, Any]:
    """One run left out of the comparison, with its status and how far it got."""
    progress = ""
    if run.last_step is not None and run.total_timesteps:
        progress = f" at step {run.last_step:,} of {run.total_timesteps:,}"
    elif run.last_step is not None:
        progress = f" at step {run.last_step:,}"
    return {
        "run_id": run.id,
        "name": run.name,
        "group": run.group,
        "status": status,
        "reason": f"{status}{progress}, not succeeded",
    }


def _count_text(by_status: dict[str, int]) -> str:
    return ", ".join(f"{n} {status}" for status, n in by_status.items()) or "none"


def _short_list(paths: Sequence[str], most: int = 4) -> str:
    shown = ", ".join(paths[:most])
    return shown + (f" and {len(paths) - most} more" if len(paths) > most else "")


def _metric_rank(key: str) -> int:
    if key in PREFERRED_METRICS:
        return PREFERRED_METRICS.index(key)
    return len(PREFERRED_METRICS) + (1 if key.startswith("time/") else 0)


def _value_key(found_value: tuple[bool, Any]) -> Any:
    """A config value as a dict key that keeps True apart from 1 and a missing field apart from null."""
    found, value = found_value
    if not found:
        return _MISSING
    return (type(value).__name__, value) if isinstance(value, bool) else value


def _leaf_paths(runs: Iterable[Run]) -> set[str]:
    paths: set[str] = {"algo", "env.id"}

    def walk(node: Any, prefix: str) -> None:
        for k, v in node.items():
            name = f"{prefix}{k}"
            if isinstance(v, dict) and v:
                walk(v, name + ".")
            else:
                paths.add(name)

    for run in runs:
        walk(run.config or {}, "")
    return paths


def _varying_paths(runs: Sequence[Run]) -> tuple[list[str], list[str]]:
    """Config leaf paths whose values differ between runs (preferred paths first), and the identity ones."""
    varying: list[str] = []
    ignored: list[str] = []
    for path in sorted(_leaf_paths(runs), key=_path_order):
        if len({_value_key(_lookup(r, path)) for r in runs}) > 1:
            (ignored if path.rsplit(".", 1)[-1] in IDENTITY_FIELDS else varying).append(path)
    return varying, ignored


def _path_order(path: str) -> tuple[int, int, str]:
    return (0 if path in PREFERRED_PATHS else 1, path.count("."), path)


def _fold_same_split(runs: Sequence[Run], paths: Sequence[str]) -> tuple[list[str], dict[str, list[str]]]:
    """Paths that split the runs differently from each other: of those splitting alike, the first is kept.

    `sac.batch_size` (present for SAC, absent for PPO) splits a SAC-vs-PPO selection exactly as `algo` does,
    so it adds no group; the folded paths are returned under the path kept.
    """
    kept: dict[tuple[int, ...], str] = {}
    folded: dict[str, list[str]] = {}
    for path in paths:
        seen: dict[Any, int] = {}
        split = tuple(seen.setdefault(_value_key(_lookup(r, path)), len(seen)) for r in runs)
        if split in kept:
            folded.setdefault(kept[split], []).append(path)
        else:
            kept[split] = path
    return list(kept.values()), folded


def _by_run_group(runs: Iterable[Run]) -> dict[str | None, list[Run]]:
    out: dict[str | None, list[Run]] = {}
    for run in runs:
        out.setdefault(run.group, []).append(run)
    return out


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
    span = compare.extent(run_curves)
    assert span is not None  # every used run has a point
    base.update(
        x=_floats(grid),
        center=_floats(summary.center),
        low=_floats(summary.low),
        high=_floats(summary.high),
        n=summary.n.tolist(),
        # Where this group has data: its curve is drawn over [x_first, x_last] and no further.
        extent={
            "x_first": span.x_first,
            "x_last": span.x_last,
            "all_runs_from": span.all_from,
            "all_runs_until": span.all_until,
        },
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


THRESHOLD_METHOD = (
    "per run, the first logged x at which the metric reaches the threshold; the mean over the runs that "
    "reached it with its Student-t 95% interval, cut at 0 where it reaches below (a time or a step count is "
    "never negative, and cutting at a bound the mean cannot cross keeps the interval's coverage); runs that "
    "never reach it are censored at their last x: not in the mean (which is then optimistic), counted as "
    "the slowest in the probability of improvement"
)


def _threshold_answer(result: compare.ThresholdResult, run_ids: Sequence[int] = ()) -> dict[str, Any]:
    return {
        "reached": result.reached,
        "n_runs": result.n_runs,
        "mean": result.mean,
        "low": result.low,
        "high": result.high,
        "low_clipped": result.low_unbounded is not None,
        "low_unbounded": result.low_unbounded,
        "per_run": [{"run_id": rid, "x": v} for rid, v in zip(run_ids, result.per_run, strict=True)],
        "censored": [
            {"run_id": rid, "at": at}
            for rid, at, hit in zip(run_ids, result.censored_at, result.per_run, strict=True)
            if hit is None
        ],
        "method": THRESHOLD_METHOD,
        "notes": result.notes,
    }


IMPROVEMENT_METHOD = (
    "rliable's probability of improvement: P(A > B) + ½·P(A = B) over every pair of one run of A and one of "
    "B; its 95% interval is the percentile interval of a stratified bootstrap (A's runs and B's runs each "
    "resampled with replacement within their group, seeded by the two groups' runs)"
)


def _improvement(
    groups: Sequence[_Group], curves: dict[int, _RunCurve], query: CompareQuery
) -> dict[str, Any] | None:
    """P(A > B) on the final value (and on the time to threshold) for pairs of groups with data, or None.

    All pairs when there are at most 4 such groups, else each group against the first.
    """
    used = [(g, [curves[r.id] for r in g.runs if curves[r.id].curve is not None]) for g in groups]
    used = [(g, rcs) for g, rcs in used if rcs]
    if len(used) < 2:
        return None
    pairs = (
        list(itertools.combinations(used, 2)) if len(used) <= 4 else [(used[0], other) for other in used[1:]]
    )
    higher = query.direction != "below"
    better = "higher" if higher else "lower"
    metric = query.metric_name
    verb = "reaches" if query.direction == "above" else "falls to"
    value = "" if query.threshold is None else _number(query.threshold)
    out = []
    for (ga, ra), (gb, rb) in pairs:
        ids_a, ids_b = [rc.run.id for rc in ra], [rc.run.id for rc in rb]
        name_a, name_b = _short_name(ga), _short_name(gb)
        final = compare.probability_of_improvement(
            [_final(rc) for rc in ra],
            [_final(rc) for rc in rb],
            lower_is_better=not higher,
            resamples=query.resamples,
            seed=compare.pair_seed(ids_a, ids_b, "final"),
        )
        entry: dict[str, Any] = {
            "groups": [ga.label, gb.label],
            "final": _improvement_answer(
                final,
                (ga.label, name_a),
                (gb.label, name_b),
                lambda first, second: f"{first}'s final {metric} is {better} than {second}'s",
            ),
        }
        if query.threshold is not None:
            times_a, times_b = _times(ra, query), _times(rb, query)
            if np.isfinite(times_a).any() or np.isfinite(times_b).any():
                fast = compare.probability_of_improvement(
                    times_a,
                    times_b,
                    lower_is_better=True,
                    resamples=query.resamples,
                    seed=compare.pair_seed(ids_a, ids_b, f"threshold {query.threshold!r}"),
                )
                entry["time_to_threshold"] = _improvement_answer(
                    fast,
                    (ga.label, name_a),
                    (gb.label, name_b),
                    lambda first, second: f"{first} {verb} {value} before {second}",
                )
            else:
                entry["time_to_threshold"] = {"note": "no run of either group reaches the threshold"}
        out.append(entry)
    return {
        "method": IMPROVEMENT_METHOD,
        "final": (
            f"each run's last logged value of {metric}; {'higher' if higher else 'lower'} is better"
            + (" (the threshold is approached from above)" if not higher else "")
        ),
        "time_to_threshold": (
            "each run's first x reaching the threshold; lower is better, and a run that never reaches it "
            "counts as the slowest (two such runs tie)"
        ),
        "pairs_of": "every pair of groups" if len(used) <= 4 else f"each group against {used[0][0].label}",
        "resamples": query.resamples,
        "pairs": out,
    }


def _improvement_answer(
    result: compare.Improvement,
    a: tuple[str, str],
    b: tuple[str, str],
    claim: Callable[[str, str], str],
) -> dict[str, Any]:
    """P(A > B) as a sentence, the likelier winner first: P(B > A) is 1 - P(A > B), its interval mirrored.

    `a` and `b` are each (label, name in a sentence); "a" and "b" in the answer are the statement's order.
    """
    p, low, high, n_a, n_b = result.probability, result.low, result.high, result.n_a, result.n_b
    if p < 0.5:
        a, b, p, low, high, n_a, n_b = b, a, 1 - p, 1 - high, 1 - low, n_b, n_a
    return {
        "a": a[0],
        "b": b[0],
        "probability": p,
        "low": low,
        "high": high,
        "n_a": n_a,
        "n_b": n_b,
        "text": f"{claim(a[1], b[1])} with probability {p:.2f} [{low:.2f}, {high:.2f}], n = {n_a} vs {n_b}",
    }


def _final(rc: _RunCurve) -> float:
    assert rc.curve is not None
    value = compare.final_value(rc.curve)
    assert value is not None
    return value


def _times(runs: Sequence[_RunCurve], query: CompareQuery) -> np.ndarray:
    """Each run's first x at the threshold, +inf for one that never gets there (the slowest)."""
    assert query.threshold is not None
    hits = [
        compare.first_crossing(rc.curve, query.threshold, direction=query.direction)
        for rc in runs
        if rc.curve is not None
    ]
    return np.array([math.inf if h is None else h for h in hits], dtype=np.float64)


def _short_name(group: _Group) -> str:
    """A group's name in a sentence: the value alone when it is grouped by one config field."""
    if len(group.key) == 1 and "group" not in group.key:
        (value,) = group.key.values()
        return "—" if value is None else str(value)
    return group.label


def _number(value: float) -> str:
    return f"{value:g}".replace("-", "\u2212")


def _parallel(
    groups: Sequence[_Group], curves: dict[int, _RunCurve], query: CompareQuery, *, by_config: bool
) -> dict[str, Any]:
    """Parallel coordinates: one line per compared run, the config fields that vary, and its final metric."""
    rows = [(g, curves[r.id]) for g in groups for r in g.runs if curves[r.id].curve is not None]
    runs = [rc.run for _, rc in rows]
    varying, _ = _varying_paths(runs)
    kept, folded = _fold_same_split(runs, varying)
    fields: list[dict[str, Any]] = []
    if not by_config and len(groups) > 1:
        fields.append(_category_field("group", [g.label for g, _ in rows]))
    for path in kept[:MAX_PARALLEL_FIELDS]:
        looked = [_lookup(r, path) for r in runs]
        numeric = all(
            found and isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for found, v in looked
        )
        if numeric:
            field_: dict[str, Any] = {
                "path": path,
                "kind": "numeric",
                "values": [float(v) for _, v in looked],
            }
        else:
            field_ = _category_field(path, ["—" if not f or v is None else str(v) for f, v in looked])
        field_["same_split"] = folded.get(path, [])
        fields.append(field_)
    higher = query.direction != "below"
    out: dict[str, Any] = {
        "runs": [{"run_id": rc.run.id, "name": rc.run.name, "group": g.label} for g, rc in rows],
        "fields": fields,
        "metric": {
            "key": query.metric_name,
            "label": f"final {query.metric_name}",
            "values": [_final(rc) for _, rc in rows],
            "higher_is_better": higher,
        },
    }
    if len(kept) > MAX_PARALLEL_FIELDS:
        out["note"] = (
            f"{len(kept)} config fields vary; the first {MAX_PARALLEL_FIELDS} are drawn "
            f"(left out: {_short_list(kept[MAX_PARALLEL_FIELDS:])})"
        )
    elif not kept:
        out["note"] = "no config field varies across these runs (seed and per-run fields aside)"
    return out


def _category_field(path: str, labels: Sequence[str]) -> dict[str, Any]:
    categories = sorted(set(labels))
    index = {c: i for i, c in enumerate(categories)}
    return {"path": path, "kind": "category", "categories": categories, "values": [index[v] for v in labels]}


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
        **({"time_to_threshold": THRESHOLD_METHOD} if query.threshold is not None else {}),
        "improvement": IMPROVEMENT_METHOD,
    }


# The series read cache, by the name the benchmark clears it under for its cold requests.
_cache = compare_reads.READS


class StampedReads(ReadCache):
    """The series read cache, each read also keyed by when its run last stored a batch (runs.last_seen_at).

    A read is cached by its series' summary (count, last step, last wall time), which stays the same when a
    batch rewrites earlier steps in place; every stored batch moves its run's last_seen_at, in whichever
    server process stored it, so a read cached before a rewrite is never served after it, by any process.
    """

    def __init__(self, shared: ReadCache, stamps: dict[int, datetime | None]) -> None:
        """`stamps`: by series (metric_keys id), its run's last_seen_at as this request read it."""
        super().__init__(size=0)
        self.shared = shared
        self.stamps = stamps

    def _stamped(self, ident: tuple[Any, ...]) -> tuple[Any, ...]:
        stamp = next((self.stamps.get(p.key_id) for p in ident if isinstance(p, SeriesSummary)), None)
        return (*ident, stamp)

    def get(self, ident: tuple[Any, ...]) -> compare_reads.Read | None:
        """The shared cache's read for this ident and stamp, or None."""
        return self.shared.get(self._stamped(ident))

    def put(self, ident: tuple[Any, ...], read: compare_reads.Read) -> None:
        """Remember a read in the shared cache under this ident and stamp."""
        self.shared.put(self._stamped(ident), read)

    def clear(self) -> None:
        """Forget every read of the shared cache."""
        self.shared.clear()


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
) -> list[tuple[SeriesRead, SeriesSummary]]:
    """The series a comparison reads: the metric, and for train_time the clock keys, each at its budget."""
    return [
        (want, counts[(want.run_id, want.key)])
        for run in runs
        for want in _reads_of(run.id, query)
        if (want.run_id, want.key) in counts
    ]


def _reads_of(run_id: int, query: CompareQuery) -> list[SeriesRead]:
    """The metric's read and, on the train_time axis, the clock keys' reads (at the coarser clock budget)."""
    x = "wall_time" if query.x == "wall_time" else "step"
    metric = SeriesRead(run_id, query.metric_name, x, read_budget(query.points))
    if query.x != "train_time":
        return [metric]
    clock = clock_read_budget(query.points)
    return [
        metric,
        SeriesRead(run_id, ROLLOUT_TIME, "step", clock),
        SeriesRead(run_id, UPDATE_TIME, "step", clock),
    ]


def _read_curve(
    run: Run,
    query: CompareQuery,
    counts: dict[tuple[int, str], SeriesSummary],
    read: dict[SeriesRead, tuple[np.ndarray, np.ndarray]],
) -> _RunCurve:
    """One run's metric against the chosen x axis (from the prefetched series), or why it cannot be drawn."""
    summary = counts.get((run.id, query.metric_name))
    if summary is None:
        return _RunCurve(run, None, f"run {run.id} has no metric {query.metric_name!r}")
    metric, *clock = _reads_of(run.id, query)
    if query.x == "step":
        xs, values = read[metric]
    elif query.x == "train_time":
        if (run.id, ROLLOUT_TIME) not in counts or (run.id, UPDATE_TIME) not in counts:
            return _RunCurve(run, None, f"run {run.id} logs no {ROLLOUT_TIME} and {UPDATE_TIME}")
        steps, values = read[metric]
        rs, rv = read[clock[0]]
        us, uv = read[clock[1]]
        xs = _train_time_at(steps, Curve.from_points(rs, rv), Curve.from_points(us, uv))
    else:
        wall, values = read[metric]
        xs = wall - _origin(run, wall)
    curve = Curve.from_points(xs, values)
    if curve.empty:
        return _RunCurve(run, None, f"run {run.id} has no finite {query.metric_name!r} point on x={query.x}")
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
        "final": compare.final_value(rc.curve),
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
    """A column as JSON numbers, None where it is not finite (in numpy: a grid of 1,000 points, eight columns
    a group, took a per-value Python loop ~10 ms a request)."""
    values = np.asarray(arr, dtype=np.float64)
    out = values.astype(object)
    out[~np.isfinite(values)] = None
    return out.tolist()  # type: ignore[no-any-return]


def _csv_value(v: Any) -> Any:
    """A cell of the Compare CSV: text escaped as every CSV the server writes is (spreadsheet_text)."""
    if v is None:
        return ""
    return spreadsheet_text(v) if isinstance(v, str) else v


__all__ = ["CompareInputError", "CompareQuery", "compare_runs", "parse_query", "select_runs", "to_csv"]
