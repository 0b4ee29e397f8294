"""Series read for a comparison: many runs' series at once, each compactly, through a cache.

A comparison draws each run on a grid of a few hundred to a few thousand points, so a long series is not read
whole: `prefetch` reads about a budget of its own points from the rollups (the last point of each chunk) plus
its first and last. Every point read is a real logged point, so interpolating between them never leaves the
series' own x range. Reads are cached by the series' summary (count, last step, last wall time), which every
ingest changes: a cached read is never stale.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.metrics.dialect import Sql, raw_cursor
from server.metrics.points import Points, no_points, read_many, read_point
from server.metrics.rollups import ROLLUP_LEVELS, level_shift, read_chunk_ends
from server.models import MetricKey

# A series longer than max(MIN_READ_BUCKETS, READ_FACTOR × the grid) points is read as about that many of its
# own points, taken from the store's rollups (the last point of each chunk), so each grid interval spans
# several of them and interpolation stays within a fraction of a grid interval of the full-resolution curve.
READ_FACTOR = 2
MIN_READ_BUCKETS = 2_000
CACHE_SIZE = 256

Read = tuple[np.ndarray, np.ndarray]  # (xs, values) of one series on one axis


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
    """How many points of a series a comparison on a grid of `points` reads at least (when it has them)."""
    return max(MIN_READ_BUCKETS, READ_FACTOR * points)


def prefetch(
    session: Session,
    wanted: Iterable[tuple[int, str, str, SeriesSummary]],
    points: int,
    *,
    cache: ReadCache = READS,
) -> dict[tuple[int, str, str], Read]:
    """Every (run, key, x) series a comparison needs as (xs, values), read compactly, through the cache.

    `x` is "step" or "wall_time". A series no longer than the budget is read whole, all such series in one
    query. A longer one is read from the rollups: the last point of every chunk of the coarsest level with
    at least the budget of chunks, strided down towards the budget, plus the series' own first and last
    points.
    """
    budget = read_budget(points)
    url = session.get_bind().engine.url
    out: dict[tuple[int, str, str], Read] = {}
    missing: dict[tuple[int, str, str], SeriesSummary] = {}
    for run_id, key, x, summary in wanted:
        hit = cache.get((url, run_id, key, x, budget, summary))
        if hit is not None:
            out[(run_id, key, x)] = hit
        else:
            missing[(run_id, key, x)] = summary
    if not missing:
        return out
    conn = session.connection()
    sql = Sql(conn)
    with raw_cursor(conn) as cursor:
        whole = {s.key_id for s in missing.values() if _plan(s, budget) is None}
        raw = read_many(cursor, sql, sorted(whole))
        for (run_id, key, x), summary in missing.items():
            plan = _plan(summary, budget)
            if plan is None:
                steps, values, walls = raw.get(summary.key_id, no_points())
            else:
                steps, values, walls = _read_strided(cursor, sql, summary, *plan)
            if x == "step":
                got = (steps.astype(np.float64), values)
            else:
                order = np.argsort(walls, kind="stable")
                got = (walls[order], values[order])
            out[(run_id, key, x)] = got
            cache.put((url, run_id, key, x, budget, summary), got)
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


def _read_strided(cursor: Any, sql: Sql, summary: SeriesSummary, level: int, stride: int) -> Points:
    """A long series as the last points of every `stride`-th chunk of a rollup level, with its first and last."""
    assert summary.chunk_shift is not None
    assert summary.last_step is not None
    last_chunk = summary.last_step >> level_shift(summary.chunk_shift, level)
    # The residue of the last chunk, so the series' last point is always among those read.
    rows = read_chunk_ends(cursor, sql, summary.key_id, level, stride, last_chunk % stride)
    rows += read_point(cursor, sql, summary.key_id, summary.first_step)
    if not rows:
        return no_points()
    table = np.array(rows, dtype=np.float64).reshape(len(rows), 3)
    steps = table[:, 0].astype(np.int64)
    # The first point comes last and may also end the first chunk: sort by step and drop the repeat.
    order = np.argsort(steps, kind="stable")
    steps, table = steps[order], table[order]
    keep = np.append(steps[1:] != steps[:-1], True)
    return steps[keep], table[keep, 1], table[keep, 2]
