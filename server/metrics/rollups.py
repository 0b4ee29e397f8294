"""Rollups: chunk summaries of every long series at several resolutions, kept in metric_rollups.

Level L of a series groups its points by `step >> (chunk_shift + LEVEL_BITS * L)`: each level is 4x coarser
than the one below, so a read always finds a level with 8 to 32 chunks per bucket, and a downsampled read of a
million-point series costs a few thousand rows instead of a million. Ingest keeps them up to date: points that
come after everything stored are folded in by the upsert itself (`fold_in`), a batch that rewrites earlier steps recomputes the
range it touched (`rebuild_range`), and a series that just got long enough gets every level at once
(`build_levels`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from sqlalchemy import Connection

from server.metrics.dialect import Sql, copy_binary, insert_many, interleave, nulls, raw_cursor
from server.metrics.points import Points, read_points

ROLLUP_LEVELS = 8
LEVEL_BITS = 2
# A series gets rollups once it is this long; shorter ones are read raw, which is cheaper than any summary.
ROLLUP_MIN_POINTS = 64
# The finest chunk is sized to hold about this many points at the series' typical step spacing.
POINTS_PER_CHUNK = 8
# (series, chunk) pairs per SELECT of stored chunks, well inside every driver's parameter limit.
CHUNKS_PER_SELECT = 300


@dataclass
class Chunks:
    """Summaries of step ranges of series, one row per (series, chunk), sorted by series, chunk and step."""

    key: np.ndarray  # int64 series (metric_keys.id)
    chunk: np.ndarray  # int64 chunk id within its level (for single points: the step)
    n: np.ndarray  # int64 points
    nan_n: np.ndarray  # int64 NaN points among them
    step_hi: np.ndarray  # int64 step of the last point
    vmin: np.ndarray  # float64 smallest non-NaN value (NaN when every value is NaN)
    vmax: np.ndarray  # float64 largest non-NaN value
    last_value: np.ndarray  # float64 value of the last point
    last_wall: np.ndarray  # float64 wall time of the last point
    wall_lo: np.ndarray  # float64 earliest wall time
    wall_hi: np.ndarray  # float64 latest wall time

    FIELDS = (
        "key",
        "chunk",
        "n",
        "nan_n",
        "step_hi",
        "vmin",
        "vmax",
        "last_value",
        "last_wall",
        "wall_lo",
        "wall_hi",
    )
    INT_FIELDS = 5

    @classmethod
    def of_points(cls, key: np.ndarray, steps: np.ndarray, values: np.ndarray, walls: np.ndarray) -> Chunks:
        """Each point as a one-point chunk (sorted by series and step), ready to be regrouped."""
        return cls(
            key=key,
            chunk=steps,
            n=np.ones(steps.size, dtype=np.int64),
            nan_n=np.isnan(values).astype(np.int64),
            step_hi=steps,
            vmin=values,
            vmax=values,
            last_value=values,
            last_wall=walls,
            wall_lo=walls,
            wall_hi=walls,
        )

    @classmethod
    def of_rows(cls, rows: Sequence[Sequence[Any]]) -> Chunks:
        """Chunks from metric_rollups rows selected as ROLLUP_SELECT does (NULL values read as NaN)."""
        if not rows:
            return cls.empty()
        # One C-speed conversion of the whole result; ids and steps are exact in float64 (steps <= MAX_STEP).
        table = np.array(rows, dtype=np.float64).reshape(len(rows), len(cls.FIELDS))
        k = cls.INT_FIELDS
        return cls(
            *(table[:, j].astype(np.int64) for j in range(k)),
            *(np.ascontiguousarray(table[:, j]) for j in range(k, len(cls.FIELDS))),
        )

    @classmethod
    def empty(cls) -> Chunks:
        """No chunks."""
        i, f = np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float64)
        return cls(i, i, i, i, i, f, f, f, f, f, f)

    @classmethod
    def concat(cls, parts: Sequence[Chunks]) -> Chunks:
        """All rows of several chunk sets, in the order given."""
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in cls.FIELDS))

    def __len__(self) -> int:
        return int(self.chunk.size)

    def take(self, index: np.ndarray) -> Chunks:
        """The rows at these positions."""
        return Chunks(*(getattr(self, f)[index] for f in self.FIELDS))

    def regroup(self, parent: np.ndarray) -> Chunks:
        """Merge consecutive rows of the same series that share a parent id (nondecreasing within a series)."""
        if len(self) == 0:
            return Chunks.empty()
        change = np.empty(parent.size, dtype=bool)
        change[:1] = True
        np.not_equal(parent[1:], parent[:-1], out=change[1:])
        change[1:] |= self.key[1:] != self.key[:-1]
        starts = np.flatnonzero(change)
        ends = np.append(starts[1:], parent.size) - 1
        return Chunks(
            key=self.key[starts],
            chunk=parent[starts],
            n=np.add.reduceat(self.n, starts),
            nan_n=np.add.reduceat(self.nan_n, starts),
            step_hi=self.step_hi[ends],
            # fmin/fmax skip NaN unless a whole group is NaN: a NaN never hides the finite extremes.
            vmin=np.fmin.reduceat(self.vmin, starts),
            vmax=np.fmax.reduceat(self.vmax, starts),
            last_value=self.last_value[ends],
            last_wall=self.last_wall[ends],
            wall_lo=np.minimum.reduceat(self.wall_lo, starts),
            wall_hi=np.maximum.reduceat(self.wall_hi, starts),
        )

    def rows(self, level: int) -> list[Any]:
        """metric_rollups rows (key_id, level, chunk, ...) laid end to end for `insert_many`, NaN as None."""
        if len(self) == 0:
            return []
        cols: list[list[Any]] = [getattr(self, f).tolist() for f in self.FIELDS]
        for j in (5, 6, 7):  # vmin, vmax, last_value may be NaN; wall times never are
            cols[j] = nulls(getattr(self, self.FIELDS[j]))
        return interleave([cols[0], [level] * len(self), *cols[1:]])

    def columns(self, level: int) -> list[tuple[np.ndarray, str]]:
        """metric_rollups columns (key_id, level, chunk, ...) with their PostgreSQL types, for `copy_binary`."""
        types = ROLLUP_TYPES[2:]
        return [
            (self.key, ROLLUP_TYPES[0]),
            (np.full(len(self), level, dtype=np.int64), ROLLUP_TYPES[1]),
            *((getattr(self, f), kind) for f, kind in zip(self.FIELDS[1:], types, strict=True)),
        ]


ROLLUP_COLUMNS = "key_id, chunk, n, nan_n, step_hi, vmin, vmax, last_value, last_wall, wall_lo, wall_hi"
ROLLUP_SELECT = f"SELECT {ROLLUP_COLUMNS} FROM metric_rollups "
ROLLUP_TARGET = f"(key_id, level, {ROLLUP_COLUMNS[len('key_id, ') :]})"
ROLLUP_INSERT = f"INSERT INTO metric_rollups {ROLLUP_TARGET}"
# The PostgreSQL types of ROLLUP_TARGET's columns, as a binary COPY must name them exactly.
ROLLUP_TYPES = ("int4", "int2", *["int8"] * 4, *["float8"] * 6)
ROLLUP_CONFLICT = (
    "ON CONFLICT (key_id, level, chunk) DO UPDATE SET "
    "n = excluded.n, nan_n = excluded.nan_n, step_hi = excluded.step_hi, vmin = excluded.vmin, "
    "vmax = excluded.vmax, last_value = excluded.last_value, last_wall = excluded.last_wall, "
    "wall_lo = excluded.wall_lo, wall_hi = excluded.wall_hi"
)
# Folding later points into a stored chunk, in the statement itself (no read of the stored row first): what
# merging two chunk summaries means. The extremes skip NULL (NaN) unless both are, as fmin/fmax do; the new
# rows hold the later points, so the last point and step_hi are theirs.
ROLLUP_MERGE = (
    "ON CONFLICT (key_id, level, chunk) DO UPDATE SET "
    "n = metric_rollups.n + excluded.n, nan_n = metric_rollups.nan_n + excluded.nan_n, "
    "step_hi = excluded.step_hi, "
    "vmin = CASE WHEN metric_rollups.vmin <= excluded.vmin OR excluded.vmin IS NULL "
    "THEN metric_rollups.vmin ELSE excluded.vmin END, "
    "vmax = CASE WHEN metric_rollups.vmax >= excluded.vmax OR excluded.vmax IS NULL "
    "THEN metric_rollups.vmax ELSE excluded.vmax END, "
    "last_value = excluded.last_value, last_wall = excluded.last_wall, "
    "wall_lo = CASE WHEN metric_rollups.wall_lo <= excluded.wall_lo "
    "THEN metric_rollups.wall_lo ELSE excluded.wall_lo END, "
    "wall_hi = CASE WHEN metric_rollups.wall_hi >= excluded.wall_hi "
    "THEN metric_rollups.wall_hi ELSE excluded.wall_hi END"
)
ROLLUP_WIDTH = 12
ROLLUPS_STAGING = (
    "CREATE TEMP TABLE IF NOT EXISTS metric_rollups_in (key_id integer, level smallint, chunk bigint, "
    "n bigint, nan_n bigint, step_hi bigint, vmin double precision, vmax double precision, "
    "last_value double precision, last_wall double precision, wall_lo double precision, "
    "wall_hi double precision) ON COMMIT DELETE ROWS"
)
# Rows per level of a rollup write: (level, that level's chunks).
Levels = list[tuple[int, Chunks]]


class SeriesPoints(Protocol):
    """A series being stored: its id and rollup geometry as stored, and the batch's points of it by step."""

    id: int
    last_step: int | None
    chunk_shift: int | None
    steps: np.ndarray
    values: np.ndarray
    walls: np.ndarray


def group_starts(ids: np.ndarray) -> np.ndarray:
    """Where each run of equal consecutive ids begins."""
    change = np.empty(ids.size, dtype=bool)
    change[:1] = True
    np.not_equal(ids[1:], ids[:-1], out=change[1:])
    return np.flatnonzero(change)


def upsert_rollups(
    cursor: Any, sql: Sql, levels: Levels, *, merge: bool = False, fresh: Sequence[np.ndarray] | None = None
) -> None:
    """Upsert rollup rows, level by level; `merge` folds them into stored chunks (ROLLUP_MERGE) instead of replacing.

    `fresh` marks, level by level, the rows whose chunk cannot be stored yet. SQLite takes every row as
    multi-row VALUES. PostgreSQL takes fresh rows by one binary COPY straight into metric_rollups, and the
    others by a binary COPY into a staging table and one INSERT … ON CONFLICT from it (one statement per
    row there would cost a round of parse, bind and execute each; a multi-row VALUES of even the 80 rows a
    fold-in may merge costs more to bind in Python than the two extra statements).
    """
    conflict = ROLLUP_MERGE if merge else ROLLUP_CONFLICT
    if not sql.format:
        flat = [v for level, chunks in levels for v in chunks.rows(level)]
        insert_many(cursor, sql, ROLLUP_INSERT, conflict, flat, width=ROLLUP_WIDTH)
        return
    marks = fresh if fresh is not None else [np.zeros(len(chunks), dtype=bool) for _, chunks in levels]
    new = [(level, chunks.take(np.flatnonzero(m))) for (level, chunks), m in zip(levels, marks, strict=True)]
    old = [(level, chunks.take(np.flatnonzero(~m))) for (level, chunks), m in zip(levels, marks, strict=True)]
    new_columns = _concat_columns(new)
    if new_columns is not None:
        with cursor.copy(f"COPY metric_rollups {ROLLUP_TARGET} FROM STDIN (FORMAT BINARY)") as copy:
            copy.write(copy_binary(new_columns))
    old_columns = _concat_columns(old)
    if old_columns is not None:
        cursor.execute(ROLLUPS_STAGING)
        with cursor.copy(f"COPY metric_rollups_in {ROLLUP_TARGET} FROM STDIN (FORMAT BINARY)") as copy:
            copy.write(copy_binary(old_columns))
        # Emptied as it is read, in the same statement: the table serves the next upsert of this transaction.
        cursor.execute(
            f"WITH moved AS (DELETE FROM metric_rollups_in RETURNING *) {ROLLUP_INSERT} SELECT * FROM moved {conflict}"
        )


def _concat_columns(levels: Levels) -> list[tuple[np.ndarray, str]] | None:
    """Every level's rows as one set of typed columns for `copy_binary`; None when there are no rows."""
    parts = [chunks.columns(level) for level, chunks in levels if len(chunks)]
    if not parts:
        return None
    return [(np.concatenate([p[j][0] for p in parts]), kind) for j, kind in enumerate(ROLLUP_TYPES)]


def level_shift(chunk_shift: int, level: int) -> int:
    """log2 of the step width of a series' chunks at a rollup level."""
    return chunk_shift + LEVEL_BITS * level


def choose_chunk_shift(steps: np.ndarray) -> int:
    """The finest chunk width (as log2 of steps) that holds about POINTS_PER_CHUNK points at this spacing."""
    gaps = np.diff(steps)
    # The median gap ignores the odd long pause (an evaluation, a restart) that a mean would follow.
    spacing = max(1.0, float(np.median(gaps))) if gaps.size else 1.0
    return math.floor(math.log2(spacing * POINTS_PER_CHUNK))


def level_chunks(points: Chunks, shifts: np.ndarray) -> Levels:
    """Every rollup level of these points alone (sorted by series and step).

    `shifts` gives each point's series chunk_shift (or one shift for all).
    """
    levels: Levels = []
    new = points
    for level in range(ROLLUP_LEVELS):
        new = new.regroup(new.chunk >> (shifts if level == 0 else LEVEL_BITS))
        levels.append((level, new))
    return levels


def build_levels(cursor: Any, sql: Sql, key_id: int, shift: int, points: Points) -> None:
    """Every rollup level of one series from all of its stored points (steps, values, wall times)."""
    steps, values, walls = points
    chunks = Chunks.of_points(np.full(steps.size, key_id, dtype=np.int64), steps, values, walls)
    upsert_rollups(cursor, sql, level_chunks(chunks, np.array([shift])))


def fold_in(cursor: Any, sql: Sql, growing: Sequence[SeriesPoints]) -> None:
    """Fold points that come after everything stored into their series' rollups, all series at once.

    Each level is built from the new points alone, then merged into the stored rows by the upsert itself
    (ROLLUP_MERGE): only a level's first new chunk per series can already exist (it may hold the series'
    previous last points), no stored point is counted twice, and nothing is read first. Every other chunk
    is new, which lets PostgreSQL copy those in without an upsert.
    """
    sizes = [s.steps.size for s in growing]
    key = np.repeat(np.array([s.id for s in growing], dtype=np.int64), sizes)
    points = Chunks.of_points(
        key,
        np.concatenate([s.steps for s in growing]),
        np.concatenate([s.values for s in growing]),
        np.concatenate([s.walls for s in growing]),
    )
    shifts = np.repeat(np.array([s.chunk_shift for s in growing], dtype=np.int64), sizes)
    levels = level_chunks(points, shifts)
    # Per level, the one chunk of each series that may be stored already: the one its last point falls in.
    ids = np.array([s.id for s in growing], dtype=np.int64)
    last = np.array([s.last_step for s in growing], dtype=np.int64)
    shift = np.array([s.chunk_shift for s in growing], dtype=np.int64)
    by_id = np.argsort(ids)
    fresh = []
    for level, chunks in levels:
        row = by_id[np.searchsorted(ids, chunks.key, sorter=by_id)]
        fresh.append(chunks.chunk != last[row] >> (shift[row] + LEVEL_BITS * level))
    upsert_rollups(cursor, sql, levels, merge=True, fresh=fresh)


def rebuild_range(conn: Connection, cursor: Any, sql: Sql, s: SeriesPoints) -> None:
    """Recompute one series' rollups over the step range a batch touched, from the stored points up.

    The slow path, for batches that overwrite or fill in earlier steps (a retry, a resumed run): an
    overwrite can lower a chunk's maximum, so stored summaries are recomputed rather than merged.
    """
    assert s.chunk_shift is not None
    shift = s.chunk_shift
    lo, hi = int(s.steps[0]) >> shift, int(s.steps[-1]) >> shift
    steps, values, walls = read_points(conn, s.id, lo << shift, ((hi + 1) << shift) - 1)
    points = Chunks.of_points(np.full(steps.size, s.id, dtype=np.int64), steps, values, walls)
    upsert_rollups(cursor, sql, [(0, points.regroup(steps >> shift))])
    for level in range(1, ROLLUP_LEVELS):
        lo, hi = lo >> LEVEL_BITS, hi >> LEVEL_BITS
        cursor.execute(
            sql.q(ROLLUP_SELECT + "WHERE key_id = ? AND level = ? AND chunk BETWEEN ? AND ? ORDER BY chunk"),
            (s.id, level - 1, lo << LEVEL_BITS, ((hi + 1) << LEVEL_BITS) - 1),
        )
        children = Chunks.of_rows(cursor.fetchall())
        upsert_rollups(cursor, sql, [(level, children.regroup(children.chunk >> LEVEL_BITS))])


def top_chunks(conn: Connection, sql: Sql, key_id: int) -> Chunks:
    """The coarsest rollup level of a series (a handful of rows), in chunk order."""
    return Chunks.of_rows(
        conn.exec_driver_sql(
            sql.q(ROLLUP_SELECT + "WHERE key_id = ? AND level = ? ORDER BY chunk"),
            (key_id, ROLLUP_LEVELS - 1),
        ).all()
    )


def read_level(conn: Connection, key_id: int, level: int) -> Chunks:
    """Every chunk of one rollup level of a series, in chunk order (wall_lo/wall_hi not read: see wall_range)."""
    sql = Sql(conn)
    with raw_cursor(conn) as cursor:
        # Only the columns a read draws: fetching is most of the cost of a read, and it grows with columns.
        cursor.execute(
            sql.q(
                "SELECT chunk, n, nan_n, step_hi, vmin, vmax, last_value, last_wall FROM metric_rollups "
                "WHERE key_id = ? AND level = ? ORDER BY chunk"
            ),
            (key_id, level),
        )
        rows = cursor.fetchall()
    if not rows:
        return Chunks.empty()
    table = np.array(rows, dtype=np.float64).reshape(len(rows), 8)
    last_wall = np.ascontiguousarray(table[:, 7])
    return Chunks(
        key=np.zeros(len(rows), dtype=np.int64),
        chunk=table[:, 0].astype(np.int64),
        n=table[:, 1].astype(np.int64),
        nan_n=table[:, 2].astype(np.int64),
        step_hi=table[:, 3].astype(np.int64),
        vmin=np.ascontiguousarray(table[:, 4]),
        vmax=np.ascontiguousarray(table[:, 5]),
        last_value=np.ascontiguousarray(table[:, 6]),
        last_wall=last_wall,
        wall_lo=last_wall,
        wall_hi=last_wall,
    )


def wall_range(conn: Connection, key_id: int) -> tuple[float, float]:
    """The earliest and latest wall time of a series with rollups, from its coarsest level (a few rows)."""
    row = conn.exec_driver_sql(
        Sql(conn).q("SELECT min(wall_lo), max(wall_hi) FROM metric_rollups WHERE key_id = ? AND level = ?"),
        (key_id, ROLLUP_LEVELS - 1),
    ).one()
    return float(row[0]), float(row[1])


def read_chunk_ends(
    cursor: Any, sql: Sql, key_id: int, level: int, stride: int, residue: int, *, wall: bool = True
) -> list[Any]:
    """(step, value[, wall time]) of the last point of every chunk of a level whose id is `residue` mod `stride`.

    The wall time is read only when asked for: a comparison on steps or training time has no use for it,
    and on SQLite each column fetched costs about a fifth of what fetching the row itself does.
    """
    columns = "step_hi, last_value, last_wall" if wall else "step_hi, last_value"
    cursor.execute(
        sql.q(
            f"SELECT {columns} FROM metric_rollups WHERE key_id = ? AND level = ? AND chunk % ? = ? "
            "ORDER BY chunk"
        ),
        (key_id, level, stride, residue),
    )
    return list(cursor.fetchall())
