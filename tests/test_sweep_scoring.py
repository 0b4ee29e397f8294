"""A sweep's scores (issue 15): what Optuna is told for a point, and the interval a page shows, from the curves.

The interval is Compare's (server/compare.py), so these check the sweep's own rules only: which value of a
seed counts, how a seed that never reaches the threshold is scored, and what a rung compares.
"""

from __future__ import annotations

import numpy as np
import pytest

from rl.sweep_spec import MetricSpec
from server import compare
from server.compare import Curve
from server.sweeps import scoring

RISING = Curve.from_points([100, 200, 300], [1.0, 5.0, 3.0])
SLOW = Curve.from_points([100, 200, 300], [0.0, 1.0, 2.0])


def test_final_and_best_read_the_last_and_the_best_value_in_the_goals_direction() -> None:
    assert scoring.seed_score(RISING, MetricSpec(name="m", score="final")) == 3.0
    assert scoring.seed_score(RISING, MetricSpec(name="m", score="best")) == 5.0
    assert scoring.seed_score(RISING, MetricSpec(name="m", score="best", goal="minimize")) == 1.0
    assert scoring.seed_score(Curve.from_points([], []), MetricSpec(name="m")) is None


def test_time_to_threshold_counts_a_seed_that_never_reaches_it_as_its_whole_run() -> None:
    metric = MetricSpec(name="m", score="time_to_threshold", threshold=4.0, axis="env_steps")
    assert scoring.seed_score(RISING, metric) == 200.0
    assert scoring.seed_score(SLOW, metric) == 300.0  # censored at its last x
    assert scoring.objective([RISING, SLOW], metric) == 250.0
    shown = scoring.point_metric([RISING, SLOW], metric)
    assert shown.reached == 1
    assert shown.center == 200.0  # the mean over the seeds that got there, as Compare draws it
    assert any("1 of 2 runs never reached it" in note for note in shown.notes)


def test_a_points_interval_is_compares_t_interval_over_its_seeds() -> None:
    curves = [Curve.from_points([1, 2], [0.0, v]) for v in (1.0, 2.0, 4.0)]
    shown = scoring.point_metric(curves, MetricSpec(name="m"))
    expected = compare.t_interval(np.array([[1.0], [2.0], [4.0]]))
    assert shown.center == pytest.approx(float(expected.center[0]))
    assert shown.low == pytest.approx(float(expected.low[0]))
    assert shown.high == pytest.approx(float(expected.high[0]))
    assert shown.n == 3
    one = scoring.point_metric(curves[:1], MetricSpec(name="m"))
    assert (one.center, one.low, one.high) == (1.0, None, None)


def test_a_rung_compares_what_a_seed_logged_up_to_it() -> None:
    assert scoring.value_at(RISING, 250, MetricSpec(name="m")) == 5.0
    assert scoring.value_at(RISING, 50, MetricSpec(name="m")) is None
    assert scoring.value_at(RISING, 300, MetricSpec(name="m", score="best", goal="minimize")) == 1.0
    near = MetricSpec(name="m", score="time_to_threshold", threshold=4.0)
    assert scoring.value_at(SLOW, 300, near) == 2.0  # still 2 short of the threshold
    assert scoring.value_at(RISING, 300, near) == 0.0  # reached
