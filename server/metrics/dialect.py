"""Raw metric SQL in one spelling, run on whichever DBAPI driver the connection has.

Metric storage bypasses the ORM for speed (a batch is thousands of rows), so its statements are written once
with `?` placeholders and turned into the driver's paramstyle here: SQLite's qmark as is, psycopg's format
with `%s` (and a literal `%`, the modulo operator, doubled). Rows for a multi-row VALUES are bound laid end to
end, a few hundred per statement on SQLite, where one statement per row costs about twice as much. On
PostgreSQL, rows travel as one binary COPY stream built from numpy columns (`copy_binary`): no Python object
per value, and no statement per row.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np
from sqlalchemy import Connection

# numpy's big-endian spelling of each PostgreSQL type a binary COPY here carries (the wire format is big-endian).
BINARY_TYPES = {"int2": ">i2", "int4": ">i4", "int8": ">i8", "float8": ">f8"}
# A binary COPY stream: signature, flags (none), header extension length (none); the trailer is a field count of -1.
COPY_HEADER = b"PGCOPY\n\xff\r\n\x00" + bytes(8)
COPY_TRAILER = b"\xff\xff"

# Bound parameters per INSERT on SQLite. One statement carrying a few hundred VALUES rows costs about half of
# the same rows sent one per statement through executemany (the per-statement step and reset dominate).
MAX_PARAMS_PER_STATEMENT = 996


class Sql:
    """Statements written with `?` placeholders, in the paramstyle of one connection's driver."""

    def __init__(self, conn: Connection) -> None:
        style = conn.dialect.paramstyle
        if style not in ("qmark", "format", "pyformat"):
            raise RuntimeError(f"metric storage needs a qmark or format DBAPI driver, this one uses {style}")
        self._format = style != "qmark"

    @property
    def format(self) -> bool:
        """Whether the driver takes %s placeholders (everything but SQLite's qmark)."""
        return self._format

    def q(self, text: str) -> str:
        """The statement with placeholders this driver understands."""
        return text.replace("%", "%%").replace("?", "%s") if self._format else text


@contextmanager
def raw_cursor(conn: Connection) -> Iterator[Any]:
    """A DBAPI cursor on the connection's transaction, closed at the end."""
    cursor = conn.connection.dbapi_connection.cursor()  # type: ignore[union-attr]
    try:
        yield cursor
    finally:
        cursor.close()


def interleave(columns: Sequence[list[Any]]) -> list[Any]:
    """Equal-length columns as one flat list, row after row (what a multi-row VALUES binds)."""
    width = len(columns)
    flat: list[Any] = [None] * (width * len(columns[0]))
    for j, column in enumerate(columns):
        flat[j::width] = column
    return flat


def insert_many(cursor: Any, sql: Sql, head: str, tail: str, flat: list[Any], width: int = 4) -> None:
    """Run `head VALUES (…) tail` for every row of `flat` (rows laid end to end), many rows per statement.

    On SQLite each statement carries up to MAX_PARAMS_PER_STATEMENT parameters; the remainder, and every
    row on other drivers, goes through a plain one-row executemany.
    """
    one = "(" + ", ".join("?" * width) + ")"
    per = MAX_PARAMS_PER_STATEMENT // width if not sql.format else 1
    size = per * width
    full = len(flat) // size * size if per > 1 else 0
    if full:
        statement = f"{head} VALUES {', '.join([one] * per)} {tail}"
        cursor.executemany(statement, [flat[i : i + size] for i in range(0, full, size)])
    if full < len(flat):
        cursor.executemany(
            sql.q(f"{head} VALUES {one} {tail}"), [flat[i : i + width] for i in range(full, len(flat), width)]
        )


def nulls(values: np.ndarray) -> list[float | None]:
    """Floats for a value column, NaN as None: SQLite turns NaN into NULL anyway, so NULL is how NaN is stored."""
    out: list[float | None] = values.tolist()
    for i in np.flatnonzero(np.isnan(values)).tolist():
        out[i] = None
    return out


def copy_binary(columns: Sequence[tuple[np.ndarray, str]]) -> bytes:
    """Rows given as equal-length numpy columns with their PostgreSQL types, as one binary COPY stream.

    A NaN in a float8 column is written as NULL (how NaN is stored, as on SQLite). A binary row is a field
    count and each field's length and bytes, with no bytes at all for a NULL, so rows are laid out by one
    packed record type per pattern of NULLs: nearly always a single pattern (no NaN), encoded in a few
    C-speed passes however many rows there are. Rows with NULLs follow the others; COPY keeps no order.
    """
    size = int(columns[0][0].size)
    pattern = np.zeros(size, dtype=np.int64)
    for j, (column, kind) in enumerate(columns):
        if kind == "float8":
            pattern |= np.isnan(column).astype(np.int64) << j
    parts = [COPY_HEADER]
    patterns = np.unique(pattern).tolist() if size else []
    for nulled in patterns:
        rows = None if len(patterns) == 1 else np.flatnonzero(pattern == nulled)
        fields: list[tuple[str, str]] = [("count", ">i2")]
        for j, (_, kind) in enumerate(columns):
            fields.append((f"len{j}", ">i4"))
            if not nulled >> j & 1:
                fields.append((f"val{j}", BINARY_TYPES[kind]))
        record = np.empty(size if rows is None else rows.size, dtype=np.dtype(fields))
        record["count"] = len(columns)
        for j, (column, kind) in enumerate(columns):
            if nulled >> j & 1:
                record[f"len{j}"] = -1
            else:
                record[f"len{j}"] = np.dtype(BINARY_TYPES[kind]).itemsize
                record[f"val{j}"] = column if rows is None else column[rows]
        parts.append(record.tobytes())
    parts.append(COPY_TRAILER)
    return b"".join(parts)
