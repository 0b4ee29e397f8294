"""The sweep API's response bodies (pydantic), from which its part of the OpenAPI document is generated.

`SweepDetail` is what a sweep page draws from: the points (each with its config fields, its trials and their
states, its metric with a t interval over seeds, why it stopped), the best point, and parameter importance.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import Field

from rl.sweep_spec import SweepSpec
from server.schemas import APIModel


class PointMetricOut(APIModel):
    """A point's metric over its seeds: the mean with its 95% Student-t interval, as Compare computes it."""

    center: float | None = Field(
        description="the mean over seeds (time_to_threshold: over those that reached it)"
    )
    low: float | None = Field(description="the interval's low end; null with fewer than two seeds")
    high: float | None
    n: int = Field(description="seeds in the mean")
    per_seed: list[float | None] = Field(description="each scored seed's value, in seed order (null: none)")
    reached: int | None = Field(
        default=None, description="time_to_threshold: seeds that reached the threshold"
    )
    notes: list[str] = Field(default_factory=list)
    partial: bool = Field(description="some seeds are still queued or running: the values are so far")


class RungOut(APIModel):
    """One rung reported to the pruner: where, the seeds' mean there, how many seeds it is over."""

    rung: int = Field(description="from 1")
    resource: float = Field(description="env steps, or seconds of training (early_stop.resource)")
    value: float | None
    seeds: int


class SweepTrialOut(APIModel):
    """One seed of a point: an ordinary run and job."""

    run_id: int
    job_id: int
    seed: int
    status: str = Field(description="the job's status (queued, running, stopping, succeeded, stopped, …)")
    pruned: bool = Field(description="stopped (or cancelled before it started) because its point was pruned")
    paused: bool = Field(
        default=False,
        description="held at its point's pending rung (its job cancelled, a final checkpoint written) until "
        "the point is decided; requeued to resume from that checkpoint if the point goes on",
    )
    last_step: int | None
    total_timesteps: int | None
    score: float | None = Field(
        description="this seed's score on the sweep's metric (null: nothing logged yet)"
    )
    reason: str | None = Field(description="why it stopped before its end, when it did")


class SweepPointOut(APIModel):
    """One setting of the swept fields (an Optuna trial) with its seeds."""

    id: int
    number: int = Field(description="the Optuna trial's number")
    state: str = Field(description="running, pruning, done, pruned, failed or cancelled")
    params: dict[str, Any] = Field(description="each swept path's value at this point")
    score: float | None = Field(description="what Optuna was told (the mean over seeds; see the metric)")
    reason: str | None
    rungs: list[RungOut]
    metric: PointMetricOut
    trials: list[SweepTrialOut]
    compare_url: str = Field(description="the Compare page on this point's seeds")
    created_at: datetime
    finished_at: datetime | None


class BestPointOut(APIModel):
    """The point with the best score so far, among points that ended with one."""

    point_id: int
    number: int
    params: dict[str, Any]
    score: float
    metric: PointMetricOut
    run_ids: list[int]
    compare_url: str


class ImportanceOut(APIModel):
    """Each swept field's fANOVA importance (Optuna's evaluator) over the points with a score; they sum to 1."""

    method: str
    values: dict[str, float] | None = Field(description="null until enough points have a score (see why)")
    n_points: int
    why: str | None


class SweepCounts(APIModel):
    """Points by state and trials by outcome."""

    points: dict[str, int]
    trials: dict[str, int] = Field(
        description="queued, running, stopping, paused, succeeded, stopped, pruned, failed, cancelled"
    )


class MetricOut(APIModel):
    """The sweep's metric: its key, which way is better, how a run becomes a number."""

    name: str
    goal: str
    score: str
    threshold: float | None
    axis: str | None


class SweepSummary(APIModel):
    """A sweep as the list shows it."""

    id: int
    name: str | None
    state: str = Field(description="running, finished or cancelled")
    reason: str | None
    method: str
    metric: MetricOut
    parameters: list[str]
    seeds: list[int]
    planned_points: int
    max_parallel: int
    counts: SweepCounts
    best_score: float | None
    created_at: datetime
    finished_at: datetime | None


class SweepList(APIModel):
    """Sweeps, newest first."""

    sweeps: list[SweepSummary]
    total: int


class SweepDetail(SweepSummary):
    """One sweep with everything its page shows."""

    spec: SweepSpec = Field(description="the spec as stored (its base config inline, defaults filled in)")
    base_source: str | None = Field(description="the configs/ file the base was read from, when it was")
    tag: str = Field(description="the tag every trial carries (Compare's tag filter)")
    compare_url: str = Field(description="the Compare page on the whole sweep, grouped by the swept fields")
    points: list[SweepPointOut]
    best: BestPointOut | None
    importance: ImportanceOut
