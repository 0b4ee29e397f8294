"""Series reads: one metric as raw points or downsampled into min/max/last buckets, keys, latest values.

Downsampling splits the x range into at most `max_points` buckets and keeps each bucket's smallest and
largest value (so a one-step spike survives) and its last point (so the line ends where the series ends).
A long series is answered from the rollups ingest maintains (`metric_rollups`): on the step axis buckets are
aligned to whole rollup chunks, so the answer is exact while reading some 4 to 16 rows per bucket instead of
every point. On the wall-time axis a chunk falls in the bucket of its last point, so a bucket edge is blurred
by at most one chunk (a quarter of a bucket or less).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, get_args

import numpy as np
from sqlalchemy import Connection, select
from sqlalchemy.orm import Session

from server.errors import InvalidInputError, NotFoundError
from server.metrics.batch import MAX_STEP
from server.metrics.points import read_points
from server.metrics.rollups import ROLLUP_LEVELS, Chunks, level_shift, read_level, wall_range
from server.models import MetricKey, Run
from server.nonfinite import spell_column

# The x axes a series is read on, here and in Compare: steps, training time (below) or clock time.
XAxis = Literal["step", "train_time", "wall_time"]
X_AXES: tuple[str, ...] = get_args(XAxis)
# The training-time axis: cumulative seconds spent collecting experience plus updating (evaluation excluded).
TRAIN_TIME_KEYS = ("time/rollout_time", "time/update_time")
MAX_BUCKETS = 100_000
# Up to this many points a series is read raw and bucketed exactly; that is cheaper than any rollup read.
RAW_READ_LIMIT = 20_000
# A rollup level serves a read only if every bucket spans at least this many of its chunks.
# Fewer would blur wall-time bucket edges more; more would read more rows (each level is 4x finer).
CHUNKS_PER_BUCKET = 4


@dataclass
class Buckets:
    """A series as chart columns: one entry per bucket (or per point when not downsampled)."""

    x: np.ndarray  # x of the bucket's last point
    step: np.ndarray  # step of the bucket's last point
    wall_time: np.ndarray  # wall time of the bucket's last point
    min: np.ndarray  # smallest non-NaN value in the bucket (NaN if all are NaN)
    max: np.ndarray  # largest non-NaN value
    last: np.ndarray  # value of the bucket's last point
    count: np.ndarray  # points in the bucket
    nan: np.ndarray  # NaN points among them

    def columns(self) -> dict[str, list[Any]]:
        """JSON-ready columns; NaN and the infinities as the strings the API uses."""
        return {
            "x": spell_column(self.x),
            "step": self.step.astype(np.int64).tolist(),
            "wall_time": spell_column(self.wall_time),
            "min": spell_column(self.min),
            "max": spell_column(self.max),
            "last": spell_column(self.last),
            "count": self.count.astype(np.int64).tolist(),
            "nan": self.nan.astype(np.int64).tolist(),
        }

    @classmethod
    def of_chunks(cls, chunks: Chunks, x: np.ndarray) -> Buckets:
        """Buckets from chunk rows (one per bucket) and each bucket's x."""
        return cls(
            x=x,
            step=chunks.step_hi,
            wall_time=chunks.last_wall,
            min=chunks.vmin,
            max=chunks.vmax,
            last=chunks.last_value,
            count=chunks.n,
            nan=chunks.nan_n,
        )


# -- lookups ------------------------------------------------------------------------------------------


def _require_run(session: Session, run_id: int) -> None:
    """Raise NotFoundError unless the run exists."""
    if session.scalar(select(Run.id).where(Run.id == run_id)) is None:
        raise NotFoundError("run", run_id)


def find_key(session: Session, run_id: int, key: str) -> MetricKey | None:
    """A run's series row by name, or None."""
    return session.scalar(select(MetricKey).where(MetricKey.run_id == run_id, MetricKey.key == key))


def list_keys(session: Session, *, run_id: int) -> list[dict[str, Any]]:
    """Every series of a run with its summary, sorted by name; NotFoundError for an unknown run."""
    _require_run(session, run_id)
    rows = session.scalars(select(MetricKey).where(MetricKey.run_id == run_id).order_by(MetricKey.key)).all()
    return [
        {
            "key": row.key,
            "count": row.count,
            "nan_count": row.nan_count,
            "first_step": row.first_step,
            "last_step": row.last_step,
            # NULL is how NaN is stored; a series with points always has a last value.
            "last_value": math.nan if row.last_value is None else row.last_value,
            "last_wall_time": row.last_wall_time,
            "min": row.min_value,
            "max": row.max_value,
        }
        for row in rows
    ]


def latest_values(
    session: Session, run_ids: list[int], keys: list[str] | None = None
) -> dict[int, dict[str, float]]:
    """The last value of each series (or of the named ones) of each run: {run_id: {key: value}}."""
    out: dict[int, dict[str, float]] = {int(r): {} for r in run_ids}
    if not out:
        return out
    query = select(MetricKey.run_id, MetricKey.key, MetricKey.last_value).where(
        MetricKey.run_id.in_(list(out))
    )
    if keys is not None:
        if not keys:
            return out
        query = query.where(MetricKey.key.in_(list(keys)))
    for run_id, key, value in session.execute(query):
        out[run_id][key] = math.nan if value is None else float(value)
    return out


# -- reads --------------------------------------------------------------------------------------------


def series_view(
    session: Session, *, run_id: int, key: str, x: str = "step", max_points: int | None = None
) -> dict[str, Any]:
    """The JSON answer of GET /api/runs/{id}/metrics: one series, downsampled when max_points is given."""
    _check_read_args(x, max_points)
    _require_run(session, run_id)
    row = find_key(session, run_id, key)
    if row is None:
        raise NotFoundError("metric", f"{key!r} of run {run_id}")
    if x == "train_time":
        xs, steps, walls, values = _on_train_time(session, row)
        buckets = _bucket_points(xs, steps, walls, values, max_points, axis="train_time")
        n_raw = int(steps.size)
    else:
        buckets = downsample(session, row, x=x, max_points=max_points)
        n_raw = row.count
    return {
        "run_id": run_id,
        "key": key,
        "x": x,
        "points": n_raw,
        "downsampled": bool(buckets.count.size and int(buckets.count.max()) > 1),
        "max_points": max_points,
        "buckets": buckets.columns(),
    }


def _check_read_args(x: str, max_points: int | None) -> None:
    """Refuse an unknown x axis or a bucket count out of range."""
    if x not in X_AXES:
        raise InvalidInputError(f"x must be one of {', '.join(X_AXES)}, got {x!r}", loc=("query", "x"))
    if max_points is not None and not 1 <= max_points <= MAX_BUCKETS:
        raise InvalidInputError(
            f"max_points must be between 1 and {MAX_BUCKETS}, got {max_points}", loc=("query", "max_points")
        )


def read_series(
    session: Session, run_id: int, key: str, x: str = "step", max_points: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """One series as (xs, values) arrays, x-sorted; downsampled to bucket (x, last) with max_points; empty if absent."""
    _check_read_args(x, max_points)
    row = find_key(session, run_id, key)
    if row is None:
        return np.zeros(0, dtype=np.int64 if x == "step" else np.float64), np.zeros(0, dtype=np.float64)
    if x == "train_time":
        xs, steps, walls, values = _on_train_time(session, row)
        if max_points is None:
            return xs, values
        b = _bucket_points(xs, steps, walls, values, max_points, axis="train_time")
        return b.x, b.last
    if max_points is None:
        steps, values, walls = read_points(session.connection(), row.id, 0, MAX_STEP)
        if x == "step":
            return steps, values
        order = np.argsort(walls, kind="stable")
        return walls[order], values[order]
    b = downsample(session, row, x=x, max_points=max_points)
    return (b.step if x == "step" else b.x), b.last


def read_series_on(
    session: Session, run_id: int, key: str, x_key: str | Sequence[str]
) -> tuple[np.ndarray, np.ndarray]:
    """A series against another series' values at the same steps (the sum of several, e.g. train time).

    Each x series is linearly interpolated by step between its own points and never extrapolated, so only
    points that fall inside every x series' step range (with finite x) come back, in step order.
    """
    row = find_key(session, run_id, key)
    if row is None:
        return np.zeros(0, dtype=np.float64), np.zeros(0, dtype=np.float64)
    steps, values, _walls = read_points(session.connection(), row.id, 0, MAX_STEP)
    xs, keep = _axis_at(session, run_id, [x_key] if isinstance(x_key, str) else list(x_key), steps)
    return xs[keep], values[keep]


def _axis_at(
    session: Session, run_id: int, x_keys: list[str], steps: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The sum of the x series at these steps, and a mask of the steps where every x series is defined."""
    total = np.zeros(steps.size, dtype=np.float64)
    keep = np.ones(steps.size, dtype=bool)
    for name in x_keys:
        x_row = find_key(session, run_id, name)
        if x_row is None:
            return total, np.zeros(steps.size, dtype=bool)
        xs_steps, xs_values, _ = read_points(session.connection(), x_row.id, 0, MAX_STEP)
        finite = np.isfinite(xs_values)
        xs_steps, xs_values = xs_steps[finite], xs_values[finite]
        if xs_steps.size == 0:
            return total, np.zeros(steps.size, dtype=bool)
        total += np.interp(steps, xs_steps, xs_values)
        keep &= (steps >= xs_steps[0]) & (steps <= xs_steps[-1])
    return total, keep


def _on_train_time(session: Session, row: MetricKey) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A series' points on the training-time axis: (train seconds, steps, wall times, values), in step order."""
    steps, values, walls = read_points(session.connection(), row.id, 0, MAX_STEP)
    xs, keep = _axis_at(session, row.run_id, list(TRAIN_TIME_KEYS), steps)
    return xs[keep], steps[keep], walls[keep], values[keep]


def downsample(
    session: Session, row: MetricKey, *, x: str = "step", max_points: int | None = None
) -> Buckets:
    """A stored series on the step or wall-time axis, in at most max_points buckets (every point if None).

    A series thinned by retention is always read through its rollups: its raw points are only its chunks'
    extremes and last points, and its finest chunks (8 to 16 points each) are the most it can be read at.
    """
    conn = session.connection()
    n, shift = row.count, row.chunk_shift
    if n == 0 or row.first_step is None or row.last_step is None:
        return _bucket_points(*_empty_points(), None, axis=x)
    short = max_points is None or n <= max_points or n <= RAW_READ_LIMIT
    if shift is None or (short and not row.thinned):
        return _raw_buckets(conn, row.id, x, max_points)
    level = None if max_points is None else _read_level(shift, row.first_step, row.last_step, max_points)
    if level is None and not row.thinned:
        return _raw_buckets(conn, row.id, x, max_points)
    chunks = read_level(conn, row.id, 0 if level is None else level)
    if max_points is None:
        if x != "step":
            chunks = chunks.take(np.lexsort((chunks.step_hi, chunks.last_wall)))
        return Buckets.of_chunks(chunks, chunks.step_hi if x == "step" else chunks.last_wall)
    if x == "step":
        width = 1 << level_shift(shift, 0 if level is None else level)
        origin, bucket_width = _step_buckets(row.first_step, row.last_step, max_points, align=width)
        bucket = (chunks.chunk * width - origin) // bucket_width
        grouped = chunks.regroup(bucket)
        return Buckets.of_chunks(grouped, grouped.step_hi)
    lo, hi = wall_range(conn, row.id)
    bucket = _wall_bucket(chunks.last_wall, lo, hi, max_points)
    order = np.lexsort((chunks.last_wall, bucket))
    grouped = chunks.take(order).regroup(bucket[order])
    return Buckets.of_chunks(grouped, grouped.last_wall)


def _raw_buckets(conn: Connection, key_id: int, x: str, max_points: int | None) -> Buckets:
    """A series read from its stored points and bucketed exactly."""
    steps, values, walls = read_points(conn, key_id, 0, MAX_STEP)
    return _bucket_points(steps if x == "step" else walls, steps, walls, values, max_points, axis=x)


def _empty_points() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """No points: (xs, steps, walls, values)."""
    f = np.zeros(0, dtype=np.float64)
    return f, np.zeros(0, dtype=np.int64), f, f


def _read_level(shift: int, first: int, last: int, max_points: int) -> int | None:
    """The coarsest rollup level with at least CHUNKS_PER_BUCKET chunks per bucket, or None if none has."""
    for level in range(ROLLUP_LEVELS - 1, -1, -1):
        width = 1 << level_shift(shift, level)
        origin = (first // width) * width
        if width * CHUNKS_PER_BUCKET <= math.ceil((last - origin + 1) / max_points):
            return level
    return None


def _step_buckets(first: int, last: int, max_points: int, *, align: int = 1) -> tuple[int, int]:
    """Origin and width of at most max_points step buckets covering [first, last], both multiples of `align`."""
    origin = (first // align) * align
    width = math.ceil((last - origin + 1) / max_points)
    return origin, math.ceil(width / align) * align


def _wall_bucket(walls: np.ndarray, lo: float, hi: float, max_points: int) -> np.ndarray:
    """The bucket of each wall time among max_points equal buckets over [lo, hi]."""
    if hi <= lo:
        return np.zeros(walls.size, dtype=np.int64)
    raw = np.floor((walls - lo) / (hi - lo) * max_points).astype(np.int64)
    return np.clip(raw, 0, max_points - 1)


def _bucket_points(
    xs: np.ndarray,
    steps: np.ndarray,
    walls: np.ndarray,
    values: np.ndarray,
    max_points: int | None,
    *,
    axis: str,
) -> Buckets:
    """Raw points into buckets along their x (exact): one bucket per point when they already fit."""
    points = Chunks.of_points(np.zeros(steps.size, dtype=np.int64), steps, values, walls)
    if axis != "step":
        order = np.lexsort((steps, xs))
        points, xs = points.take(order), xs[order]
    if max_points is None or steps.size <= max_points:
        return Buckets.of_chunks(points, xs)
    if axis == "step":
        origin, width = _step_buckets(int(steps[0]), int(steps[-1]), max_points)
        bucket = (steps - origin) // width
    else:
        bucket = _wall_bucket(xs, float(xs[0]), float(xs[-1]), max_points)
    grouped = points.regroup(bucket)
    ends = np.append(np.flatnonzero(np.diff(bucket)), bucket.size - 1)
    return Buckets.of_chunks(grouped, xs[ends])
