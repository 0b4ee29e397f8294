"""Thinning: a series' raw points cut down to what its finest rollup chunks record, for metric retention.

Each level-0 rollup chunk of a series (about 8 to 16 points) summarises its points as a count, a NaN count, the
smallest and largest value and the last point. Thinning keeps, of each chunk's points, only those that carry
that summary: the point with the smallest value, the one with the largest (a one-step spike is one of them)
and the last point, plus the series' first point (Compare starts a long series there). The rollups are not
touched, so every read through them (any bucket a chunk fits in, on the step or the wall-time axis) is the
same after as before, and the series is marked `thinned` so that its reads always go through them: a raw
read would see the kept points only (what an export then gives).

Points are read and rewritten a window of whole chunks at a time (`thin_window`), so thinning a long series
never holds all of it in memory, and the caller can give each window its own short write transaction.
Thinning kept points again keeps the same points: a pass that stopped midway is simply run again.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import Connection

from server.metrics.dialect import Sql, insert_many, interleave, nulls, raw_cursor
from server.metrics.points import POINT_CONFLICT, POINT_INSERT
from server.metrics.rollups import group_starts

# Points read per window: a few megabytes of rows, and one short statement pair per window.
WINDOW_POINTS = 50_000


@dataclass
class Window:
    """What thinning one window of a series did: its points before and after, and where the next starts."""

    before: int
    after: int
    next_start: int | None


def keep_mask(steps: np.ndarray, values: np.ndarray, shift: int) -> np.ndarray:
    """Which of these points (sorted by step) carry their level-0 chunk's summary: its min, max and last point.

    NaN sorts after every number, so a chunk's smallest and largest are its smallest and largest non-NaN
    values when it has any (its NaN count is in the rollup, and a NaN last point is kept as the last).
    """
    keep = np.zeros(steps.size, dtype=bool)
    if steps.size == 0:
        return keep
    chunk = steps >> shift
    starts = group_starts(chunk)
    ends = np.append(starts[1:], chunk.size) - 1
    keep[ends] = True
    # lexsort is stable and sorts by its last key first: within a chunk, by value (NaN last), then by step.
    keep[np.lexsort((values, chunk))[starts]] = True
    keep[np.lexsort((-values, chunk))[starts]] = True
    return keep


def thin_window(conn: Connection, key_id: int, shift: int, first_step: int, start: int) -> Window:
    """Thin the series' points from step `start` on, a window of whole chunks (see the module docstring).

    `first_step` is the series' first step (its point is always kept); the answer says where the next
    window starts, None after the last.
    """
    sql = Sql(conn)
    with raw_cursor(conn) as cursor:
        cursor.execute(
            sql.q(
                "SELECT step, value, wall_time FROM metric_points WHERE key_id = ? AND step >= ? "
                "ORDER BY step LIMIT ?"
            ),
            (key_id, start, WINDOW_POINTS + 1),
        )
        rows = cursor.fetchall()
        if not rows:
            return Window(before=0, after=0, next_start=None)
        table = np.array(rows, dtype=np.float64).reshape(len(rows), 3)
        steps = table[:, 0].astype(np.int64)
        done = len(rows) <= WINDOW_POINTS
        if not done:
            # Stop before the last chunk read: it may go on past the window, and is the next one's start.
            whole = steps >> shift < int(steps[-1]) >> shift
            if whole.any():
                table, steps = table[whole], steps[whole]
            else:
                # One chunk holds more than a window (a series logged far denser than its chunk width):
                # that whole chunk is read and thinned at once.
                table, steps, done = _whole_chunk(cursor, sql, key_id, int(steps[0]), shift)
        keep = keep_mask(steps, table[:, 1], shift)
        keep[0] |= int(steps[0]) == first_step
        if not keep.all():
            _rewrite(cursor, sql, key_id, int(steps[0]), int(steps[-1]), table[keep], steps[keep])
    return Window(
        before=int(steps.size), after=int(keep.sum()), next_start=None if done else int(steps[-1]) + 1
    )


def _whole_chunk(
    cursor: Any, sql: Sql, key_id: int, start: int, shift: int
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Every point of the chunk that starts at or after `start`, and whether it is the series' last chunk."""
    chunk = start >> shift
    cursor.execute(
        sql.q(
            "SELECT step, value, wall_time FROM metric_points WHERE key_id = ? AND step BETWEEN ? AND ? "
            "ORDER BY step"
        ),
        (key_id, start, ((chunk + 1) << shift) - 1),
    )
    table = np.array(cursor.fetchall(), dtype=np.float64).reshape(-1, 3)
    cursor.execute(
        sql.q("SELECT 1 FROM metric_points WHERE key_id = ? AND step >= ? LIMIT 1"),
        (key_id, (chunk + 1) << shift),
    )
    return table, table[:, 0].astype(np.int64), cursor.fetchone() is None


def _rewrite(
    cursor: Any, sql: Sql, key_id: int, lo: int, hi: int, kept: np.ndarray, steps: np.ndarray
) -> None:
    """Replace a series' points with lo <= step <= hi by the kept ones (rows of step, value, wall time)."""
    cursor.execute(
        sql.q("DELETE FROM metric_points WHERE key_id = ? AND step BETWEEN ? AND ?"), (key_id, lo, hi)
    )
    columns = [[key_id] * steps.size, steps.tolist(), kept[:, 2].tolist(), nulls(kept[:, 1])]
    insert_many(cursor, sql, POINT_INSERT, POINT_CONFLICT, interleave(columns))
