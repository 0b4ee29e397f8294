"""The metric_points table: every stored point, one row per (series, step), NaN stored as NULL.

Written by upsert (a retry or a replayed spool overwrites, the last write wins): on PostgreSQL by binary COPY,
straight into the table for points past the end of their series and through a staging table and one
INSERT … ON CONFLICT for the others; elsewhere by multi-row VALUES. Read back as numpy columns
in one C-speed conversion of the whole result.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from sqlalchemy import Connection, select
from sqlalchemy.orm import Session

from server.metrics.dialect import Sql, copy_binary, insert_many, interleave, nulls, raw_cursor
from server.models import MetricPoint

POINT_INSERT = "INSERT INTO metric_points (key_id, step, wall_time, value)"
POINT_CONFLICT = (
    "ON CONFLICT (key_id, step) DO UPDATE SET wall_time = excluded.wall_time, value = excluded.value"
)
POINT_UPSERT = f"{POINT_INSERT} VALUES (?, ?, ?, ?) {POINT_CONFLICT}"
POINT_COLUMNS = "(key_id, step, wall_time, value)"
# The PostgreSQL types of POINT_COLUMNS, as a binary COPY must name them exactly (key_id is an integer).
POINT_TYPES = ("int4", "int8", "float8", "float8")
POINTS_STAGING = (
    "CREATE TEMP TABLE IF NOT EXISTS metric_points_in "
    "(key_id integer, step bigint, wall_time double precision, value double precision) ON COMMIT DELETE ROWS"
)
# Emptied as it is read, in the same statement: the table serves the next upsert of this transaction.
POINTS_FROM_STAGING = (
    "WITH moved AS (DELETE FROM metric_points_in RETURNING key_id, step, wall_time, value) "
    f"{POINT_INSERT} SELECT key_id, step, wall_time, value FROM moved {POINT_CONFLICT}"
)
# A read of many series names at most this many in one IN (...), far below every driver's parameter limit.
KEYS_PER_READ = 500

Points = tuple[np.ndarray, np.ndarray, np.ndarray]  # (steps int64, values float64 with NaN, wall times)


def upsert_points(
    conn: Connection,
    cursor: Any,
    sql: Sql,
    columns: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    fresh: np.ndarray,
) -> None:
    """Store points given as columns (key_id, step, wall_time, value), unique on key_id and step.

    `fresh` marks the points that come after every stored point of their series: those cannot conflict
    with a stored row, provided no other transaction writes the same series meanwhile (store_batch holds
    the run's row lock for that), so PostgreSQL takes them without an upsert.
    """
    if conn.dialect.name == "postgresql":
        _copy_points(cursor, columns, fresh)
    else:
        key_ids, steps, walls, values = columns
        flat = interleave([key_ids.tolist(), steps.tolist(), walls.tolist(), nulls(values)])
        insert_many(cursor, sql, POINT_INSERT, POINT_CONFLICT, flat)


def _copy_points(
    cursor: Any, columns: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], fresh: np.ndarray
) -> None:
    """PostgreSQL: binary COPY of fresh points straight into metric_points, the rest upserted from a staging table.

    An executemany is one round of parse/bind/execute per point on PostgreSQL; COPY streams them, and an
    INSERT … ON CONFLICT costs a second index probe per row that fresh points do not need. Points that may
    overwrite go through a session temp table and one INSERT … ON CONFLICT (their rows are unique on
    (key_id, step) already, as ON CONFLICT needs within one statement).
    """
    if fresh.all():
        _copy(cursor, f"metric_points {POINT_COLUMNS}", columns)
        return
    if fresh.any():
        _copy(cursor, f"metric_points {POINT_COLUMNS}", tuple(c[fresh] for c in columns))
    cursor.execute(POINTS_STAGING)
    _copy(cursor, f"metric_points_in {POINT_COLUMNS}", tuple(c[~fresh] for c in columns))
    cursor.execute(POINTS_FROM_STAGING)


def _copy(cursor: Any, target: str, columns: Sequence[np.ndarray]) -> None:
    """One binary COPY of point columns into `target` ("table (columns)")."""
    data = copy_binary(list(zip(columns, POINT_TYPES, strict=True)))
    with cursor.copy(f"COPY {target} FROM STDIN (FORMAT BINARY)") as copy:
        copy.write(data)


def no_points() -> Points:
    """An empty series."""
    return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float64), np.zeros(0, dtype=np.float64)


def _columns(rows: Sequence[Sequence[Any]]) -> Points:
    """(step, value, wall_time) rows as columns; float64 reads NULL (how NaN is stored) back as NaN."""
    if not rows:
        return no_points()
    # Steps are exact in float64 up to the batch bound MAX_STEP (2**53).
    table = np.array(rows, dtype=np.float64).reshape(len(rows), 3)
    return table[:, 0].astype(np.int64), np.ascontiguousarray(table[:, 1]), np.ascontiguousarray(table[:, 2])


def read_points(conn: Connection, key_id: int, lo: int, hi: int) -> Points:
    """A series' stored points with lo <= step <= hi, in step order: (steps, values with NaN, wall times)."""
    with raw_cursor(conn) as cursor:
        cursor.execute(
            Sql(conn).q(
                "SELECT step, value, wall_time FROM metric_points WHERE key_id = ? AND step BETWEEN ? AND ? "
                "ORDER BY step"
            ),
            (key_id, lo, hi),
        )
        rows = cursor.fetchall()
    return _columns(rows)


def read_point(cursor: Any, sql: Sql, key_id: int, step: int | None) -> list[Any]:
    """The (step, value, wall_time) row of one stored point, as a list of zero or one rows."""
    cursor.execute(
        sql.q("SELECT step, value, wall_time FROM metric_points WHERE key_id = ? AND step = ?"),
        (key_id, step),
    )
    return list(cursor.fetchall())


def read_many(cursor: Any, sql: Sql, key_ids: list[int]) -> dict[int, Points]:
    """Every point of these series, a few queries for all: {key_id: (steps, values with NaN, wall times)}."""
    out: dict[int, Points] = {}
    for start in range(0, len(key_ids), KEYS_PER_READ):
        part = key_ids[start : start + KEYS_PER_READ]
        cursor.execute(
            sql.q(
                "SELECT key_id, step, value, wall_time FROM metric_points "
                f"WHERE key_id IN ({', '.join('?' * len(part))}) ORDER BY key_id, step"
            ),
            tuple(part),
        )
        rows = cursor.fetchall()
        if not rows:
            continue
        table = np.array(rows, dtype=np.float64).reshape(len(rows), 4)
        ids = table[:, 0].astype(np.int64)
        bounds = np.flatnonzero(np.diff(ids)) + 1
        for lo, hi in zip([0, *bounds.tolist()], [*bounds.tolist(), ids.size], strict=True):
            out[int(ids[lo])] = (table[lo:hi, 1].astype(np.int64), table[lo:hi, 2], table[lo:hi, 3])
    return out


def count_points(conn: Connection, sql: Sql, key_id: int) -> int:
    """How many points a series has stored."""
    row = conn.exec_driver_sql(sql.q("SELECT count(*) FROM metric_points WHERE key_id = ?"), (key_id,)).one()
    return int(row[0])


def lowest_step(conn: Connection, sql: Sql, key_id: int) -> int:
    """The smallest step a series has stored (it has at least one point)."""
    return int(
        conn.exec_driver_sql(sql.q("SELECT min(step) FROM metric_points WHERE key_id = ?"), (key_id,)).one()[
            0
        ]
    )


def points_by_step(session: Session, key_ids: Sequence[int], up_to: int) -> Any:
    """(key_id, step, value) of these series' points up to a step, in step order, value None for NaN."""
    return session.execute(
        select(MetricPoint.key_id, MetricPoint.step, MetricPoint.value)
        .where(MetricPoint.key_id.in_(list(key_ids)), MetricPoint.step <= up_to)
        .order_by(MetricPoint.step)
    )
