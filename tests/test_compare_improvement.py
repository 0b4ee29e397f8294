"""The probability of improvement, the time to threshold's bounded interval and censoring, and group extents."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from server import compare
from server.compare import CompareInputError, Curve


def pairwise_score(a: np.ndarray, b: np.ndarray) -> float:
    """P(A > B) + ½ P(A = B) by a double loop over the runs, as rliable defines it."""
    total = 0.0
    for x in a:
        for y in b:
            total += 1.0 if x > y else 0.5 if x == y else 0.0
    return total / (a.size * b.size)


def test_probability_of_improvement_is_the_pairwise_score_of_rliable() -> None:
    a = np.array([3.0, 5.0, 5.0, 9.0])
    b = np.array([1.0, 5.0, 7.0])
    res = compare.probability_of_improvement(a, b, resamples=500, seed=3)
    assert res.probability == pytest.approx(pairwise_score(a, b))
    assert (res.n_a, res.n_b) == (4, 3)
    # A against B and B against A add up to 1: ties count half on each side.
    back = compare.probability_of_improvement(b, a, resamples=500, seed=3)
    assert res.probability + back.probability == pytest.approx(1.0)


def test_probability_of_improvement_interval_is_a_stratified_bootstrap_over_runs() -> None:
    rng = np.random.default_rng(11)
    a, b = rng.normal(1.0, 1.0, 5), rng.normal(0.0, 1.0, 4)
    res = compare.probability_of_improvement(a, b, resamples=300, seed=7)
    # The same draws, one resample at a time: A's runs from A, then B's runs from B, each with replacement.
    draws = np.random.default_rng(7)
    ia = draws.integers(0, a.size, size=(300, a.size))
    ib = draws.integers(0, b.size, size=(300, b.size))
    direct = np.array([pairwise_score(a[ia[r]], b[ib[r]]) for r in range(300)])
    lo, hi = np.quantile(direct, [0.025, 0.975])
    assert (res.low, res.high) == pytest.approx((lo, hi))
    assert res.low <= res.probability <= res.high


def test_probability_of_improvement_is_seeded_and_lower_is_better_counts_never_as_slowest() -> None:
    a = [10.0, 20.0, math.inf]  # one run never reached the threshold
    b = [15.0, math.inf, math.inf]
    first = compare.probability_of_improvement(a, b, lower_is_better=True, seed=5)
    assert first == compare.probability_of_improvement(a, b, lower_is_better=True, seed=5)
    # 10 beats all three; 20 beats the two that never reach; inf ties with the two infs and loses to 15.
    assert first.probability == pytest.approx((3 + 2 + 1) / 9)
    assert 0.0 <= first.low <= first.probability <= first.high <= 1.0


def test_probability_of_improvement_refuses_what_it_cannot_compute() -> None:
    with pytest.raises(CompareInputError, match="at least one run"):
        compare.probability_of_improvement([], [1.0])
    with pytest.raises(CompareInputError, match="NaN"):
        compare.probability_of_improvement([float("nan")], [1.0])
    with pytest.raises(CompareInputError, match="resamples"):
        compare.probability_of_improvement([1.0], [1.0], resamples=0)


def test_time_to_threshold_interval_is_never_below_zero() -> None:
    # Two seeds reaching at 4 s and 17 s: the t interval (t = 12.7 at n = 2) runs from -72 s to 93 s.
    curves = [Curve.from_points([0, 4, 8], [0.0, 1.0, 1.0]), Curve.from_points([0, 17, 20], [0.0, 1.0, 1.0])]
    res = compare.time_to_threshold(curves, 1.0)
    lo, hi = stats.t.interval(0.95, df=1, loc=10.5, scale=stats.sem([4.0, 17.0]))
    assert lo < 0
    assert res.mean == pytest.approx(10.5)
    assert res.low == 0.0
    assert res.high == pytest.approx(hi)
    assert res.low_unbounded == pytest.approx(lo)
    assert any("cut at 0" in n for n in res.notes)


def test_time_to_threshold_interval_inside_zero_is_left_as_it_is() -> None:
    curves = [Curve.from_points([0, s], [0.0, 1.0]) for s in (100, 104, 98)]
    res = compare.time_to_threshold(curves, 1.0)
    lo, hi = stats.t.interval(0.95, df=2, loc=np.mean([100, 104, 98]), scale=stats.sem([100, 104, 98]))
    assert (res.low, res.high) == pytest.approx((lo, hi))
    assert res.low_unbounded is None
    assert not any("cut at 0" in n for n in res.notes)


def test_runs_that_never_reach_the_threshold_are_censored_at_their_last_x_and_said_to_be() -> None:
    curves = [
        Curve.from_points([0, 10, 20], [0.0, 1.0, 1.0]),
        Curve.from_points([0, 30], [0.0, 0.2]),
        Curve.from_points([], []),
    ]
    res = compare.time_to_threshold(curves, 1.0)
    assert res.per_run == [10.0, None, None]
    assert res.censored_at == [None, 30.0, None]
    (note,) = [n for n in res.notes if "censored" in n]
    assert "2 of 3 runs never reached it" in note
    assert "understate" in note
    assert "slowest" in note


def test_extent_is_where_a_groups_runs_have_data() -> None:
    curves = [Curve.from_points([5, 50], [1.0, 2.0]), Curve.from_points([0, 20], [1.0, 2.0])]
    span = compare.extent(curves)
    assert span == compare.Extent(x_first=0.0, x_last=50.0, all_from=5.0, all_until=20.0)
    assert compare.extent([Curve.from_points([], [])]) is None
    assert compare.final_value(curves[1]) == 2.0
    assert compare.final_value(Curve.from_points([], [])) is None


def test_the_band_bootstrap_draws_are_unchanged_by_sharing_draw_counts() -> None:
    """bootstrap_band and the probability of improvement draw counts the same way; the band stays seeded."""
    values = np.random.default_rng(2).normal(size=(4, 6))
    band = compare.bootstrap_band(values, center="mean", resamples=400, seed=9)
    rows = np.arange(4)
    rng = np.random.default_rng(compare._pattern_seed(9, rows))
    idx = rng.integers(0, 4, size=(400, 4))
    means = values[idx].mean(axis=1)  # [resamples, columns]
    lo, hi = np.quantile(means, [0.025, 0.975], axis=0)
    assert band.low == pytest.approx(lo)
    assert band.high == pytest.approx(hi)
