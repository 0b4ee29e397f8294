"""The pruners a sweep spec's early_stop builds (server/sweeps/study.py), on Optuna studies in memory.

Successive halving and Hyperband cut no point at a rung until `min_points` points have reached it; Hyperband
stays a HyperbandPruner, so Optuna still gives samplers only a trial's own bracket.
"""

from __future__ import annotations

from typing import Any

import optuna
from optuna.pruners import HyperbandPruner, PercentilePruner, SuccessiveHalvingPruner

from rl.sweep_spec import parse_sweep_spec
from server.sweeps import study

BASE: dict[str, Any] = {
    "algo": "sac",
    "env": {"id": "Pendulum-v1"},
    "total_timesteps": 1600,
    "eval": {"every_steps": 100, "episodes": 1},
}
SIZES = [16, 32, 48, 64, 96, 128, 192, 256, 384, 512, 768, 1024]


def pruner(**early_stop: Any) -> optuna.pruners.BasePruner:
    spec = parse_sweep_spec(
        {
            "base": BASE,
            "parameters": {"sac.batch_size": {"values": SIZES}},
            "metric": {"name": "eval/return"},
            "seeds": 1,
            "early_stop": {"min_resource": 200, **early_stop},
        }
    )
    return study.pruner_for(spec)


def cuts(chosen: optuna.pruners.BasePruner) -> list[tuple[int, int]]:
    """(trial, points of its bracket at the step) for each cut, trials reporting ever worse values at 200."""
    st = optuna.create_study(study_name="sweep-pruners", direction="maximize", pruner=chosen)
    found = []
    for number in range(len(SIZES)):
        trial = st.ask()
        trial.report(100.0 - number, 200)
        if trial.should_prune():
            bracket = optuna.pruners._filter_study(st, st.trials[number])
            found.append((number, study.points_at(bracket, 200)))
            st.tell(trial, state=optuna.trial.TrialState.PRUNED)
        else:
            st.tell(trial, 100.0 - number)
    return found


def test_successive_halving_cuts_at_a_rung_only_among_min_points_points() -> None:
    plain = pruner(pruner="successive_halving", reduction_factor=2, min_points=1)
    assert isinstance(plain, SuccessiveHalvingPruner)
    assert [n for n, _ in cuts(plain)][:2] == [1, 2]  # Optuna's own: the second must beat the first
    waiting = cuts(pruner(pruner="successive_halving", reduction_factor=2))
    assert waiting
    assert all(number >= 3 and reached >= 4 for number, reached in waiting)


def test_hyperband_stays_a_hyperband_pruner_and_waits_for_min_points_in_the_bracket() -> None:
    plain = cuts(pruner(pruner="hyperband", reduction_factor=2, min_points=1))
    assert any(reached < 4 for _, reached in plain)
    waiting = pruner(pruner="hyperband", reduction_factor=2)
    assert isinstance(waiting, HyperbandPruner)  # so Optuna's samplers see only the trial's bracket
    assert all(reached >= 4 for _, reached in cuts(waiting))


def test_median_is_optunas_percentile_pruner_counting_min_points_minus_one_completed_points() -> None:
    median = pruner(pruner="median", min_points=3)
    assert isinstance(median, PercentilePruner)
    assert (median._percentile, median._n_min_trials, median._n_startup_trials) == (50.0, 2, 0)
    # Trials 0 and 1 complete first; the third is judged against their two values.
    assert [n for n, _ in cuts(median)][:1] == [2]
