"""Where a sweep's Optuna study lives, and the samplers, pruners and distributions its spec asks for.

Optuna's RDBStorage manages its own tables and stamps its own `alembic_version` table. In Canary's database
that table would be Canary's own migrations' table, so the study is kept apart:

- Canary on SQLite: a SQLite file of its own, `optuna.db`, in the folder of Canary's database file (the data
  dir by default), so every server process that shares the database shares the studies too;
- Canary on PostgreSQL: Canary's database, in a schema of its own (`canary_optuna`), which the storage's
  connections put first on their search_path, so Optuna's tables and its `alembic_version` are made there.

A study's trial is a sweep's *point* (one setting of the swept fields); the sweep runs each point once per
seed and tells Optuna their mean. Everything here is ask-and-tell with Optuna's own samplers and pruners.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Literal

import optuna
from optuna.distributions import (
    BaseDistribution,
    CategoricalChoiceType,
    CategoricalDistribution,
    FloatDistribution,
    IntDistribution,
)
from optuna.pruners import (
    BasePruner,
    HyperbandPruner,
    NopPruner,
    PercentilePruner,
    SuccessiveHalvingPruner,
)
from optuna.samplers import BaseSampler, GridSampler, RandomSampler, TPESampler
from optuna.storages import RDBStorage
from optuna.study import Study
from optuna.trial import FrozenTrial, TrialState
from sqlalchemy import Engine, event, text
from sqlalchemy.engine import make_url

from rl.sweep_spec import Parameter, SweepSpec
from server.db import is_sqlite, make_engine

OPTUNA_FILE = "optuna.db"
OPTUNA_SCHEMA = "canary_optuna"
SQLITE_TIMEOUT_S = 30
MS_PER_S = 1000  # training time reaches Optuna in whole milliseconds: its steps are integers

optuna.logging.set_verbosity(optuna.logging.WARNING)  # a line per trial would flood the server's log


def storage_location(database_url: str, data_dir: Path) -> tuple[str, dict[str, Any]]:
    """The URL and engine options of the Optuna storage that goes with Canary's database (module docstring)."""
    if is_sqlite(database_url):
        path = make_url(database_url).database
        folder = Path(path).parent if path and path != ":memory:" else data_dir
        folder.mkdir(parents=True, exist_ok=True)
        return f"sqlite:///{(folder / OPTUNA_FILE).resolve()}", {
            "connect_args": {"timeout": SQLITE_TIMEOUT_S}
        }
    return database_url, {
        "connect_args": {"options": f"-csearch_path={OPTUNA_SCHEMA}"},
        "pool_pre_ping": True,
    }


def open_storage(database_url: str, data_dir: Path) -> RDBStorage:
    """Optuna's storage for this Canary database (made, with its schema on PostgreSQL, on first use)."""
    url, engine_kwargs = storage_location(database_url, data_dir)
    if not is_sqlite(database_url):
        engine = make_engine(database_url)
        try:
            with engine.begin() as conn:
                conn.execute(text(f'CREATE SCHEMA IF NOT EXISTS "{OPTUNA_SCHEMA}"'))
        finally:
            engine.dispose()
    storage = RDBStorage(url, engine_kwargs=engine_kwargs)
    if is_sqlite(database_url):
        _journal_like_canary(storage.engine)
    return storage


def _journal_like_canary(engine: Engine) -> None:
    """WAL and synchronous=NORMAL, as Canary's own SQLite file has (server.db): a commit is not an fsync.

    Optuna commits every call (each param, each report, each tell); with SQLite's default rollback journal
    each of those waits on the disk.
    """

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn: Any, _record: Any) -> None:
        cursor = dbapi_conn.cursor()
        cursor.execute("PRAGMA journal_mode = WAL")
        cursor.execute("PRAGMA synchronous = NORMAL")
        cursor.close()

    engine.dispose()  # the connections made while the tables were created reconnect with the above


class EndlessGridSampler(GridSampler):
    """Optuna's grid sampler, less its `study.stop()` once the grid is covered.

    Stopping is for `study.optimize`'s loop, which ask-and-tell has none of (Optuna raises there); the sweep
    asks exactly as many points as the grid has, so it ends on its own count.
    """

    def after_trial(self, study: Study, trial: FrozenTrial, state: TrialState, values: Any) -> None:
        return None


def _primitive(values: list[Any]) -> bool:
    return all(v is None or isinstance(v, str | int | float | bool) for v in values)


def choices_of(parameter: Parameter) -> list[Any]:
    """A grid's values or a categorical's choices as Optuna stores them (lists and objects as JSON text)."""
    values = list(parameter.values if parameter.values is not None else parameter.choices or [])
    return values if _primitive(values) else [json.dumps(v, sort_keys=True) for v in values]


def distributions(spec: SweepSpec) -> dict[str, BaseDistribution]:
    """The Optuna distribution of each swept path."""
    out: dict[str, BaseDistribution] = {}
    for path, p in spec.parameters.items():
        if p.values is not None or p.distribution == "categorical":
            out[path] = CategoricalDistribution(choices_of(p))
        elif p.distribution == "int":
            assert p.low is not None
            assert p.high is not None
            out[path] = IntDistribution(int(p.low), int(p.high), log=p.log, step=p.step or 1)
        else:
            assert p.low is not None
            assert p.high is not None
            out[path] = FloatDistribution(p.low, p.high, log=p.distribution == "log_uniform")
    return out


def decode_params(spec: SweepSpec, params: dict[str, Any]) -> dict[str, Any]:
    """A trial's params as run-config values (JSON text turned back into the list or object it was)."""
    out: dict[str, Any] = {}
    for path, value in params.items():
        parameter = spec.parameters.get(path)
        if parameter is None:
            continue
        listed = parameter.values if parameter.values is not None else parameter.choices
        out[path] = json.loads(value) if listed is not None and not _primitive(list(listed)) else value
    return out


def sampler_for(spec: SweepSpec, *, asked: int) -> BaseSampler:
    """The sampler for the next ask, after `asked` trials.

    Seeded from the spec and the trials so far, so the same study asks the same next point whether or not
    the server restarted in between (an in-memory random state would start over and repeat itself).
    """
    seed = spec.search_seed + asked
    if spec.method == "grid":
        grid: dict[str, list[CategoricalChoiceType]] = {
            path: choices_of(p) for path, p in spec.parameters.items()
        }
        return EndlessGridSampler(grid, seed=spec.search_seed)
    if spec.method == "random":
        return RandomSampler(seed=seed)
    # constant_liar: points asked while others still run are steered away from those (parallel trials).
    return TPESampler(seed=seed, constant_liar=True)


def to_units(spec: SweepSpec, resource: float) -> int:
    """A resource (env steps, or seconds of training) in the integer steps Optuna's pruners count."""
    if spec.early_stop.resource == "train_time":
        return round(resource * MS_PER_S)
    return round(resource)


class MinPointsPruner(BasePruner):
    """An Optuna pruner whose cuts at a rung count only once `min_points` points have reached that rung.

    Optuna's successive halving is asynchronous: a point is compared with the points that reached the rung
    before it, so the first one there always goes on and the second must beat the first. On a grid, whose
    points come in a fixed order, that order decides more than the points' values. Here the wrapped pruner
    still sees every point (successive halving records each one's value at the rung, so the points that went
    on unjudged are among those the later ones are compared with), but its verdict "prune" stands only when
    at least `min_points` points, this one included, have a value at this rung.
    """

    def __init__(self, wrapped: BasePruner, min_points: int) -> None:
        self.wrapped = wrapped
        self.min_points = min_points

    def prune(self, study: Study, trial: FrozenTrial) -> bool:
        """The wrapped pruner's verdict, unless fewer than `min_points` points have reached this rung."""
        verdict = self.wrapped.prune(study, trial)
        step = trial.last_step
        if not verdict or step is None or math.isnan(trial.intermediate_values[step]):
            return verdict
        return points_at(study, step) >= self.min_points


class MinPointsHyperbandPruner(HyperbandPruner):
    """Optuna's Hyperband with `MinPointsPruner`'s rule, counting the points of the trial's own bracket.

    A subclass, not a wrapper: Optuna gives samplers only a trial's bracket when the study's pruner is a
    HyperbandPruner (`optuna.pruners._filter_study`), and a wrapper would hide that.
    """

    def __init__(self, *, min_points: int, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.min_points = min_points

    def prune(self, study: Study, trial: FrozenTrial) -> bool:
        """Hyperband's verdict, unless fewer than `min_points` points of the bracket reached this rung."""
        verdict = super().prune(study, trial)
        step = trial.last_step
        if not verdict or step is None or math.isnan(trial.intermediate_values[step]):
            return verdict
        bracket = self._create_bracket_study(study, self._get_bracket_id(study, trial))
        return points_at(bracket, step) >= self.min_points


def points_at(study: Study, step: int) -> int:
    """How many of a study's trials (points) have reported a value at `step` (a rung, in Optuna's units)."""
    return sum(step in t.intermediate_values for t in study.get_trials(deepcopy=False))


def pruner_for(spec: SweepSpec) -> BasePruner:
    """Optuna's pruner the spec names, on the rungs early_stop sets (NopPruner for none).

    Successive halving is wrapped in `MinPointsPruner`, Hyperband subclassed with its rule; median and
    percentile have Optuna's own knob for it (`n_min_trials`, which counts completed points only, so the point judged is not one).
    """
    early = spec.early_stop
    if early.pruner == "none" or early.min_resource is None:
        return NopPruner()
    first = to_units(spec, early.min_resource)
    if early.pruner in ("median", "percentile"):
        percentile = 50.0 if early.pruner == "median" else early.percentile
        assert percentile is not None
        # Rungs are the only steps reported, so every report is a step to judge (interval 1, no warm-up).
        return PercentilePruner(percentile, n_startup_trials=0, n_min_trials=max(spec.min_points() - 1, 1))
    if early.pruner == "hyperband":
        top = early.max_resource if early.max_resource is not None else float(spec.base.total_timesteps)
        return MinPointsHyperbandPruner(
            min_points=spec.min_points(),
            min_resource=first,
            max_resource=to_units(spec, top),
            reduction_factor=early.reduction_factor,
        )
    halving = SuccessiveHalvingPruner(
        min_resource=first,
        reduction_factor=early.reduction_factor,
        min_early_stopping_rate=early.min_early_stopping_rate,
    )
    return MinPointsPruner(halving, spec.min_points()) if spec.min_points() > 1 else halving


def direction(spec: SweepSpec) -> Literal["maximize", "minimize"]:
    """Which way the study optimizes: the metric's goal, or down for a time to a threshold."""
    return "minimize" if spec.metric.score == "time_to_threshold" else spec.metric.goal


def create(storage: RDBStorage, spec: SweepSpec, name: str) -> Study:
    """A new study for a sweep."""
    return optuna.create_study(
        storage=storage,
        study_name=name,
        direction=direction(spec),
        sampler=sampler_for(spec, asked=0),
        pruner=pruner_for(spec),
    )


def load(storage: RDBStorage, spec: SweepSpec, name: str) -> Study:
    """A sweep's study as stored, with the pruner its spec names (the sampler is set before each ask)."""
    return optuna.load_study(
        storage=storage, study_name=name, sampler=sampler_for(spec, asked=0), pruner=pruner_for(spec)
    )
