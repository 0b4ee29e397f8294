"""A trial's score and a point's metric with its interval over seeds, from the stored metric series.

The statistics are Compare's (`server.compare`): a point's mean over its seeds with the Student-t interval,
and for a time to threshold the same censoring rule (a seed that never reaches the threshold is not in the
mean, and is said to be). What Optuna is told for a point is one number:

- final: the mean over seeds of each seed's last logged value;
- best: the mean of each seed's best value (highest when maximizing, lowest when minimizing);
- time_to_threshold: the mean of each seed's first x reaching the threshold, where a seed that never does
  counts as its whole run (its last x): it took at least that long, so such a point never looks faster than
  one that got there.

A pruner compares points at rungs; there the value of a seed is the same score over what it logged up to the
rung (for a time to threshold: how far its best is still from the threshold, 0 once reached).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from sqlalchemy.orm import Session

from rl.sweep_spec import MetricSpec, SweepSpec
from server import compare
from server.compare import Curve
from server.metrics.series import read_series

Axis = Literal["env_steps", "train_time"]


def read_curve(session: Session, run_id: int, key: str, axis: Axis) -> Curve:
    """A run's series of `key` against env steps or training time (empty when it logged none)."""
    xs, values = read_series(session, run_id, key, x="step" if axis == "env_steps" else "train_time")
    return Curve.from_points(xs.astype(np.float64), values)


def score_axis(metric: MetricSpec) -> Axis:
    """The x a score is read on: the threshold's axis, or env steps (final and best do not depend on x)."""
    return metric.axis if metric.score == "time_to_threshold" else "env_steps"


def _direction(metric: MetricSpec) -> Literal["above", "below"]:
    return "above" if metric.goal == "maximize" else "below"


def _best(values: np.ndarray, metric: MetricSpec) -> float:
    return float(np.max(values) if metric.goal == "maximize" else np.min(values))


def seed_score(curve: Curve, metric: MetricSpec) -> float | None:
    """One seed's score (see the module docstring); None when it logged no finite value of the metric."""
    if curve.empty:
        return None
    if metric.score == "final":
        return compare.final_value(curve)
    if metric.score == "best":
        return _best(curve.y, metric)
    assert metric.threshold is not None
    hit = compare.first_crossing(curve, metric.threshold, direction=_direction(metric))
    return hit if hit is not None else float(curve.x[-1])


def value_at(curve: Curve, resource: float, metric: MetricSpec) -> float | None:
    """One seed's value at a rung: its score over the points it logged up to `resource`; None before any."""
    inside = curve.x <= resource
    if not np.any(inside):
        return None
    ys = curve.y[inside]
    if metric.score == "final":
        return float(ys[-1])
    best = _best(ys, metric)
    if metric.score == "best":
        return best
    assert metric.threshold is not None
    gap = metric.threshold - best if metric.goal == "maximize" else best - metric.threshold
    return max(0.0, float(gap))


def rung_value_name(spec: SweepSpec) -> str:
    """What a rung compares, as a reason says it."""
    metric = spec.metric
    if metric.score == "time_to_threshold":
        return f"the distance of {metric.name} from {metric.threshold:g}"
    return f"{'the best ' if metric.score == 'best' else ''}{metric.name}"


def _finite(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


@dataclass
class PointMetric:
    """A point's metric over its seeds: the mean with its 95% t interval (None without two seeds) and n."""

    center: float | None
    low: float | None
    high: float | None
    n: int
    per_seed: list[float | None]
    reached: int | None = None  # time_to_threshold: seeds that reached the threshold
    notes: list[str] = field(default_factory=list)


def point_metric(curves: Sequence[Curve], metric: MetricSpec) -> PointMetric:
    """The metric of a point from its seeds' curves (on `score_axis`), with Compare's interval."""
    per_seed = [seed_score(c, metric) for c in curves]
    if metric.score == "time_to_threshold":
        assert metric.threshold is not None
        present = [c for c in curves if not c.empty]
        if not present:
            return PointMetric(None, None, None, 0, per_seed, 0, [f"no seed logged {metric.name}"])
        result = compare.time_to_threshold(present, metric.threshold, direction=_direction(metric))
        return PointMetric(
            center=result.mean,
            low=result.low,
            high=result.high,
            n=result.reached,
            per_seed=[(hit if hit is not None else None) for hit in _crossings(curves, metric)],
            reached=result.reached,
            notes=list(result.notes),
        )
    values = np.array([v for v in per_seed if v is not None], dtype=np.float64)
    if values.size == 0:
        return PointMetric(None, None, None, 0, per_seed, notes=[f"no seed logged {metric.name}"])
    band = compare.t_interval(values.reshape(-1, 1))
    notes = [] if values.size > 1 else ["one seed: no interval"]
    return PointMetric(
        center=_finite(band.center[0]),
        low=_finite(band.low[0]),
        high=_finite(band.high[0]),
        n=int(band.n[0]),
        per_seed=per_seed,
        notes=notes,
    )


def _crossings(curves: Sequence[Curve], metric: MetricSpec) -> list[float | None]:
    assert metric.threshold is not None
    return [
        None if c.empty else compare.first_crossing(c, metric.threshold, direction=_direction(metric))
        for c in curves
    ]


def objective(curves: Sequence[Curve], metric: MetricSpec) -> float | None:
    """The one number Optuna is told for a point (module docstring); None when no seed has a score."""
    scores = [s for s in (seed_score(c, metric) for c in curves) if s is not None]
    return float(np.mean(scores)) if scores else None
