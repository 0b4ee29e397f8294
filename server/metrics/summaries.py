"""The metric_keys table: one row per series, its summary kept up to date by every stored batch.

A summary is the series' count, NaN count, first and last step, last value and wall time, extremes and
rollup geometry (`chunk_shift`). Reads choose what to read from it, and it is what makes a series' list or
its latest value cost one row. Kept three ways: folded in from the batch alone when it only appends, from
the stored points while the series is short, from the coarsest rollup level once it is long.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import Connection

from server.metrics.batch import MAX_STEP
from server.metrics.dialect import Sql, raw_cursor
from server.metrics.points import KEYS_PER_READ, lowest_step, read_points
from server.metrics.rollups import top_chunks

SERIES_FIELDS = "id, key, count, nan_count, first_step, last_step, last_value, last_wall_time, min_value, max_value, chunk_shift"
SUMMARY_UPDATE = (
    "UPDATE metric_keys SET count = ?, nan_count = ?, first_step = ?, last_step = ?, last_value = ?, "
    "last_wall_time = ?, min_value = ?, max_value = ?, chunk_shift = ? WHERE id = ?"
)


@dataclass
class SeriesUpdate:
    """One metric_keys row as ingest needs it, plus this batch's points of that series (sorted by step)."""

    id: int
    key: str
    count: int
    nan_count: int
    first_step: int | None
    last_step: int | None
    last_value: float | None
    last_wall_time: float | None
    min_value: float | None
    max_value: float | None
    chunk_shift: int | None
    steps: np.ndarray
    values: np.ndarray
    walls: np.ndarray

    @property
    def appends(self) -> bool:
        """Whether every point of the batch comes after every stored point of the series."""
        return self.last_step is None or int(self.steps[0]) > self.last_step


def series_rows(conn: Connection, sql: Sql, run_id: int, names: list[str]) -> dict[str, dict[str, Any]]:
    """The metric_keys rows of these names for a run, created empty where missing."""
    found = _select_series(conn, sql, run_id, names)
    missing = [name for name in names if name not in found]
    if missing:
        with raw_cursor(conn) as cursor:
            cursor.executemany(
                sql.q("INSERT INTO metric_keys (run_id, key, count, nan_count) VALUES (?, ?, 0, 0)"),
                [(run_id, name) for name in missing],
            )
        found.update(_select_series(conn, sql, run_id, missing))
    return found


def _select_series(conn: Connection, sql: Sql, run_id: int, names: list[str]) -> dict[str, dict[str, Any]]:
    """The stored metric_keys rows among these names, by name."""
    found: dict[str, dict[str, Any]] = {}
    for start in range(0, len(names), KEYS_PER_READ):
        part = names[start : start + KEYS_PER_READ]
        marks = ", ".join("?" * len(part))
        result = conn.exec_driver_sql(
            sql.q(f"SELECT {SERIES_FIELDS} FROM metric_keys WHERE run_id = ? AND key IN ({marks})"),
            (run_id, *part),
        )
        for row in result.mappings():
            found[row["key"]] = dict(row)
    return found


def _nullable(x: float) -> float | None:
    """A float for a value column: NaN becomes NULL."""
    return None if math.isnan(x) else float(x)


def _extremes(values: np.ndarray) -> tuple[float | None, float | None]:
    """The smallest and largest non-NaN values (None when there are none)."""
    finite = values[~np.isnan(values)]
    if finite.size == 0:
        return None, None
    return float(finite.min()), float(finite.max())


def _summary_row(
    s: SeriesUpdate,
    *,
    count: int,
    nan_count: int,
    first_step: int,
    last_step: int,
    last_value: float | None,
    last_wall_time: float,
    min_value: float | None,
    max_value: float | None,
) -> tuple[Any, ...]:
    """A parameter row for SUMMARY_UPDATE."""
    return (
        count,
        nan_count,
        first_step,
        last_step,
        last_value,
        last_wall_time,
        min_value,
        max_value,
        s.chunk_shift,
        s.id,
    )


def from_points(conn: Connection, s: SeriesUpdate) -> tuple[Any, ...]:
    """The summary of a short series (no rollups yet), computed from all of its stored points."""
    steps, values, walls = read_points(conn, s.id, 0, MAX_STEP)
    lo, hi = _extremes(values)
    return _summary_row(
        s,
        count=int(steps.size),
        nan_count=int(np.isnan(values).sum()),
        first_step=int(steps[0]),
        last_step=int(steps[-1]),
        last_value=_nullable(float(values[-1])),
        last_wall_time=float(walls[-1]),
        min_value=lo,
        max_value=hi,
    )


def appended(s: SeriesUpdate) -> tuple[Any, ...]:
    """The summary after points that all come after the stored ones: folded in without reading anything."""
    lo, hi = _extremes(s.values)
    return _summary_row(
        s,
        count=s.count + int(s.steps.size),
        nan_count=s.nan_count + int(np.isnan(s.values).sum()),
        first_step=s.first_step if s.first_step is not None else int(s.steps[0]),
        last_step=int(s.steps[-1]),
        last_value=_nullable(float(s.values[-1])),
        last_wall_time=float(s.walls[-1]),
        min_value=lo if s.min_value is None else (s.min_value if lo is None else min(s.min_value, lo)),
        max_value=hi if s.max_value is None else (s.max_value if hi is None else max(s.max_value, hi)),
    )


def from_top(conn: Connection, sql: Sql, s: SeriesUpdate) -> tuple[Any, ...]:
    """The summary recomputed from the coarsest rollup level (a handful of rows) and the first stored step."""
    top = top_chunks(conn, sql, s.id)
    first = lowest_step(conn, sql, s.id)
    with np.errstate(invalid="ignore"):
        lo, hi = float(np.fmin.reduce(top.vmin)), float(np.fmax.reduce(top.vmax))
    return _summary_row(
        s,
        count=int(top.n.sum()),
        nan_count=int(top.nan_n.sum()),
        first_step=int(first),
        last_step=int(top.step_hi[-1]),
        last_value=_nullable(float(top.last_value[-1])),
        last_wall_time=float(top.last_wall[-1]),
        min_value=_nullable(lo),
        max_value=_nullable(hi),
    )
