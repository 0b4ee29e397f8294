"""The sweep spec: a grid or a search over run-config fields, several seeds per point, one pydantic model.

A sweep asks one question of many runs: which values of a few config fields (`sac.batch_size`,
`sac.replay.kind`, `env.id`, …) do best on a metric, with several seeds per setting so the answer has an
interval. A *point* is one setting of the swept fields; its *trials* are its seeds, each an ordinary run.

Torch-free and Optuna-free, like rl/config.py: the server validates submissions with it and serves its JSON
Schema, and the CLI checks a spec file before it sends it. `parse_sweep_spec` checks more than the shape:
every parameter path is applied to the base run config with each of its values (each grid value, each end of
a distribution, every grid point when there are not too many), and the result validated as a `RunConfig`,
so a typo (`sac.bach_size`: "did you mean 'sac.batch_size'?") or a value out of range is refused at
submission, naming the parameter, and never half-way through a sweep. So is a budget that cannot hold what
was asked (a grid larger than `max_trials`).
"""

from __future__ import annotations

import copy
import itertools
import json
import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationError, ValidationInfo, field_validator, model_validator
from pydantic_core import InitErrorDetails, PydanticCustomError

from rl.config import SEED_MAX, RunConfig, _Section, check_free_form
from rl.yaml_load import read_yaml_file

MAX_PARAMETERS = 32
MAX_VALUES = 1000  # values of one grid parameter, or choices of one categorical
MAX_SEEDS = 100
MAX_POINTS = 10_000
MAX_TRIALS = 100_000
MAX_COMBINATIONS_CHECKED = 4096  # grid points (or distribution corners) validated one by one at submission
MAX_PATH_CHARS = 200
MAX_QUEUED_TRIALS = 1000  # max_parallel points × seeds: the jobs one sweep keeps queued or running at once
# Set by the sweep on every trial: the seed from `seeds`, the group and tags that find a point's seeds.
RESERVED_PATHS = {
    "seed": "a trial's seed comes from the sweep's `seeds`",
    "group": "the sweep sets each trial's group (one per point, so Compare shows a point's seeds together)",
    "tags": "the sweep tags each trial with the sweep's id",
    "name": "the sweep names each trial after its sweep, point and seed",
}
# A uniform draw lands between the ends; validated there too, so an integer field refuses a float distribution.
PROBE_FRACTION = 0.3819660112501051
PRUNERS = ("successive_halving", "hyperband", "median", "percentile")
# A verdict at a rung over fewer points is mostly the order they came in: the first always goes on, the
# second must beat the first. Four is the fewest at which halving keeps two and cuts two.
DEFAULT_MIN_POINTS = 4
# Settings that mean something only for some pruners (the others are refused naming them).
PRUNER_OWN_FIELDS: dict[str, tuple[str, ...]] = {
    "max_resource": ("hyperband",),
    "min_early_stopping_rate": ("successive_halving",),
    "reduction_factor": ("successive_halving", "hyperband"),
    "percentile": ("percentile",),
}
PRUNER_FIELDS = {"resource", "min_resource", "min_points", "pause_at_rungs", *PRUNER_OWN_FIELDS}

JSONValue = Annotated[Any, Field(description="any JSON value the field takes")]
ReadBase = Callable[[str], dict[str, Any]]


class Parameter(_Section):
    """One swept field: a grid of values, or a distribution that random and TPE search draw from."""

    values: list[JSONValue] | None = Field(
        default=None, max_length=MAX_VALUES, description="a grid: every one of these values is a point"
    )
    distribution: Literal["uniform", "log_uniform", "int", "categorical"] | None = Field(
        default=None, description="what random or TPE search draws from (method random or tpe)"
    )
    low: float | None = Field(default=None, description="uniform, log_uniform, int: the smallest value")
    high: float | None = Field(default=None, description="uniform, log_uniform, int: the largest value")
    step: int | None = Field(default=None, ge=1, description="int: values low, low + step, …")
    log: bool = Field(default=False, description="int: draw on a log scale")
    choices: list[JSONValue] | None = Field(
        default=None, max_length=MAX_VALUES, description="categorical: the values to choose among"
    )

    @field_validator("values", "choices")
    @classmethod
    def _plain_json(cls, items: list[Any] | None) -> list[Any] | None:
        if items is None:
            return None
        for item in items:
            check_free_form(item)
        for a, b in itertools.combinations(range(len(items)), 2):
            if _same(items[a], items[b]):
                raise ValueError(f"{items[a]!r} appears twice")
        return items

    @model_validator(mode="after")
    def _one_form(self) -> Parameter:
        given = {name for name in ("low", "high", "choices") if getattr(self, name) is not None}
        if self.step is not None:
            given.add("step")
        if self.log:
            given.add("log")
        if self.values is not None:
            if self.distribution is not None:
                raise ValueError("give values (a grid) or a distribution, not both")
            if not self.values:
                raise ValueError("values is empty: a grid needs at least one value")
            if given:
                raise ValueError(
                    f"a grid takes only values; {', '.join(sorted(given))} belong to a distribution"
                )
            return self
        if self.distribution is None:
            raise ValueError(
                "give values: [...] (a grid) or distribution: uniform | log_uniform | int | categorical"
            )
        if self.distribution == "categorical":
            if not self.choices:
                raise ValueError("a categorical distribution needs choices: [...], at least one")
            if given - {"choices"}:
                raise ValueError(
                    f"a categorical distribution takes only choices, not {', '.join(sorted(given - {'choices'}))}"
                )
            return self
        if self.choices is not None:
            raise ValueError(f"choices belong to a categorical distribution, not to {self.distribution}")
        if self.low is None or self.high is None:
            raise ValueError(f"a {self.distribution} distribution needs low and high")
        if self.low >= self.high:
            what = "equals" if self.low == self.high else "is above"
            raise ValueError(
                f"low ({self.low:g}) {what} high ({self.high:g}): low must be below high"
                + (" (for one value, use values: [...])" if self.low == self.high else "")
            )
        if self.distribution == "log_uniform" and self.low <= 0:
            raise ValueError(f"a log_uniform distribution needs low > 0, got {self.low:g}")
        if self.distribution != "int" and (self.step is not None or self.log):
            raise ValueError(f"step and log belong to an int distribution, not to {self.distribution}")
        if self.distribution == "int":
            if not (self.low.is_integer() and self.high.is_integer()):
                raise ValueError(
                    f"an int distribution needs whole low and high, got {self.low:g} and {self.high:g}"
                )
            if self.log and self.low < 1:
                raise ValueError(f"an int distribution on a log scale needs low >= 1, got {self.low:g}")
            if self.log and self.step not in (None, 1):
                raise ValueError("an int distribution on a log scale takes no step")
        return self

    @property
    def is_grid(self) -> bool:
        """Whether this parameter is a list of values (a grid axis)."""
        return self.values is not None

    def probe_values(self) -> Iterator[tuple[tuple[str | int, ...], Any]]:
        """(where in the spec, value) for every value this parameter is checked with at submission."""
        if self.values is not None:
            yield from ((("values", i), v) for i, v in enumerate(self.values))
        elif self.choices is not None:
            yield from ((("choices", i), v) for i, v in enumerate(self.choices))
        else:
            assert self.low is not None
            assert self.high is not None
            if self.distribution == "int":
                yield ("low",), int(self.low)
                yield ("high",), int(self.high)
            else:
                yield ("low",), self.low
                yield ("high",), self.high

    def corners(self) -> list[Any]:
        """The values that bound what this parameter can be: every grid value or choice, or both ends."""
        return [value for _, value in self.probe_values()]


class MetricSpec(_Section):
    """What a trial is scored on, which way is better, and how a run becomes one number."""

    name: str = Field(min_length=1, max_length=256, description="a logged key, e.g. eval/return")
    goal: Literal["maximize", "minimize"] = "maximize"
    score: Literal["final", "best", "time_to_threshold"] = Field(
        default="final",
        description="final: the last logged value; best: the best value logged; time_to_threshold: how soon "
        "the metric first reaches `threshold` on `axis`",
    )
    threshold: float | None = Field(default=None, description="time_to_threshold: the value to reach")
    axis: Literal["train_time", "env_steps"] = Field(
        default="train_time",
        description="time_to_threshold: measured in training wall time (s, rollout + update) or env steps",
    )

    @model_validator(mode="after")
    def _threshold_with_its_score(self) -> MetricSpec:
        if self.score == "time_to_threshold" and self.threshold is None:
            raise ValueError("score time_to_threshold needs a threshold")
        if self.score != "time_to_threshold" and self.threshold is not None:
            raise ValueError(f"threshold counts only with score: time_to_threshold, not {self.score}")
        if self.score != "time_to_threshold" and "axis" in self.model_fields_set:
            raise ValueError(f"axis counts only with score: time_to_threshold, not {self.score}")
        return self


class EarlyStopSpec(_Section):
    """When trials end before their budget: on a collapse alert, or when a pruner says they fell behind."""

    collapse: Literal["off", "trial", "point"] = Field(
        default="off",
        description="trial: a critical collapse alert stops the trial (collapse.on_collapse: stop); point: "
        "it stops the point's other seeds too; off: the base config's own collapse policy applies",
    )
    pruner: Literal["none", "successive_halving", "hyperband", "median", "percentile"] = Field(
        default="none",
        description="Optuna's pruner, fed the point's mean metric at each rung: successive_halving and "
        "hyperband keep the best 1/reduction_factor of the points at a rung; median and percentile cut a "
        "point below the median (or the given percentile) of the completed points there",
    )
    resource: Literal["env_steps", "train_time"] = Field(
        default="env_steps", description="what rungs are measured in: env steps, or training seconds"
    )
    min_resource: float | None = Field(default=None, gt=0, description="the first rung")
    max_resource: float | None = Field(
        default=None, gt=0, description="hyperband: the most a trial trains (default: total_timesteps)"
    )
    reduction_factor: int = Field(
        default=3, ge=2, le=100, description="each rung is this many times the last"
    )
    min_early_stopping_rate: int = Field(
        default=0,
        ge=0,
        le=20,
        description="successive_halving: Optuna's s; no point is cut before rung s + 1 "
        "(min_resource × reduction_factor^s)",
    )
    min_points: int = Field(
        default=DEFAULT_MIN_POINTS,
        ge=1,
        le=MAX_POINTS,
        description="no point is cut at a rung until at least this many points (itself included) have "
        "reached it; median and percentile: until min_points - 1 completed points have a value there",
    )
    percentile: float | None = Field(
        default=None,
        gt=0,
        lt=100,
        description="percentile: the top percentage of the completed points a point must be in to go on "
        "(25: the best quarter)",
    )
    pause_at_rungs: bool = Field(
        default=True,
        description="a seed that reaches a rung before its point's other seeds waits there (its job stopped "
        "with a checkpoint, resumed if the point goes on) instead of training on past a rung that may cut it; "
        "false where a trial is so short that restarting its process costs more than that",
    )

    @model_validator(mode="after")
    def _pruner_settings(self) -> EarlyStopSpec:
        tuning = sorted(PRUNER_FIELDS & self.model_fields_set)
        if self.pruner == "none":
            if tuning:
                verb = "counts" if len(tuning) == 1 else "count"
                raise ValueError(f"{', '.join(tuning)} {verb} only with a pruner ({', '.join(PRUNERS)})")
            return self
        for name, owners in PRUNER_OWN_FIELDS.items():
            if name in self.model_fields_set and self.pruner not in owners:
                raise ValueError(f"{name} counts only with pruner: {' or '.join(owners)}, not {self.pruner}")
        if self.pruner == "percentile" and self.percentile is None:
            raise ValueError("pruner percentile needs percentile (the top % of points that go on, 0-100)")
        if self.min_resource is None:
            raise ValueError(f"pruner {self.pruner} needs min_resource (the first rung, in {self.resource})")
        if self.resource == "env_steps" and not self.min_resource.is_integer():
            raise ValueError(f"min_resource counts env steps: a whole number, not {self.min_resource:g}")
        if self.max_resource is not None and self.max_resource <= self.min_resource:
            raise ValueError(
                f"max_resource ({self.max_resource:g}) must be above min_resource ({self.min_resource:g})"
            )
        if self.pruner == "hyperband" and self.resource == "train_time" and self.max_resource is None:
            raise ValueError("hyperband on train_time needs max_resource (the longest a trial trains, in s)")
        return self

    def rung(self, index: int) -> float:
        """Where rung `index` (from 0) is, in the resource's unit."""
        assert self.min_resource is not None
        return self.min_resource * self.reduction_factor**index

    def first_cut(self) -> float:
        """The first rung at which a point can be cut (successive halving's rung s; the first rung otherwise)."""
        return self.rung(self.min_early_stopping_rate if self.pruner == "successive_halving" else 0)


class SweepSpec(_Section):
    """A sweep: a base run config, the fields to vary, seeds per point, the metric, the search and its budget."""

    name: str | None = Field(default=None, max_length=200)
    base: RunConfig = Field(
        description="the run config every point starts from: inline, or a file in configs/ "
        "(configs/pendulum_sac.yaml)"
    )
    parameters: dict[
        Annotated[str, Field(min_length=1, max_length=MAX_PATH_CHARS, pattern=r"^[^.\s]+(\.[^.\s]+)*$")],
        Parameter,
    ] = Field(
        min_length=1,
        max_length=MAX_PARAMETERS,
        description="dotted run-config paths (sac.batch_size, env.id) to a grid or a distribution",
    )
    seeds: int | list[Annotated[int, Field(ge=0, le=SEED_MAX)]] = Field(
        default=3, description="seeds per point: a count n (seeds 1..n) or the list of seeds"
    )
    metric: MetricSpec
    method: Literal["grid", "random", "tpe"] = Field(
        default="grid", description="grid: every combination of the values; random or tpe: Optuna's samplers"
    )
    max_trials: int | None = Field(
        default=None,
        ge=1,
        le=MAX_TRIALS,
        description="runs in all (points × seeds); grid: at least the grid, default exactly it; random and tpe: required",
    )
    max_parallel: int = Field(
        default=4, ge=1, le=1000, description="points whose trials are queued or running at once"
    )
    early_stop: EarlyStopSpec = Field(default_factory=EarlyStopSpec)
    search_seed: int = Field(
        default=0, ge=0, le=SEED_MAX, description="seeds the sampler, so a search repeats"
    )

    @field_validator("base", mode="before")
    @classmethod
    def _base_from_file(cls, value: Any, info: ValidationInfo) -> Any:
        if not isinstance(value, str):
            return value
        read_base = (info.context or {}).get("read_base")
        if read_base is None:
            raise ValueError(
                f"'{value}' names a file, and nothing here can read one: give the run config inline"
            )
        return read_base(value)

    @field_validator("seeds")
    @classmethod
    def _seed_list(cls, seeds: int | list[int]) -> int | list[int]:
        if isinstance(seeds, int):
            if not 1 <= seeds <= MAX_SEEDS:
                raise ValueError(f"a count of seeds is 1 to {MAX_SEEDS}, got {seeds}")
            return seeds
        if not 1 <= len(seeds) <= MAX_SEEDS:
            raise ValueError(f"a list of seeds holds 1 to {MAX_SEEDS}, got {len(seeds)}")
        repeated = sorted({s for s in seeds if seeds.count(s) > 1})
        if repeated:
            raise ValueError(f"seeds must be distinct, {repeated[0]} appears twice")
        return seeds

    def seed_list(self) -> list[int]:
        """The seeds every point runs: the list given, or 1..n for a count."""
        return list(range(1, self.seeds + 1)) if isinstance(self.seeds, int) else list(self.seeds)

    def grid(self) -> dict[str, list[Any]]:
        """The grid's axes (method grid): each parameter's values, in the spec's order."""
        return {path: list(p.values or []) for path, p in self.parameters.items()}

    def grid_size(self) -> int:
        """How many points the grid has (the product of the value counts)."""
        return math.prod(len(p.values or []) for p in self.parameters.values())

    def planned_points(self) -> int:
        """How many points the sweep runs: the whole grid, or max_trials / seeds for a search."""
        if self.method == "grid":
            return self.grid_size()
        assert self.max_trials is not None
        return self.max_trials // len(self.seed_list())

    def min_points(self) -> int:
        """Points a rung needs before a pruner cuts there: early_stop.min_points, or all the sweep's points
        when it has fewer than the default (a min_points given above them is refused at submission)."""
        return min(self.early_stop.min_points, self.planned_points())

    def point_data(self, params: dict[str, Any]) -> dict[str, Any]:
        """The run config of a point, as data: the base with each swept field set, and the sweep's collapse stop."""
        data = self.base.model_dump(mode="json", exclude_unset=True)
        for path, value in params.items():
            data = apply_path(data, path, value)
        if self.early_stop.collapse != "off":
            collapse = dict(data.get("collapse") or {})
            collapse.update(on_collapse="stop", min_severity="critical")
            data["collapse"] = collapse
        return data

    def point_config(self, params: dict[str, Any]) -> RunConfig:
        """The validated run config of a point (ValidationError when this combination is not a valid one)."""
        return RunConfig.model_validate(self.point_data(params))


def _same(a: Any, b: Any) -> bool:
    """Whether two JSON values are the same value (1 and 1.0 are; 1 and True are not)."""
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, int | float) and isinstance(b, int | float):
        return a == b
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


class PathError(ValueError):
    """A parameter path that runs through a value instead of a section."""


def apply_path(data: dict[str, Any], path: str, value: Any) -> dict[str, Any]:
    """A copy of config `data` with the field at dotted `path` set to `value` (sections made as needed)."""
    out = copy.deepcopy(data)
    parts = path.split(".")
    node = out
    for depth, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        elif not isinstance(child, dict):
            where = ".".join(parts[: depth + 1])
            raise PathError(f"'{where}' is a value ({child!r}), not a section: '{path}' cannot be inside it")
        node = child
    node[parts[-1]] = value
    return out


def _config_problems(exc: ValidationError | PathError) -> str:
    """A run config's validation errors as one line: `sac.batch_size: Input should be …`."""
    if isinstance(exc, PathError):
        return str(exc)
    parts = []
    for error in exc.errors(include_url=False):
        loc = ".".join(str(p) for p in error["loc"])
        message = str(error["msg"])
        parts.append(message if error["type"] == "extra_forbidden" or not loc else f"{loc}: {message}")
    return "; ".join(parts)


def _check_value(spec: SweepSpec, path: str, value: Any) -> ValidationError | PathError | None:
    try:
        RunConfig.model_validate(
            apply_path(spec.base.model_dump(mode="json", exclude_unset=True), path, value)
        )
    except (ValidationError, PathError) as exc:
        return exc
    return None


def _unknown_path(exc: ValidationError | PathError) -> str | None:
    """The message of an error that says the path itself is not a run-config field (not that a value is bad)."""
    if isinstance(exc, PathError):
        return str(exc)
    unknown = [e for e in exc.errors(include_url=False) if e["type"] == "extra_forbidden"]
    return str(unknown[0]["msg"]) if unknown else None


def _is_the_fields_own(exc: ValidationError | PathError, path: str) -> bool:
    """Whether an error is about the swept field itself, not a rule across fields (min_q <= num_q).

    A cross-field error may go away with another parameter's value, so it is left to the combination check.
    """
    if isinstance(exc, PathError):
        return True
    parts = tuple(path.split("."))
    return any(tuple(str(p) for p in e["loc"])[: len(parts)] == parts for e in exc.errors(include_url=False))


def spec_problems(spec: SweepSpec) -> list[tuple[tuple[str | int, ...], str]]:
    """What is wrong with a spec whose shape is valid: paths, values, grid and budget; (location, message) each."""
    problems: list[tuple[tuple[str | int, ...], str]] = []
    deferred: list[tuple[tuple[str | int, ...], str]] = []
    for path, parameter in spec.parameters.items():
        at: tuple[str | int, ...] = ("parameters", path)
        if path in RESERVED_PATHS:
            problems.append((at, f"'{path}' cannot be swept: {RESERVED_PATHS[path]}"))
            continue
        if spec.method == "grid" and not parameter.is_grid:
            problems.append(
                (
                    at,
                    f"method grid takes values: [...] for every parameter; '{path}' has a {parameter.distribution} "
                    "distribution (use method: random or tpe to draw from it)",
                )
            )
            continue
        checked = [
            (where, value, _check_value(spec, path, value)) for where, value in parameter.probe_values()
        ]
        unknown = next((u for _, _, exc in checked if exc is not None and (u := _unknown_path(exc))), None)
        if unknown is not None:
            problems.append((at, unknown))
            continue
        for where, value, failed in checked:
            if failed is None:
                continue
            problem = (
                (*at, *where),
                f"'{path}' = {value!r} is not a valid run config: {_config_problems(failed)}",
            )
            (problems if _is_the_fields_own(failed, path) else deferred).append(problem)
        if parameter.distribution in ("uniform", "log_uniform") and not any(p[0][:2] == at for p in problems):
            problems += _probe_problems(spec, path, parameter)
    if len(spec.parameters) == 1:
        problems += deferred  # no other field's value can make it valid
    if problems:
        return problems
    problems += _budget_problems(spec)
    if not problems:
        problems += _combination_problems(spec)
    problems += _early_stop_problems(spec)
    return problems


def _probe_problems(
    spec: SweepSpec, path: str, parameter: Parameter
) -> list[tuple[tuple[str | int, ...], str]]:
    """A float distribution over a field that takes only some values between its ends (an integer field)."""
    assert parameter.low is not None
    assert parameter.high is not None
    probe = parameter.low + (parameter.high - parameter.low) * PROBE_FRACTION
    failed = _check_value(spec, path, probe)
    if failed is None or not _is_the_fields_own(failed, path):
        return []
    at: tuple[str | int, ...] = ("parameters", path)
    if isinstance(failed, ValidationError) and any(
        e["type"] == "int_from_float" for e in failed.errors(include_url=False)
    ):
        return [
            (
                at,
                f"'{path}' takes whole numbers; a {parameter.distribution} draw such as {probe:.4g} is not one: "
                "use distribution: int",
            )
        ]
    return [
        (
            at,
            f"'{path}' = {probe:.4g} (a value between low and high) is not a valid run config: "
            f"{_config_problems(failed)}",
        )
    ]


def _budget_problems(spec: SweepSpec) -> list[tuple[tuple[str | int, ...], str]]:
    seeds = len(spec.seed_list())
    if spec.max_parallel * seeds > MAX_QUEUED_TRIALS:
        return [
            (
                ("max_parallel",),
                f"max_parallel {spec.max_parallel} × {seeds} seeds would keep {spec.max_parallel * seeds:,} jobs "
                f"queued at once; a sweep keeps at most {MAX_QUEUED_TRIALS:,}: use max_parallel "
                f"{max(MAX_QUEUED_TRIALS // seeds, 1)} or less",
            )
        ]
    if spec.method == "grid":
        points = spec.grid_size()
        if points > MAX_POINTS:
            return [(("parameters",), f"the grid has {points:,} points; a sweep runs at most {MAX_POINTS:,}")]
        trials = points * seeds
        if spec.max_trials is not None and spec.max_trials < trials:
            return [
                (
                    ("max_trials",),
                    f"max_trials ({spec.max_trials:,}) is smaller than the grid: {points:,} points × {seeds} "
                    f"seeds = {trials:,} trials. A grid runs whole or not at all: raise max_trials to {trials:,}, "
                    "take values out of the grid, or use method: random to draw "
                    f"{spec.max_trials // seeds:,} of its points",
                )
            ]
        return []
    if spec.max_trials is None:
        return [
            (
                ("max_trials",),
                f"method {spec.method} needs max_trials (runs in all: points × {seeds} seeds)",
            )
        ]
    if spec.max_trials < seeds or spec.max_trials % seeds:
        lower = spec.max_trials // seeds * seeds
        options = " or ".join(f"{n:,}" for n in (lower, lower + seeds) if n > 0)
        return [
            (
                ("max_trials",),
                f"max_trials ({spec.max_trials:,}) is not a whole number of points of {seeds} seeds each: "
                f"use {options}",
            )
        ]
    if spec.max_trials // seeds > MAX_POINTS:
        return [
            (("max_trials",), f"{spec.max_trials // seeds:,} points; a sweep runs at most {MAX_POINTS:,}")
        ]
    return []


def _combination_problems(spec: SweepSpec) -> list[tuple[tuple[str | int, ...], str]]:
    """Grid points (or the corners of the distributions) whose fields conflict with each other."""
    axes = {path: p.corners() for path, p in spec.parameters.items()}
    if len(axes) < 2 or math.prod(len(v) for v in axes.values()) > MAX_COMBINATIONS_CHECKED:
        return []
    bad: list[str] = []
    for combination in itertools.product(*axes.values()):
        params = dict(zip(axes, combination, strict=True))
        try:
            spec.point_config(params)
        except (ValidationError, PathError) as exc:
            bad.append(f"{json.dumps(params)}: {_config_problems(exc)}")
            if len(bad) == 3:
                break
    if not bad:
        return []
    what = "grid points" if spec.method == "grid" else "combinations of the distributions' ends"
    return [(("parameters",), f"these {what} are not valid run configs: " + "; ".join(bad))]


def _early_stop_problems(spec: SweepSpec) -> list[tuple[tuple[str | int, ...], str]]:
    early = spec.early_stop
    if early.pruner == "none" or early.min_resource is None:
        return []
    problems: list[tuple[tuple[str | int, ...], str]] = []
    points = spec.planned_points()
    if "min_points" in early.model_fields_set and early.min_points > points:
        problems.append(
            (
                ("early_stop", "min_points"),
                f"min_points ({early.min_points:,}) is more than the sweep's {points:,} points: no rung would "
                f"ever have that many, so no point would be pruned: use {points:,} or fewer",
            )
        )
    total = spec.base.total_timesteps
    if (
        early.resource == "env_steps"
        and early.min_early_stopping_rate > 0
        and early.first_cut() >= total
        and "total_timesteps" not in spec.parameters
    ):
        problems.append(
            (
                ("early_stop", "min_early_stopping_rate"),
                f"with min_early_stopping_rate {early.min_early_stopping_rate} the first rung that can cut a point "
                f"is {early.first_cut():,.0f} env steps, at or past the base's total_timesteps ({total:,}): "
                "no point would ever be pruned",
            )
        )
    if early.resource == "env_steps":
        if early.min_resource >= total and "total_timesteps" not in spec.parameters:
            problems.append(
                (
                    ("early_stop", "min_resource"),
                    f"the first rung ({early.min_resource:,.0f} env steps) is at or past the base's "
                    f"total_timesteps ({total:,}): no trial would ever be compared",
                )
            )
        every = spec.base.eval.every_steps
        if (
            spec.metric.name.startswith("eval/")
            and early.min_resource < every
            and "eval.every_steps" not in spec.parameters
        ):
            problems.append(
                (
                    ("early_stop", "min_resource"),
                    f"the first rung ({early.min_resource:,.0f} env steps) comes before the first evaluation "
                    f"(eval.every_steps is {every:,}), so {spec.metric.name} has no value there: use at least {every:,}",
                )
            )
    return problems


def parse_sweep_spec(data: Any, *, read_base: ReadBase | None = None) -> SweepSpec:
    """Validate a sweep spec, shape and meaning (see `spec_problems`); ValidationError naming each problem.

    `read_base(name)` turns a `base` given as a file name into the config it holds (the CLI reads files next
    to the spec; the server reads its configs/ folder); without it such a base is refused.
    """
    spec = SweepSpec.model_validate(data, context={"read_base": read_base})
    problems = spec_problems(spec)
    if problems:
        raise ValidationError.from_exception_data(
            "SweepSpec",
            [
                InitErrorDetails(type=PydanticCustomError("sweep_spec", message), loc=loc, input=None)
                for loc, message in problems
            ],
        )
    return spec


def file_reader(*folders: Path) -> ReadBase:
    """A `read_base` that finds a base config file in the first of `folders` that has it."""

    def read(name: str) -> dict[str, Any]:
        for folder in folders:
            path = folder / name
            if path.is_file():
                data = read_yaml_file(path)
                if not isinstance(data, dict):
                    raise ValueError(f"{name}: a run config must be a mapping, got {type(data).__name__}")
                return data
        raise ValueError(f"'{name}': no such file (looked in {', '.join(str(f) for f in folders)})")

    return read


def load_sweep_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep spec file; a base given as a file is looked for next to the spec, in the
    folder above it (`base: configs/x.yaml` in configs/), then here."""
    spec_path = Path(path)
    data = read_yaml_file(spec_path)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a sweep spec must be a mapping, got {type(data).__name__}")
    folders = dict.fromkeys([spec_path.parent, spec_path.parent.parent, Path.cwd()])
    return parse_sweep_spec(data, read_base=file_reader(*folders))


def sweep_json_schema() -> dict[str, Any]:
    """The JSON Schema the API serves for a sweep spec."""
    return SweepSpec.model_json_schema()
