"""The comparison statistics against scipy and against direct computations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from server import compare
from server.compare import CompareInputError, Curve


def test_t_interval_matches_scipy_per_column() -> None:
    rng = np.random.default_rng(1)
    values = rng.normal(size=(4, 7)) * 3 + 10
    band = compare.t_interval(values)
    for j in range(values.shape[1]):
        col = values[:, j]
        lo, hi = stats.t.interval(0.95, df=col.size - 1, loc=col.mean(), scale=stats.sem(col))
        assert band.center[j] == pytest.approx(col.mean())
        assert band.low[j] == pytest.approx(lo)
        assert band.high[j] == pytest.approx(hi)
        assert band.n[j] == 4


def test_t_interval_uses_only_present_runs() -> None:
    values = np.array([[1.0, 2.0, 5.0], [3.0, 4.0, np.nan], [8.0, np.nan, np.nan]])
    band = compare.t_interval(values)
    assert band.n.tolist() == [3, 2, 1]
    lo, hi = stats.t.interval(0.95, df=1, loc=3.0, scale=stats.sem([2.0, 4.0]))
    assert (band.low[1], band.high[1]) == pytest.approx((lo, hi))
    # n = 1: the run's value, no band.
    assert band.center[2] == 5.0
    assert np.isnan(band.low[2])
    assert np.isnan(band.high[2])


def test_t_interval_of_three_seeds_is_wider_than_z() -> None:
    values = np.array([[0.2], [0.5], [0.9]])
    band = compare.t_interval(values)
    z_half = 1.959964 * values.std(ddof=1) / np.sqrt(3)
    assert (band.high[0] - band.center[0]) / z_half == pytest.approx(stats.t.ppf(0.975, 2) / 1.959964)


def test_iqm_matches_scipy_trim_mean() -> None:
    rng = np.random.default_rng(2)
    for m in (1, 2, 3, 4, 5, 8, 11):
        values = rng.normal(size=(m, 5))
        assert compare.iqm(values) == pytest.approx(stats.trim_mean(values, 0.25, axis=0))


def test_iqm_bootstrap_matches_direct_loop() -> None:
    rng = np.random.default_rng(3)
    values = rng.normal(size=(6, 4))
    seed, resamples = 17, 2_000
    got = compare.bootstrap_band(values, center="iqm", resamples=resamples, seed=seed)

    # The direct computation: the same draws, one resample at a time, scipy's trimmed mean.
    rows = np.arange(6)
    draw = np.random.default_rng(compare._pattern_seed(seed, rows)).integers(0, 6, size=(resamples, 6))
    boot = np.array([stats.trim_mean(values[idx], 0.25, axis=0) for idx in draw])
    assert got.center == pytest.approx(stats.trim_mean(values, 0.25, axis=0))
    assert got.low == pytest.approx(np.quantile(boot, 0.025, axis=0))
    assert got.high == pytest.approx(np.quantile(boot, 0.975, axis=0))
    assert got.n.tolist() == [6] * 4


def test_bootstrap_mean_agrees_with_scipy_bootstrap() -> None:
    rng = np.random.default_rng(4)
    sample = rng.normal(size=25)
    got = compare.bootstrap_band(sample.reshape(-1, 1), center="mean", resamples=20_000, seed=5)
    ref = stats.bootstrap((sample,), np.mean, n_resamples=20_000, method="percentile", random_state=6)
    assert got.low[0] == pytest.approx(ref.confidence_interval.low, abs=0.03)
    assert got.high[0] == pytest.approx(ref.confidence_interval.high, abs=0.03)


def test_bootstrap_is_seeded_and_chunking_does_not_change_it(monkeypatch: pytest.MonkeyPatch) -> None:
    values = np.random.default_rng(5).normal(size=(5, 300))
    a = compare.bootstrap_band(values, center="iqm", seed=9)
    b = compare.bootstrap_band(values, center="iqm", seed=9)
    monkeypatch.setattr(compare, "_BOOTSTRAP_BLOCK", 2_000 * 5 * 7)
    c = compare.bootstrap_band(values, center="iqm", seed=9)
    np.testing.assert_array_equal(a.low, b.low)
    np.testing.assert_allclose(a.low, c.low)
    np.testing.assert_allclose(a.high, c.high)


def test_bootstrap_with_one_run_present_has_no_band() -> None:
    values = np.array([[1.0, 2.0], [3.0, np.nan]])
    band = compare.bootstrap_band(values, center="iqm", seed=0)
    assert band.n.tolist() == [2, 1]
    assert band.center[1] == 2.0
    assert np.isnan(band.low[1])
    assert np.isnan(band.high[1])
    assert band.low[0] <= band.center[0] <= band.high[0]


def test_align_interpolates_linearly_and_never_extrapolates() -> None:
    short = Curve.from_points([0, 10], [0.0, 1.0])
    long = Curve.from_points([5, 20, 40], [2.0, 5.0, 5.0])
    grid = np.array([0.0, 2.5, 5.0, 10.0, 15.0, 40.0, 50.0])
    aligned = compare.align([short, long], grid)
    np.testing.assert_allclose(aligned[0], [0.0, 0.25, 0.5, 1.0, np.nan, np.nan, np.nan])
    np.testing.assert_allclose(aligned[1], [np.nan, np.nan, 2.0, 3.0, 4.0, 5.0, np.nan])
    assert compare.count_present(aligned).tolist() == [1, 1, 2, 2, 1, 1, 0]


def test_band_after_a_run_ends_uses_only_the_runs_still_present() -> None:
    a = Curve.from_points([0, 100], [0.0, 1.0])
    b = Curve.from_points([0, 100], [0.2, 1.2])
    c = Curve.from_points([0, 50], [10.0, 10.0])
    grid = compare.make_grid([a, b, c], 5)
    np.testing.assert_allclose(grid, [0, 25, 50, 75, 100])
    band = compare.t_interval(compare.align([a, b, c], grid))
    assert band.n.tolist() == [3, 3, 3, 2, 2]
    assert band.center[3] == pytest.approx((0.75 + 0.95) / 2)
    assert band.center[4] == pytest.approx(1.1)


def test_curve_from_points_drops_nonfinite_sorts_and_keeps_last_repeat() -> None:
    curve = Curve.from_points([3, 1, 2, 2, 4], [30.0, 10.0, 20.0, 21.0, float("nan")])
    assert curve.x.tolist() == [1, 2, 3]
    assert curve.y.tolist() == [10.0, 21.0, 30.0]
    with pytest.raises(CompareInputError, match="same length"):
        Curve.from_points([1, 2], [1.0])


def test_make_grid_rejects_bad_input() -> None:
    with pytest.raises(CompareInputError, match="at least 2"):
        compare.make_grid([Curve.from_points([0, 1], [0, 1])], 1)
    with pytest.raises(CompareInputError, match="no curve"):
        compare.make_grid([Curve.from_points([], [])], 10)


def test_time_to_threshold_per_run_and_group_interval() -> None:
    curves = [
        Curve.from_points([0, 10, 20, 30], [0.0, 0.5, 0.95, 1.0]),
        Curve.from_points([0, 10, 20, 30], [0.0, 0.91, 0.2, 1.0]),
        Curve.from_points([0, 15, 40], [0.0, 0.3, 0.9]),
        Curve.from_points([0, 10], [0.0, 0.1]),
    ]
    res = compare.time_to_threshold(curves, 0.9)
    assert res.per_run == [20.0, 10.0, 40.0, None]
    assert (res.reached, res.n_runs) == (3, 4)
    reached = np.array([20.0, 10.0, 40.0])
    lo, hi = stats.t.interval(0.95, df=2, loc=reached.mean(), scale=stats.sem(reached))
    assert res.mean == pytest.approx(reached.mean())
    # The t interval reaches below 0 here; a time cannot, so it is cut there (its own end kept beside it).
    assert (res.low, res.high) == pytest.approx((0.0, hi))
    assert res.low_unbounded == pytest.approx(lo)
    assert any("never reached" in note for note in res.notes)
    assert res.censored_at == [None, None, None, 10.0]


def test_time_to_threshold_below_and_edge_cases() -> None:
    curves = [Curve.from_points([0, 5, 9], [3.0, 1.0, 0.5])]
    res = compare.time_to_threshold(curves, 1.0, direction="below")
    assert res.per_run == [5.0]
    assert res.mean == 5.0
    assert res.low is None
    assert "only one run" in res.notes[0]
    none = compare.time_to_threshold(curves, 100.0)
    assert none.reached == 0
    assert none.mean is None
    assert none.notes == ["no run reached the threshold"]
    with pytest.raises(CompareInputError, match="finite"):
        compare.time_to_threshold(curves, float("nan"))


def test_summarize_methods_and_errors() -> None:
    values = np.random.default_rng(6).normal(size=(3, 4))
    t = compare.summarize(values, center="mean", band="t95")
    assert t.center == pytest.approx(values.mean(axis=0))
    none = compare.summarize(values, center="iqm", band="none")
    assert none.center == pytest.approx(stats.trim_mean(values, 0.25, axis=0))
    assert np.all(np.isnan(none.low))
    with pytest.raises(CompareInputError, match="t95 is an interval for the mean"):
        compare.summarize(values, center="iqm", band="t95")


def test_small_n_warning() -> None:
    assert "single run" in (compare.small_n_warning(1, np.array([1, 1])) or "")
    three = compare.small_n_warning(3, np.array([3, 3, 2, 1, 0])) or ""
    assert "n = 3 seeds" in three
    assert "falls to 1" in three
    assert "no interval" in three
    assert compare.small_n_warning(3, np.array([3, 3])) == (
        "n = 3 seeds (< 5): the 95% interval is wide and fragile; add seeds before concluding"
    )
    assert compare.small_n_warning(6, np.array([6, 6, 5])) is None
    assert "falls to 4" in (compare.small_n_warning(6, np.array([6, 4])) or "")


def test_group_seed_depends_only_on_the_group_runs() -> None:
    assert compare.group_seed([3, 1, 2]) == compare.group_seed([1, 2, 3])
    assert compare.group_seed([1, 2, 3]) != compare.group_seed([1, 2, 4])
