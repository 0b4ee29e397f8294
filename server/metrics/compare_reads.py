"""Series read for a comparison: many runs' series at once, each compactly, through a cache.

A comparison draws each run on a grid of a few hundred to a few thousand points, so a long series is not read
whole: `prefetch` reads about a budget of its own points from the rollups (the last point of each chunk) plus
its first and last. Every point read is a real logged point, so interpolating between them never leaves the
series' own x range. Reads are cached by the series' summary (count, last step, last wall time), which every
ingest changes: a cached read is never stale.

Two budgets. The compared metric is read at `read_budget` points (at least twice the grid), so every grid
interval spans several of its own points. The clock series that place it on the training-time axis
(time/rollout_time and time/update_time, cumulative seconds) are read at `clock_read_budget` points (at least
the grid): they only say where along x each metric point lies, and a clock is close to linear in step, so
between two clock points read about a grid interval apart, interpolation is off only by how far the clock
strays from a straight line there. Reading them at the metric's budget made a cold train-time comparison cost
about three step comparisons.
"""

from __future__ import annotations

import bisect
import itertools
import threading
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.metrics.dialect import Sql, raw_cursor
from server.metrics.points import Points, no_points, read_many
from server.metrics.rollups import CHUNKS_PER_SELECT, ROLLUP_LEVELS, level_shift, read_chunk_ends
from server.models import MetricKey

# A series longer than max(MIN_READ_BUCKETS, READ_FACTOR × the grid) points is read as about that many of its
# own points, taken from the store's rollups (the last point of each chunk), so each grid interval spans
# several of them and interpolation stays within a fraction of a grid interval of the full-resolution curve.
READ_FACTOR = 2
MIN_READ_BUCKETS = 2_000
# The clock series of the training-time axis are read at max(MIN_CLOCK_READ_BUCKETS, the grid) points: at
# least one per grid interval (see the module docstring).
MIN_CLOCK_READ_BUCKETS = 1_000
CACHE_SIZE = 256

Read = tuple[np.ndarray, np.ndarray]  # (xs, values) of one series on one axis


class SeriesRead(NamedTuple):
    """One series a comparison reads: a run's key against x ("step" or "wall_time"), at about `budget` points."""

    run_id: int
    key: str
    x: str
    budget: int


@dataclass(frozen=True)
class SeriesSummary:
    """A series as metric_keys describes it: enough to pick what to read, and a cache key every ingest changes."""

    count: int
    last_step: int | None
    last_wall_time: float | None
    key_id: int = 0
    first_step: int | None = None
    chunk_shift: int | None = None


class ReadCache:
    """Series reads by (database, run, key, axis, budget, summary), least recently used dropped first."""

    def __init__(self, size: int = CACHE_SIZE) -> None:
        self.size = size
        self._lock = threading.Lock()
        self._reads: OrderedDict[tuple[Any, ...], Read] = OrderedDict()

    def get(self, ident: tuple[Any, ...]) -> Read | None:
        """The cached read, or None."""
        with self._lock:
            hit = self._reads.get(ident)
            if hit is not None:
                self._reads.move_to_end(ident)
            return hit

    def put(self, ident: tuple[Any, ...], read: Read) -> None:
        """Remember a read."""
        with self._lock:
            self._reads[ident] = read
            while len(self._reads) > self.size:
                self._reads.popitem(last=False)

    def clear(self) -> None:
        """Forget every read (a benchmark's cold start)."""
        with self._lock:
            self._reads.clear()


# One per process: its keys name the database, and a read is only ever reused for the same summary.
READS = ReadCache()


def series_summaries(
    session: Session, run_ids: Sequence[int], keys: Sequence[str]
) -> dict[tuple[int, str], SeriesSummary]:
    """Each (run, key) series' size and last point, from the store's per-series summary (empty ones left out)."""
    if not run_ids:
        return {}
    rows = session.execute(
        select(
            MetricKey.run_id,
            MetricKey.key,
            MetricKey.count,
            MetricKey.last_step,
            MetricKey.last_wall_time,
            MetricKey.id,
            MetricKey.first_step,
            MetricKey.chunk_shift,
        ).where(MetricKey.run_id.in_(run_ids), MetricKey.key.in_(keys))
    ).all()
    return {
        (rid, key): SeriesSummary(int(count), last, wall, key_id, first, shift)
        for rid, key, count, last, wall, key_id, first, shift in rows
        if count
    }


def known_keys(session: Session, run_ids: Sequence[int]) -> set[str]:
    """Every metric name any of these runs has logged."""
    return set(session.scalars(select(MetricKey.key).where(MetricKey.run_id.in_(run_ids)).distinct()))


def read_budget(points: int) -> int:
    """How many points of a compared metric a grid of `points` reads at least (when it has them)."""
    return max(MIN_READ_BUCKETS, READ_FACTOR * points)


def clock_read_budget(points: int) -> int:
    """How many points of a training-time clock series a grid of `points` reads at least (when it has them)."""
    return max(MIN_CLOCK_READ_BUCKETS, points)


def prefetch(
    session: Session,
    wanted: Iterable[tuple[SeriesRead, SeriesSummary]],
    *,
    cache: ReadCache = READS,
) -> dict[SeriesRead, Read]:
    """Every series a comparison needs as (xs, values), read compactly, through the cache.

    A series no longer than its budget is read whole, all such series in one query. A longer one is read from
    the rollups: the last point of every chunk of the coarsest level with at least the budget of chunks,
    strided down towards the budget, plus the series' own first point (the last is a chunk's last).
    """
    # The database's URL as text, once: hashing a URL object renders it anew on every cache look-up.
    url = str(session.get_bind().engine.url)
    out: dict[SeriesRead, Read] = {}
    missing: dict[SeriesRead, SeriesSummary] = {}
    for want, summary in wanted:
        hit = cache.get((url, *want, summary))
        if hit is not None:
            out[want] = hit
        else:
            missing[want] = summary
    if not missing:
        return out
    plans = {want: _plan(summary, want.budget) for want, summary in missing.items()}
    conn = session.connection()
    sql = Sql(conn)
    with raw_cursor(conn) as cursor:
        raw = read_many(cursor, sql, sorted({s.key_id for w, s in missing.items() if plans[w] is None}))
        long = [(s, plan, w.x == "wall_time") for w, s in missing.items() if (plan := plans[w]) is not None]
        strided = _read_strided(cursor, sql, long)
    for want, summary in missing.items():
        plan = plans[want]
        if plan is None:
            steps, values, walls = raw.get(summary.key_id, no_points())
        else:
            steps, values, walls = strided[(summary.key_id, *plan, want.x == "wall_time")]
        if want.x == "step":
            got = (steps.astype(np.float64), values)
        else:
            order = np.argsort(walls, kind="stable")
            got = (walls[order], values[order])
        out[want] = got
        cache.put((url, *want, summary), got)
    return out


def _plan(summary: SeriesSummary, budget: int) -> tuple[int, int] | None:
    """(rollup level, stride in chunks) that gives a series at least `budget` points, or None to read it whole."""
    first, last, shift = summary.first_step, summary.last_step, summary.chunk_shift
    if summary.count <= budget or shift is None or first is None or last is None:
        return None
    for level in range(ROLLUP_LEVELS - 1, -1, -1):
        width_shift = level_shift(shift, level)
        chunks = min(summary.count, (last >> width_shift) - (first >> width_shift) + 1)
        if chunks >= budget:
            return level, max(1, chunks // budget)
    return None


def _read_strided(
    cursor: Any, sql: Sql, series: Sequence[tuple[SeriesSummary, tuple[int, int], bool]]
) -> dict[tuple[int, int, int, bool], Points]:
    """Long series as the last points of every `stride`-th chunk of a rollup level, with their first points.

    `series` is (summary, (level, stride), with wall times); the answer is keyed by (key_id, level, stride,
    with wall times). Without wall times the wall column is NaN (it is not read).
    """
    out: dict[tuple[int, int, int, bool], Points] = {}
    if not series:
        return out
    firsts = _read_first_points(cursor, sql, {(s.key_id, s.first_step) for s, _, _ in series})
    for summary, (level, stride), wall in series:
        ident = (summary.key_id, level, stride, wall)
        if ident in out:
            continue
        assert summary.chunk_shift is not None
        assert summary.last_step is not None
        last_chunk = summary.last_step >> level_shift(summary.chunk_shift, level)
        # The residue of the last chunk, so the series' last point is always among those read.
        rows = read_chunk_ends(cursor, sql, summary.key_id, level, stride, last_chunk % stride, wall=wall)
        width = 3 if wall else 2
        first = firsts.get(summary.key_id)
        if first is not None:
            _put_first(rows, tuple(first[:width]))
        table = _table(rows, width)
        if not len(table):
            out[ident] = no_points()
            continue
        walls = table[:, 2] if wall else np.full(len(table), np.nan)
        out[ident] = (table[:, 0].astype(np.int64), np.ascontiguousarray(table[:, 1]), walls)
    return out


def _put_first(rows: list[Any], first: tuple[Any, ...]) -> None:
    """Put a series' first point among its chunks' last points (in chunk order, so in step order).

    It goes before them, or in place of the first chunk's last point when it is that same point.
    """
    at = bisect.bisect_left([row[0] for row in rows], first[0]) if rows and first[0] > rows[0][0] else 0
    if at < len(rows) and rows[at][0] == first[0]:
        rows[at] = first
    else:
        rows.insert(at, first)


def _read_first_points(cursor: Any, sql: Sql, wanted: Iterable[tuple[int, int | None]]) -> dict[int, Any]:
    """The (step, value, wall_time) row of each series' point at a step, a few queries for all, by key_id."""
    pairs = sorted((key_id, step) for key_id, step in wanted if step is not None)
    out: dict[int, Any] = {}
    for start in range(0, len(pairs), CHUNKS_PER_SELECT):
        part = pairs[start : start + CHUNKS_PER_SELECT]
        terms = " OR ".join(["(key_id = ? AND step = ?)"] * len(part))
        cursor.execute(
            sql.q(f"SELECT key_id, step, value, wall_time FROM metric_points WHERE {terms}"),
            tuple(v for pair in part for v in pair),
        )
        for key_id, *row in cursor.fetchall():
            out[int(key_id)] = tuple(row)
    return out


def _table(rows: Sequence[Sequence[Any]], width: int) -> np.ndarray:
    """Rows of numbers as a float64 table of `width` columns, NULL (how NaN is stored) read as NaN."""
    if not rows:
        return np.zeros((0, width), dtype=np.float64)
    try:
        # One pass over the values: cheaper than np.array's nested-sequence conversion. numpy 2 reads None as
        # NaN here too; numpy 1.26 refuses it, and then np.array does the conversion.
        flat = np.fromiter(itertools.chain.from_iterable(rows), dtype=np.float64, count=len(rows) * width)
    except TypeError:
        return np.array(rows, dtype=np.float64).reshape(len(rows), width)
    return flat.reshape(len(rows), width)
