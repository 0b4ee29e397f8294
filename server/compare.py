"""Statistics for comparing groups of seeds: alignment, t-intervals, IQM bootstrap, time-to-threshold, P(A > B).

Pure numpy/scipy, no database and no web, so every number the Compare page draws is tested here.

Conventions:
- A run's curve is aligned on a grid by linear interpolation *inside* its own first..last x only. Outside it
  the run is absent (NaN), so `n` falls where runs end and the band at each point uses only the runs present.
  Nothing is ever extrapolated.
- The mean's interval is Student-t: mean ± t(0.975, n-1)·s/√n with s the sample standard deviation (ddof=1).
  With 3-5 seeds this is the interval that keeps its 95% coverage; z-intervals and percentile bootstraps of the
  mean do not (about 81% and 75% at n = 3).
- The interquartile mean is scipy's `trim_mean(x, 0.25)`, and its band is a percentile bootstrap over seeds
  (whole curves are resampled, as rliable does), seeded so that the same runs always give the same band.
- A time or a step count is never negative: the t interval of the time to threshold is cut at 0 where it
  reaches below (the mean cannot be there, so the cut interval covers it exactly as often). A run that never
  reaches the threshold is censored at the end of its data: it is not in that mean, and it counts as the
  slowest run in the probability of improvement.
- The probability of improvement is rliable's: P(X > Y) + ½·P(X = Y) over every pair of runs (one of A, one of
  B), with a percentile interval from a stratified bootstrap (A's and B's runs resampled each within its group).
- Every statistic of a group is a function of that group's runs alone.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy import stats

FloatArray = NDArray[np.float64]
Center = Literal["mean", "iqm"]
Band = Literal["t95", "bootstrap95", "none"]

CONFIDENCE = 0.95
DEFAULT_RESAMPLES = 2_000
SMALL_N = 5
IQM_TRIM = 0.25
# Elements of one bootstrap block (resamples × runs × grid columns): small enough to stay in cache.
_BOOTSTRAP_BLOCK = 1_000_000


class CompareInputError(ValueError):
    """Input to the statistics that cannot be computed on (wrong shapes, non-monotone x, bad options)."""


@dataclass(frozen=True)
class Curve:
    """One run's series: strictly increasing x and the finite values at those x."""

    x: FloatArray
    y: FloatArray

    @classmethod
    def from_points(cls, x: Sequence[float] | FloatArray, y: Sequence[float] | FloatArray) -> Curve:
        """A curve from raw points: drops non-finite pairs, sorts by x, keeps the last value at a repeated x."""
        xs = np.asarray(x, dtype=np.float64)
        ys = np.asarray(y, dtype=np.float64)
        if xs.shape != ys.shape or xs.ndim != 1:
            raise CompareInputError(f"x and y must be 1-D and the same length, got {xs.shape} and {ys.shape}")
        keep = np.isfinite(xs) & np.isfinite(ys)
        xs, ys = xs[keep], ys[keep]
        if xs.size and np.any(np.diff(xs) <= 0):
            order = np.argsort(xs, kind="stable")
            xs, ys = xs[order], ys[order]
            # The last of equal x wins, matching "a repeat overwrites" in ingest.
            last = np.append(xs[1:] != xs[:-1], True)
            xs, ys = xs[last], ys[last]
        return cls(xs, ys)

    @property
    def empty(self) -> bool:
        """Whether the curve has no points."""
        return self.x.size == 0


@dataclass
class Summary:
    """A group's curve on its grid points: centre, interval bounds (NaN where there is no interval) and n per point."""

    center: FloatArray
    low: FloatArray
    high: FloatArray
    n: NDArray[np.int64]


@dataclass
class ThresholdResult:
    """Time-to-threshold of one group: per-run first crossing, and the mean with its t-interval (cut at 0).

    `low_unbounded` is the t interval's own lower end when it reached below 0 (then `low` is 0), else None;
    `censored_at` is, per run, the last x of a run that never reached the threshold (None for one that did).
    """

    per_run: list[float | None]
    reached: int
    n_runs: int
    mean: float | None
    low: float | None
    high: float | None
    notes: list[str] = field(default_factory=list)
    low_unbounded: float | None = None
    censored_at: list[float | None] = field(default_factory=list)


@dataclass(frozen=True)
class Improvement:
    """The probability that a run of A beats a run of B, with its bootstrap interval and the runs behind it."""

    probability: float
    low: float
    high: float
    n_a: int
    n_b: int


@dataclass(frozen=True)
class Extent:
    """The x a group has data for: from its earliest first x to its latest last x, and where all its runs are."""

    x_first: float
    x_last: float
    all_from: float
    all_until: float


def make_grid(curves: Sequence[Curve], points: int) -> FloatArray:
    """An evenly spaced grid from the earliest first x to the latest last x of the given curves."""
    if points < 2:
        raise CompareInputError(f"points must be at least 2, got {points}")
    present = [c for c in curves if not c.empty]
    if not present:
        raise CompareInputError("no curve has any finite point")
    lo = min(float(c.x[0]) for c in present)
    hi = max(float(c.x[-1]) for c in present)
    if hi == lo:
        return np.array([lo], dtype=np.float64)
    return np.linspace(lo, hi, points)


def align(curves: Sequence[Curve], grid: FloatArray) -> FloatArray:
    """Interpolate every curve onto the grid: a [runs, grid] array, NaN outside each run's own x range."""
    out = np.full((len(curves), grid.size), np.nan)
    for i, curve in enumerate(curves):
        if curve.empty:
            continue
        inside = (grid >= curve.x[0]) & (grid <= curve.x[-1])
        if np.any(inside):
            out[i, inside] = np.interp(grid[inside], curve.x, curve.y)
    return out


def count_present(values: FloatArray) -> NDArray[np.int64]:
    """How many runs have a value at each grid point of a [runs, grid] array."""
    return np.asarray(np.sum(np.isfinite(values), axis=0), dtype=np.int64)


def t_interval(values: FloatArray, confidence: float = CONFIDENCE) -> Summary:
    """Mean and Student-t interval per column of a [runs, grid] array, using only the runs present there.

    The interval is NaN where fewer than 2 runs are present (n = 1 has a centre and no band).
    """
    _check_confidence(confidence)
    values = np.atleast_2d(values)
    n = count_present(values)
    with np.errstate(invalid="ignore", divide="ignore"):
        total = np.nansum(values, axis=0)
        mean = np.where(n > 0, total / np.maximum(n, 1), np.nan)
        dev = np.where(np.isfinite(values), values - mean, 0.0)
        var = np.where(n > 1, np.sum(dev * dev, axis=0) / np.maximum(n - 1, 1), np.nan)
        sem = np.sqrt(var / n)
        tq = np.where(n > 1, stats.t.ppf(0.5 + confidence / 2, np.maximum(n - 1, 1)), np.nan)
    half = tq * sem
    return Summary(center=mean, low=mean - half, high=mean + half, n=n)


def trimmed_mean_sorted(sorted_values: FloatArray, axis: int, proportion: float = IQM_TRIM) -> FloatArray:
    """Trimmed mean of values already sorted along `axis`, cutting as scipy.stats.trim_mean does."""
    m = sorted_values.shape[axis]
    cut = int(proportion * m)
    kept = np.take(sorted_values, np.arange(cut, m - cut), axis=axis)
    return np.asarray(np.mean(kept, axis=axis), dtype=np.float64)


def iqm(values: FloatArray) -> FloatArray:
    """Interquartile mean (25% trimmed each side) per column of a [runs, grid] array, over the runs present."""
    values = np.atleast_2d(values)
    out = np.full(values.shape[1], np.nan)
    for rows, cols in _presence_patterns(values):
        block = np.sort(values[np.ix_(rows, cols)], axis=0)
        out[cols] = trimmed_mean_sorted(block, axis=0)
    return out


def bootstrap_band(
    values: FloatArray,
    *,
    center: Center,
    resamples: int = DEFAULT_RESAMPLES,
    confidence: float = CONFIDENCE,
    seed: int = 0,
) -> Summary:
    """Percentile-bootstrap interval of the mean or IQM per column, resampling whole runs with replacement.

    Columns that share the same set of present runs are resampled together with the same draws (a run is
    resampled as a whole curve). The draws for a set of m runs are `rng.integers(0, m, (resamples, m))` from a
    generator seeded by `seed` and the set's row indices, so the band is reproducible.
    """
    _check_confidence(confidence)
    if resamples < 1:
        raise CompareInputError(f"resamples must be positive, got {resamples}")
    values = np.atleast_2d(values)
    n = count_present(values)
    cols_total = values.shape[1]
    mid = np.full(cols_total, np.nan)
    low = np.full(cols_total, np.nan)
    high = np.full(cols_total, np.nan)
    alpha = (1 - confidence) / 2
    for rows, cols in _presence_patterns(values):
        data = values[np.ix_(rows, cols)]
        m = rows.size
        mid[cols] = (
            trimmed_mean_sorted(np.sort(data, axis=0), axis=0) if center == "iqm" else data.mean(axis=0)
        )
        if m < 2:
            continue
        rng = np.random.default_rng(_pattern_seed(seed, rows))
        # A resample is how many times it drew each run: every statistic below is a weighted sum over runs.
        counts = draw_counts(rng, m, resamples)
        # The statistic of every resample at every column, column-major: [columns, resamples].
        stats_b = _resampled_trimmed_means(data, counts) if center == "iqm" else (data.T @ counts.T) / m
        low[cols], high[cols] = _row_quantiles(stats_b, (alpha, 1 - alpha))
    return Summary(center=mid, low=low, high=high, n=n)


def _resampled_trimmed_means(data: FloatArray, counts: NDArray[np.int64]) -> FloatArray:
    """[cols, resamples]: the trimmed mean of each resample (a row of `counts`, draws per run) at each column.

    Each column is sorted once. A resample's sorted sample is each run repeated as often as it was drawn, so
    with v_j the j-th smallest value and C_j how many draws fall at rank j or below, the kept positions
    [cut, m - cut) sum to v_m (m - cut) - v_1 cut - sum_j clip(C_j, cut, m - cut) (v_j+1 - v_j). That is
    scipy's `trim_mean(values[draw], 0.25)` for every draw without sorting any resample.
    """
    m, cols = data.shape
    cut = int(IQM_TRIM * m)
    order = np.argsort(data, axis=0, kind="stable")
    ranked = np.take_along_axis(data, order, axis=0)  # [m, cols]
    gaps = np.ascontiguousarray(np.diff(ranked, axis=0).T)  # [cols, m - 1]
    ends = ranked[-1] * (m - cut) - ranked[0] * cut
    resamples = counts.shape[0]
    # Draws per run, run-major, in the smallest integer type that holds a running count up to m.
    by_run = np.ascontiguousarray(counts.T.astype(np.int8 if m < 128 else np.int32))
    out = np.empty((cols, resamples))
    step = max(1, _BOOTSTRAP_BLOCK // (resamples * m))
    for start in range(0, cols, step):
        span = slice(start, start + step)
        running = by_run[order[:-1, span].T]  # [chunk, m - 1, resamples]: draws of the run at each rank
        for j in range(1, m - 1):  # a running sum by rank (np.cumsum along a middle axis is far slower)
            running[:, j] += running[:, j - 1]
        np.clip(running, cut, m - cut, out=running)
        inner = np.matmul(gaps[span, None, :], running.astype(np.float64))[:, 0, :]
        out[span] = ends[span, None] - inner
    return np.asarray(out / (m - 2 * cut), dtype=np.float64)


def _row_quantiles(values: FloatArray, qs: Sequence[float]) -> list[FloatArray]:
    """np.quantile(values, q, axis=1) (linear interpolation) for each q, by one partial sort of every row."""
    n = values.shape[1]
    spots = [(q * (n - 1), int(np.floor(q * (n - 1)))) for q in qs]
    kth = sorted({k for _, lo in spots for k in (lo, min(lo + 1, n - 1))})
    part = np.partition(values, kth, axis=1)
    out = []
    for pos, lo in spots:
        a, b = part[:, lo], part[:, min(lo + 1, n - 1)]
        out.append(np.asarray(a + (b - a) * (pos - lo), dtype=np.float64))
    return out


def summarize(
    values: FloatArray,
    *,
    center: Center,
    band: Band,
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = 0,
) -> Summary:
    """The centre and band a group draws, by the chosen method, for a [runs, grid] array."""
    if band == "t95":
        if center != "mean":
            raise CompareInputError(
                "band=t95 is an interval for the mean; use band=bootstrap95 with center=iqm"
            )
        return t_interval(values)
    if band == "bootstrap95":
        return bootstrap_band(values, center=center, resamples=resamples, seed=seed)
    if band == "none":
        n = count_present(values)
        mid = iqm(values) if center == "iqm" else t_interval(values).center
        nan = np.full(mid.shape, np.nan)
        return Summary(center=mid, low=nan, high=nan.copy(), n=n)
    raise CompareInputError(f"unknown band {band!r}: use t95, bootstrap95 or none")


def first_crossing(
    curve: Curve, threshold: float, *, direction: Literal["above", "below"] = "above"
) -> float | None:
    """The first logged x at which the value reaches the threshold (>= for above, <= for below), or None."""
    hit = curve.y >= threshold if direction == "above" else curve.y <= threshold
    where = np.flatnonzero(hit)
    return float(curve.x[where[0]]) if where.size else None


def time_to_threshold(
    curves: Sequence[Curve],
    threshold: float,
    *,
    direction: Literal["above", "below"] = "above",
    confidence: float = CONFIDENCE,
) -> ThresholdResult:
    """Per run the first x reaching the threshold; over the runs that reached it, the mean and its t-interval.

    x (a step count or seconds) is never negative, so the interval is cut at 0 where it reaches below; runs
    that never reach the threshold are censored at their last x and said to be, never averaged in.
    """
    _check_confidence(confidence)
    if not np.isfinite(threshold):
        raise CompareInputError(f"threshold must be a finite number, got {threshold}")
    per_run = [first_crossing(c, threshold, direction=direction) for c in curves]
    censored_at = [
        (float(c.x[-1]) if not c.empty else None) if hit is None else None
        for c, hit in zip(curves, per_run, strict=True)
    ]
    reached = np.array([v for v in per_run if v is not None], dtype=np.float64)
    notes: list[str] = []
    mean = low = high = low_unbounded = None
    if reached.size:
        band = t_interval(reached.reshape(-1, 1), confidence)
        mean = float(band.center[0])
        if reached.size > 1:
            low, high = float(band.low[0]), float(band.high[0])
            if low < 0:
                low_unbounded, low = low, 0.0
                notes.append(
                    "the t interval reaches below 0, where no time or step count can be: it is cut at 0"
                )
        else:
            notes.append("only one run reached the threshold: no interval")
    else:
        notes.append("no run reached the threshold")
    missed = len(curves) - int(reached.size)
    if reached.size and missed:
        notes.append(
            f"{missed} of {len(curves)} runs never reached it before their data end (censored there): the mean "
            f"and its interval are over the {reached.size} that did, so they understate the group's time; the "
            "probability of improvement counts the censored runs as the slowest"
        )
    return ThresholdResult(
        per_run=per_run,
        reached=int(reached.size),
        n_runs=len(curves),
        mean=mean,
        low=low,
        high=high,
        notes=notes,
        low_unbounded=low_unbounded,
        censored_at=censored_at,
    )


def final_value(curve: Curve) -> float | None:
    """A run's final performance: its last logged value (None for an empty curve)."""
    return None if curve.empty else float(curve.y[-1])


def extent(curves: Sequence[Curve]) -> Extent | None:
    """The x range a group has data for (None when no curve has a point)."""
    present = [c for c in curves if not c.empty]
    if not present:
        return None
    firsts = [float(c.x[0]) for c in present]
    lasts = [float(c.x[-1]) for c in present]
    return Extent(x_first=min(firsts), x_last=max(lasts), all_from=max(firsts), all_until=min(lasts))


def probability_of_improvement(
    a: Sequence[float] | FloatArray,
    b: Sequence[float] | FloatArray,
    *,
    lower_is_better: bool = False,
    resamples: int = DEFAULT_RESAMPLES,
    confidence: float = CONFIDENCE,
    seed: int = 0,
) -> Improvement:
    """P(A > B) + ½·P(A = B) over all pairs of one run of A and one of B, with a stratified-bootstrap interval.

    With `lower_is_better` (a time to threshold) "A > B" means A's value is lower; +inf (a run that never
    reached) is then the slowest, and two such runs tie. Each resample draws A's runs from A and B's from B
    with replacement (`rng.integers` seeded by `seed`, A's draws first); the interval is the percentile one.
    """
    _check_confidence(confidence)
    if resamples < 1:
        raise CompareInputError(f"resamples must be positive, got {resamples}")
    xa = np.asarray(a, dtype=np.float64).reshape(-1)
    xb = np.asarray(b, dtype=np.float64).reshape(-1)
    if xa.size == 0 or xb.size == 0:
        raise CompareInputError("the probability of improvement needs at least one run on each side")
    if np.isnan(xa).any() or np.isnan(xb).any():
        raise CompareInputError("the probability of improvement needs values, not NaN")
    if lower_is_better:
        xa, xb = -xa, -xb
    # score[i, j]: how much run i of A beats run j of B (1 better, ½ a tie, 0 worse); -inf == -inf is a tie.
    score = (xa[:, None] > xb[None, :]) + 0.5 * (xa[:, None] == xb[None, :])
    n, m = xa.size, xb.size
    rng = np.random.default_rng(seed)
    count_a = draw_counts(rng, n, resamples)
    count_b = draw_counts(rng, m, resamples)
    # A resample's statistic is the draw-weighted mean of the score matrix: sum_ij ca_i score_ij cb_j / (n m).
    per_resample = np.sum((count_a @ score) * count_b, axis=1) / (n * m)
    alpha = (1 - confidence) / 2
    low, high = np.quantile(per_resample, [alpha, 1 - alpha])
    return Improvement(
        probability=float(score.mean()), low=float(low), high=float(high), n_a=int(n), n_b=int(m)
    )


def draw_counts(rng: np.random.Generator, m: int, resamples: int) -> NDArray[np.int64]:
    """[resamples, m]: how often each of m runs is drawn in each resample of m draws with replacement."""
    idx = rng.integers(0, m, size=(resamples, m))
    counts = np.bincount((idx + m * np.arange(resamples)[:, None]).ravel(), minlength=resamples * m)
    return counts.reshape(resamples, m)


def pair_seed(a_ids: Sequence[int], b_ids: Sequence[int], what: str) -> int:
    """A bootstrap seed for one comparison of two groups that depends only on their runs and what is compared."""
    text = (
        ",".join(str(r) for r in sorted(a_ids)) + "|" + ",".join(str(r) for r in sorted(b_ids)) + "|" + what
    )
    return zlib.crc32(text.encode())


def small_n_warning(n_runs: int, n: NDArray[np.int64]) -> str | None:
    """The warning a group carries when too few seeds back its band (anywhere on the grid), else None."""
    if n_runs <= 1:
        return "a single run: the curve is that run, with no interval"
    present = n[n > 0]
    low = int(present.min()) if present.size else 0
    parts = []
    if n_runs < SMALL_N:
        parts.append(
            f"n = {n_runs} seeds (< {SMALL_N}): the 95% interval is wide and fragile; add seeds before concluding"
        )
    if low < n_runs:
        tail = " (no interval where one run is left)" if low == 1 else ""
        if n_runs >= SMALL_N and low < SMALL_N:
            parts.append(f"n falls to {low} (< {SMALL_N}) where runs end{tail}")
        elif n_runs < SMALL_N:
            parts.append(f"n falls to {low} where runs end{tail}")
    return "; ".join(parts) or None


def group_seed(run_ids: Sequence[int]) -> int:
    """A bootstrap seed that depends only on a group's own runs, so other groups never change its band."""
    return zlib.crc32(",".join(str(r) for r in sorted(run_ids)).encode())


def _pattern_seed(seed: int, rows: NDArray[np.int64]) -> int:
    return zlib.crc32(rows.astype(np.int64).tobytes(), seed & 0xFFFFFFFF)


def _presence_patterns(values: FloatArray) -> list[tuple[NDArray[np.int64], NDArray[np.int64]]]:
    """Group columns by which runs are present: [(row indices, column indices)], skipping empty columns."""
    present = np.isfinite(values)
    if present.size == 0:
        return []
    keys, inverse = np.unique(present.T, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    out = []
    for k, key in enumerate(keys):
        rows = np.flatnonzero(key)
        if rows.size:
            out.append((rows, np.flatnonzero(inverse == k)))
    return out


def _check_confidence(confidence: float) -> None:
    if not 0 < confidence < 1:
        raise CompareInputError(f"confidence must be in (0, 1), got {confidence}")
