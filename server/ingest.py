"""Batched metric ingest: decode a columnar batch, validate it whole, store it idempotently, keep summaries.

The body is the columnar form of docs/internals.md: `{keys, key, step, value, wall_time}`. A batch of 10,000
points is validated column by column (no per-point objects), so the common case costs a few C-speed passes;
only a rejected batch walks its points to name the first bad one. Points are stored with an upsert on
(series, step): a retry or a replayed spool overwrites instead of duplicating, and the last write wins. A big
batch is stored in slices of bounded size, each its own write transaction (`store_in_slices`), so no other
write waits long behind it.

Every stored batch also updates each touched series' summary row (count, extremes, last point) and its
rollups (chunk summaries at several resolutions, in `metric_rollups`), which is what makes a downsampled read
of a million-point series cost a few thousand rows instead of a million. The caller names the after-store
hooks that see each stored batch inside the same transaction (the app hands in the collapse detectors' feed).
"""

from __future__ import annotations

import json
import logging
import math
import re
import time
from collections.abc import Callable, Mapping, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import numpy as np
from sqlalchemy import Connection, update
from sqlalchemy.orm import Session

from server.models import Run, utcnow
from server.services.errors import InvalidInputError, NotFoundError

try:
    import orjson
except ImportError:  # an optional speed-up: the stdlib decoder gives the same answers, slower
    orjson = None  # type: ignore[assignment]

log = logging.getLogger("canary.ingest")

# The strings a value may be instead of a number, matched without regard to case ("NaN", "inf", "-Infinity",
# ...): trackers and loggers spell the non-finite floats every which way, and a spelling is never a reason to
# lose a batch. JSON null is NaN too (what JavaScript's JSON.stringify writes for NaN and the infinities).
NONFINITE = {
    "nan": math.nan,
    "inf": math.inf,
    "-inf": -math.inf,
    "infinity": math.inf,
    "-infinity": -math.inf,
}
# The same set as a JSON Schema pattern (ECMA regexes have no case-insensitive flag, hence the classes).
NONFINITE_PATTERN = "^([Nn][Aa][Nn]|-?[Ii][Nn][Ff]([Ii][Nn][Ii][Tt][Yy])?)$"
COLUMNS = ("keys", "key", "step", "value", "wall_time")
VALUE_TYPES = {int, float, str, type(None)}
MAX_KEY_LENGTH = 256
# What a metric name may not hold: C0/C1 controls (PostgreSQL refuses NUL in text, and none can be typed or
# shown) and lone UTF-16 surrogates, which decode from JSON's \uD800 escapes but are not text any database
# can encode. Nor may it start or end with white space. KEY_PATTERN says the same in the regex dialect that
# both Python and JSON Schema read, so the OpenAPI document describes exactly the names ingest accepts.
_SPACE = "\\t\\n\\v\\f\\r \\x85\\xa0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000\\ufeff"
_CONTROL = "\\x00-\\x1f\\x7f-\\x9f\\ud800-\\udfff"
KEY_PATTERN = f"^[^{_SPACE}{_CONTROL}]([^{_CONTROL}]*[^{_SPACE}{_CONTROL}])?$"
_KEY = re.compile(KEY_PATTERN)
_BAD_KEY_CHAR = re.compile(f"[{_CONTROL}]")
MAX_KEYS_PER_BATCH = 10_000
# Steps are exact in a float64 up to 2**53 (and in JavaScript, which draws the charts), so that is the bound.
MAX_STEP = 2**53

# Rollup geometry. Level L of a series groups its points by `step >> (chunk_shift + LEVEL_BITS * L)`: each
# level is 4x coarser than the one below, so a read always finds a level with 8 to 32 chunks per bucket.
ROLLUP_LEVELS = 8
LEVEL_BITS = 2
# A series gets rollups once it is this long; shorter ones are read raw, which is cheaper than any summary.
ROLLUP_MIN_POINTS = 64
# The finest chunk is sized to hold about this many points at the series' typical step spacing.
POINTS_PER_CHUNK = 8

SeriesBatch = Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray]]  # per key: (steps, values, wall times)
# Called as hook(session, run_id, {key: (steps, values, wall times)}) after a batch is stored, in its transaction.
AfterStore = Callable[[Session, int, SeriesBatch], None]


# -- decoding and validation --------------------------------------------------------------------------


@dataclass(frozen=True)
class Batch:
    """A validated columnar batch: point i is (keys[key[i]], step[i], value[i], wall_time[i])."""

    keys: list[str]
    key: np.ndarray  # int64 indexes into keys
    step: np.ndarray  # int64, >= 0
    value: np.ndarray  # float64; NaN and +-inf are values like any other
    wall_time: np.ndarray  # float64 seconds since the epoch, finite

    def __len__(self) -> int:
        return int(self.step.size)

    def slice(self, start: int, stop: int) -> Batch:
        """Points start to stop-1, in the order they were sent, naming the same keys."""
        return Batch(
            keys=self.keys,
            key=self.key[start:stop],
            step=self.step[start:stop],
            value=self.value[start:stop],
            wall_time=self.wall_time[start:stop],
        )


def parse_batch(body: bytes, *, now: Callable[[], float] = time.time) -> Batch:
    """Decode a request body and validate it as a columnar batch; raise InvalidInputError naming what is wrong."""
    try:
        payload = _loads(body)
    except UnicodeDecodeError as exc:
        raise InvalidInputError(f"body is not UTF-8 text: {exc.reason}", loc=("body",)) from None
    except json.JSONDecodeError as exc:
        raise InvalidInputError(
            f"body is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}", loc=("body",)
        ) from None
    return validate_batch(payload, now=now)


def _loads(body: bytes) -> Any:
    """Decode JSON: orjson when installed (5x faster on a big batch), the stdlib for what orjson refuses."""
    if orjson is not None:
        try:
            return orjson.loads(body)
        except orjson.JSONDecodeError:
            pass  # maybe the bare NaN / Infinity tokens of Python's json.dumps, which only the stdlib reads
    return json.loads(body)


def validate_batch(payload: Any, *, now: Callable[[], float] = time.time) -> Batch:
    """Check a decoded columnar batch whole and return it as arrays; nothing of a bad batch gets through."""
    if not isinstance(payload, dict):
        raise InvalidInputError(
            f"a metric batch is a JSON object {{keys, key, step, value, wall_time}}, got {_kind(payload)}",
            loc=("body",),
        )
    unknown = sorted(set(payload) - set(COLUMNS))
    if unknown:
        raise InvalidInputError(
            f"unknown field {unknown[0]!r}: a metric batch has only {', '.join(COLUMNS)}",
            loc=("body", unknown[0]),
        )
    for name in ("keys", "key", "step", "value"):
        if name not in payload:
            raise InvalidInputError(f"field {name!r} is required", loc=("body", name))
        if not isinstance(payload[name], list):
            raise InvalidInputError(f"{name} must be a list, got {_kind(payload[name])}", loc=("body", name))
    keys = _check_keys(payload["keys"])
    key_col: list[Any] = payload["key"]
    n = len(key_col)
    columns = ["key", "step", "value"]
    wall_col = payload.get("wall_time")
    if wall_col is not None:
        if not isinstance(wall_col, list):
            raise InvalidInputError(
                f"wall_time must be a list, got {_kind(wall_col)}", loc=("body", "wall_time")
            )
        columns.append("wall_time")
    for name in columns[1:]:
        if len(payload[name]) != n:
            raise InvalidInputError(
                f"columns differ in length: key has {n} points, {name} has {len(payload[name])}",
                loc=("body", name),
            )

    key = _int_column(key_col, "key", low=0, high=len(keys) - 1, what="an index into keys")
    step = _int_column(payload["step"], "step", low=0, high=MAX_STEP, what="a non-negative integer")
    value = _value_column(payload["value"])
    # Points sent without wall times were taken "now" as far as anyone can tell.
    wall_time = np.full(n, now(), dtype=np.float64) if wall_col is None else _wall_column(wall_col)
    return Batch(keys=keys, key=key, step=step, value=value, wall_time=wall_time)


def _kind(value: Any) -> str:
    """A short description of a JSON value's type for error messages."""
    if value is None:
        return "null"
    return {
        bool: "a boolean",
        int: "an integer",
        float: "a number",
        str: "a string",
        list: "a list",
        dict: "an object",
    }.get(type(value), type(value).__name__)


def _show(value: Any) -> str:
    """A JSON value quoted for an error message, cut short if long."""
    text = json.dumps(value) if not isinstance(value, float) or math.isfinite(value) else repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _check_keys(keys: list[Any]) -> list[str]:
    """The batch's key names: non-empty distinct strings of bounded length."""
    if len(keys) > MAX_KEYS_PER_BATCH:
        raise InvalidInputError(
            f"keys lists {len(keys)} names; a batch may name at most {MAX_KEYS_PER_BATCH}",
            loc=("body", "keys"),
        )
    seen: dict[str, int] = {}
    for i, name in enumerate(keys):
        if type(name) is not str:
            raise InvalidInputError(f"keys[{i}] must be a string, got {_kind(name)}", loc=("body", "keys", i))
        if not name or len(name) > MAX_KEY_LENGTH or _KEY.fullmatch(name) is None:
            bad = _BAD_KEY_CHAR.search(name)
            if bad is not None:
                char = bad.group()
                what = "a lone UTF-16 surrogate" if "\ud800" <= char <= "\udfff" else "a control character"
                raise InvalidInputError(
                    f"keys[{i}] {_show(name)} holds {what} (U+{ord(char):04X} at position {bad.start()}); "
                    "a metric name must be printable text",
                    loc=("body", "keys", i),
                )
            raise InvalidInputError(
                f"keys[{i}] {_show(name)} must be 1 to {MAX_KEY_LENGTH} characters without surrounding spaces",
                loc=("body", "keys", i),
            )
        if name in seen:
            raise InvalidInputError(
                f"keys[{i}] {_show(name)} repeats keys[{seen[name]}]; each name appears once",
                loc=("body", "keys", i),
            )
        seen[name] = i
    return keys


def _first(items: Sequence[Any], bad: Callable[[Any], bool]) -> int:
    """The index of the first item that is bad (the caller knows there is one)."""
    return next(i for i, item in enumerate(items) if bad(item))


def _int_column(col: list[Any], name: str, *, low: int, high: int, what: str) -> np.ndarray:
    """An integer column as int64, every element checked for type and range."""
    if not col:
        return np.zeros(0, dtype=np.int64)
    # Exact type checks: bool is an int subclass in Python but true/false is not a step.
    if set(map(type, col)) != {int}:
        i = _first(col, lambda v: type(v) is not int)
        raise InvalidInputError(
            f"{name}[{i}] must be {what}, got {_kind(col[i])} {_show(col[i])}", loc=("body", name, i)
        )
    lo, hi = min(col), max(col)
    if lo < low or hi > high:
        i = _first(col, lambda v: v < low or v > high)
        bound = f"0 to {high}" if low == 0 else f"{low} to {high}"
        if high < 0:
            raise InvalidInputError(
                f"{name}[{i}] is {col[i]} but keys is empty, so no point can name a key",
                loc=("body", name, i),
            )
        raise InvalidInputError(
            f"{name}[{i}] is {col[i]}: it must be {what} ({bound})", loc=("body", name, i)
        )
    return np.array(col, dtype=np.int64)


def _value_column(col: list[Any]) -> np.ndarray:
    """The value column as float64: numbers, null (NaN), or the strings that spell NaN and the infinities."""
    if not col:
        return np.zeros(0, dtype=np.float64)
    types = set(map(type, col))
    if not types <= VALUE_TYPES:
        i = _first(col, lambda v: type(v) not in VALUE_TYPES)
        raise InvalidInputError(
            f"value[{i}] must be a number, null (NaN) or one of 'NaN', 'Infinity', '-Infinity', got "
            f"{_kind(col[i])} {_show(col[i])}",
            loc=("body", "value", i),
        )
    if str in types:
        for i, v in enumerate(col):
            if type(v) is str and v.lower() not in NONFINITE:
                raise InvalidInputError(
                    f"value[{i}] is the string {_show(v)}: the only strings a value may be are 'NaN', 'inf', "
                    "'-inf', 'Infinity' and '-Infinity' (in any case)",
                    loc=("body", "value", i),
                )
        col = [NONFINITE[v.lower()] if type(v) is str else v for v in col]
    # numpy turns None into NaN in a float64 array, so null needs no pass of its own.
    try:
        return np.array(col, dtype=np.float64)
    except OverflowError:
        i = _first(col, lambda v: type(v) is int and abs(v) > 2**1023)
        raise InvalidInputError(
            f"value[{i}] is an integer too large for a 64-bit float", loc=("body", "value", i)
        ) from None


def _wall_column(col: list[Any]) -> np.ndarray:
    """The wall_time column as float64 seconds since the epoch: finite numbers only."""
    if not col:
        return np.zeros(0, dtype=np.float64)
    if not set(map(type, col)) <= {int, float}:
        i = _first(col, lambda v: type(v) not in (int, float))
        raise InvalidInputError(
            f"wall_time[{i}] must be a number of seconds since the epoch, got {_kind(col[i])} {_show(col[i])}",
            loc=("body", "wall_time", i),
        )
    try:
        wall = np.array(col, dtype=np.float64)
    except OverflowError:
        wall = np.array([float(v) if abs(v) < 2**1023 else math.inf for v in col], dtype=np.float64)
    bad = ~np.isfinite(wall)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InvalidInputError(
            f"wall_time[{i}] is {_show(col[i])}: a wall time must be a finite number",
            loc=("body", "wall_time", i),
        )
    return wall


# -- storing ------------------------------------------------------------------------------------------


@dataclass
class _Series:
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


POINT_INSERT = "INSERT INTO metric_points (key_id, step, wall_time, value)"
POINT_CONFLICT = (
    "ON CONFLICT (key_id, step) DO UPDATE SET wall_time = excluded.wall_time, value = excluded.value"
)
POINT_UPSERT = f"{POINT_INSERT} VALUES (?, ?, ?, ?) {POINT_CONFLICT}"
# Bound parameters per INSERT on SQLite. One statement carrying a few hundred VALUES rows costs about half of
# the same rows sent one per statement through executemany (the per-statement step and reset dominate).
MAX_PARAMS_PER_STATEMENT = 996
SUMMARY_UPDATE = (
    "UPDATE metric_keys SET count = ?, nan_count = ?, first_step = ?, last_step = ?, last_value = ?, "
    "last_wall_time = ?, min_value = ?, max_value = ?, chunk_shift = ? WHERE id = ?"
)


def store_in_slices(
    write: Callable[[], AbstractContextManager[Session]],
    *,
    run_id: int,
    batch: Batch,
    slice_points: int,
    now: Callable[[], datetime] = utcnow,
    after_store: Sequence[AfterStore] = (),
) -> int:
    """Store a validated batch as consecutive slices of at most `slice_points` points, one write each.

    `write()` opens one write transaction (Database.write): the write lock is held for one slice at a time, so
    a heartbeat or a claim waits behind one slice, never behind a million points. Slices follow the order the
    points were sent, as smaller batches would have: per point the outcome is the same (upsert on series and
    step, the later write wins). What changes is that a big batch is no longer all-or-nothing if the server
    dies midway; the client, unanswered, sends it again whole, and the upsert makes that harmless. The batch
    was validated whole before this is called, so a bad point still stores nothing. Each slice is handed to
    the `after_store` hooks as a batch of its own.
    """
    if slice_points < 1:
        raise ValueError(f"slice_points must be at least 1, got {slice_points}")
    accepted = 0
    # An empty batch still takes one transaction: it says the run is alive, and that the run exists.
    for start in range(0, max(len(batch), 1), slice_points):
        with write() as session:
            part = batch.slice(start, start + slice_points)
            accepted += store_batch(
                session, run_id=run_id, batch=part, seen_at=now(), after_store=after_store
            )
    return accepted


def store_batch(
    session: Session,
    *,
    run_id: int,
    batch: Batch,
    seen_at: datetime | None = None,
    after_store: Sequence[AfterStore] = (),
) -> int:
    """Store a validated batch for a run (upsert on series and step), update summaries; returns points accepted.

    Runs inside the caller's write transaction: either all of the batch is stored or, on error, none of it.
    The run's last_seen_at becomes `seen_at` (default now), even for an empty batch: the SDK's keep-alive.
    Then each `after_store` hook sees the stored points, in the same transaction (see `_notify`).
    """
    conn = session.connection()
    sql = _Sql(conn)
    seen = conn.execute(update(Run).where(Run.id == run_id).values(last_seen_at=seen_at or utcnow()))
    if seen.rowcount == 0:
        raise NotFoundError("run", run_id)
    if len(batch) == 0:
        return 0

    # Sort by (key, step) so the B-tree sees sequential inserts, and keep only the last write of a repeated
    # (key, step) inside the batch: that is what the upsert would leave anyway. lexsort is stable, so "last"
    # is the order the client sent.
    order = np.lexsort((batch.step, batch.key))
    key_idx, steps = batch.key[order], batch.step[order]
    values, walls = batch.value[order], batch.wall_time[order]
    keep = np.ones(key_idx.size, dtype=bool)
    keep[:-1] = (key_idx[1:] != key_idx[:-1]) | (steps[1:] != steps[:-1])
    key_idx, steps, values, walls = key_idx[keep], steps[keep], values[keep], walls[keep]

    starts = _group_starts(key_idx)
    ends = np.append(starts[1:], key_idx.size)
    used = [batch.keys[int(key_idx[i])] for i in starts]
    stored = _series_rows(conn, sql, run_id, used)
    series = [
        _Series(**stored[name], steps=steps[a:b], values=values[a:b], walls=walls[a:b])
        for name, a, b in zip(used, starts.tolist(), ends.tolist(), strict=True)
    ]

    key_ids = np.repeat(np.array([s.id for s in series], dtype=np.int64), ends - starts)
    cursor = conn.connection.dbapi_connection.cursor()  # type: ignore[union-attr]
    try:
        columns = [key_ids.tolist(), steps.tolist(), walls.tolist(), _nulls(values)]
        if conn.dialect.name == "postgresql":
            _copy_upsert_points(cursor, list(zip(*columns, strict=True)))
        else:
            _insert_many(cursor, sql, POINT_INSERT, POINT_CONFLICT, _interleave(columns))
        cursor.executemany(sql.q(SUMMARY_UPDATE), _update_rollups(conn, cursor, sql, series))
    finally:
        cursor.close()
    top_step = int(steps.max())
    conn.exec_driver_sql(
        sql.q("UPDATE runs SET last_step = ? WHERE id = ? AND (last_step IS NULL OR last_step < ?)"),
        (top_step, run_id, top_step),
    )
    if after_store:
        _notify(session, run_id, {s.key: (s.steps, s.values, s.walls) for s in series}, after_store)
    return len(batch)


POINTS_STAGING = (
    "CREATE TEMP TABLE IF NOT EXISTS metric_points_in "
    "(key_id integer, step bigint, wall_time double precision, value double precision) ON COMMIT DELETE ROWS"
)
POINTS_FROM_STAGING = (
    "INSERT INTO metric_points (key_id, step, wall_time, value) SELECT key_id, step, wall_time, value "
    "FROM metric_points_in ON CONFLICT (key_id, step) DO UPDATE SET wall_time = excluded.wall_time, "
    "value = excluded.value"
)


def _copy_upsert_points(cursor: Any, rows: list[tuple[Any, ...]]) -> None:
    """PostgreSQL: COPY the points into a session temp table, then one INSERT … ON CONFLICT from it.

    An executemany is one round of parse/bind/execute per point on PostgreSQL; COPY streams them (the rows
    are unique on (key_id, step) already, as ON CONFLICT needs within one statement).
    """
    cursor.execute(POINTS_STAGING)
    with cursor.copy("COPY metric_points_in (key_id, step, wall_time, value) FROM STDIN") as copy:
        for row in rows:
            copy.write_row(row)
    cursor.execute(POINTS_FROM_STAGING)
    cursor.execute("DELETE FROM metric_points_in")


def _interleave(columns: Sequence[list[Any]]) -> list[Any]:
    """Equal-length columns as one flat list, row after row (what a multi-row VALUES binds)."""
    width = len(columns)
    flat: list[Any] = [None] * (width * len(columns[0]))
    for j, column in enumerate(columns):
        flat[j::width] = column
    return flat


def _insert_many(cursor: Any, sql: _Sql, head: str, tail: str, flat: list[Any], width: int = 4) -> None:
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


def _group_starts(ids: np.ndarray) -> np.ndarray:
    """Where each run of equal consecutive ids begins."""
    change = np.empty(ids.size, dtype=bool)
    change[:1] = True
    np.not_equal(ids[1:], ids[:-1], out=change[1:])
    return np.flatnonzero(change)


def _nulls(values: np.ndarray) -> list[float | None]:
    """Floats for a value column, NaN as None: SQLite turns NaN into NULL anyway, so NULL is how NaN is stored."""
    out: list[float | None] = values.tolist()
    for i in np.flatnonzero(np.isnan(values)).tolist():
        out[i] = None
    return out


class _Sql:
    """Raw SQL in one spelling (`?` placeholders) turned into the paramstyle of the connection's driver."""

    def __init__(self, conn: Connection) -> None:
        style = conn.dialect.paramstyle
        if style not in ("qmark", "format", "pyformat"):
            raise RuntimeError(f"metric ingest needs a qmark or format DBAPI driver, this one uses {style}")
        self._format = style != "qmark"

    @property
    def format(self) -> bool:
        """Whether the driver takes %s placeholders (everything but SQLite's qmark)."""
        return self._format

    def q(self, text: str) -> str:
        """The statement with placeholders this driver understands."""
        return text.replace("?", "%s") if self._format else text


SERIES_FIELDS = "id, key, count, nan_count, first_step, last_step, last_value, last_wall_time, min_value, max_value, chunk_shift"


def _series_rows(conn: Connection, sql: _Sql, run_id: int, names: list[str]) -> dict[str, dict[str, Any]]:
    """The metric_keys rows of these names for a run, created empty where missing."""
    found = _select_series(conn, sql, run_id, names)
    missing = [name for name in names if name not in found]
    if missing:
        cursor = conn.connection.dbapi_connection.cursor()  # type: ignore[union-attr]
        try:
            cursor.executemany(
                sql.q("INSERT INTO metric_keys (run_id, key, count, nan_count) VALUES (?, ?, 0, 0)"),
                [(run_id, name) for name in missing],
            )
        finally:
            cursor.close()
        found.update(_select_series(conn, sql, run_id, missing))
    return found


def _select_series(conn: Connection, sql: _Sql, run_id: int, names: list[str]) -> dict[str, dict[str, Any]]:
    """The stored metric_keys rows among these names, by name."""
    found: dict[str, dict[str, Any]] = {}
    for start in range(0, len(names), 500):  # stay far below every driver's bound-parameter limit
        part = names[start : start + 500]
        marks = ", ".join("?" * len(part))
        result = conn.exec_driver_sql(
            sql.q(f"SELECT {SERIES_FIELDS} FROM metric_keys WHERE run_id = ? AND key IN ({marks})"),
            (run_id, *part),
        )
        for row in result.mappings():
            found[row["key"]] = dict(row)
    return found


def _notify(session: Session, run_id: int, points: SeriesBatch, after_store: Sequence[AfterStore]) -> None:
    """Hand a stored batch to every hook, each in a savepoint: a failing hook loses its own writes, never the points."""
    for hook in after_store:
        try:
            with session.begin_nested():
                hook(session, run_id, points)
        except Exception:  # the batch is stored either way; a hook's failure is logged, not the client's
            log.exception("after-store hook %r failed on run %s", hook, run_id)


# -- rollups ------------------------------------------------------------------------------------------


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

    def merged_with(self, older: Chunks) -> Chunks:
        """These chunks with stored ones folded in by (series, chunk); the later step gives the last point."""
        if len(older) == 0:
            return self
        both = Chunks.concat([older, self])
        both = both.take(np.lexsort((both.step_hi, both.chunk, both.key)))
        return both.regroup(both.chunk)

    def rows(self, level: int) -> list[Any]:
        """metric_rollups rows (key_id, level, chunk, ...) laid end to end for `_insert_many`, NaN as None."""
        if len(self) == 0:
            return []
        cols: list[list[Any]] = [getattr(self, f).tolist() for f in self.FIELDS]
        for j in (5, 6, 7):  # vmin, vmax, last_value may be NaN; wall times never are
            cols[j] = _nulls(getattr(self, self.FIELDS[j]))
        return _interleave([cols[0], [level] * len(self), *cols[1:]])


ROLLUP_COLUMNS = "key_id, chunk, n, nan_n, step_hi, vmin, vmax, last_value, last_wall, wall_lo, wall_hi"
ROLLUP_SELECT = f"SELECT {ROLLUP_COLUMNS} FROM metric_rollups "
ROLLUP_INSERT = f"INSERT INTO metric_rollups (key_id, level, {ROLLUP_COLUMNS[len('key_id, ') :]})"
ROLLUP_CONFLICT = (
    "ON CONFLICT (key_id, level, chunk) DO UPDATE SET "
    "n = excluded.n, nan_n = excluded.nan_n, step_hi = excluded.step_hi, vmin = excluded.vmin, "
    "vmax = excluded.vmax, last_value = excluded.last_value, last_wall = excluded.last_wall, "
    "wall_lo = excluded.wall_lo, wall_hi = excluded.wall_hi"
)
ROLLUP_WIDTH = 12


def _upsert_rollups(cursor: Any, sql: _Sql, flat: list[Any]) -> None:
    """Upsert metric_rollups rows given laid end to end (as `Chunks.rows` makes them)."""
    _insert_many(cursor, sql, ROLLUP_INSERT, ROLLUP_CONFLICT, flat, width=ROLLUP_WIDTH)


def level_shift(chunk_shift: int, level: int) -> int:
    """log2 of the step width of a series' chunks at a rollup level."""
    return chunk_shift + LEVEL_BITS * level


def choose_chunk_shift(steps: np.ndarray) -> int:
    """The finest chunk width (as log2 of steps) that holds about POINTS_PER_CHUNK points at this spacing."""
    gaps = np.diff(steps)
    # The median gap ignores the odd long pause (an evaluation, a restart) that a mean would follow.
    spacing = max(1.0, float(np.median(gaps))) if gaps.size else 1.0
    return int(math.floor(math.log2(spacing * POINTS_PER_CHUNK)))


def _update_rollups(conn: Connection, cursor: Any, sql: _Sql, series: list[_Series]) -> list[tuple[Any, ...]]:
    """Bring the touched series' rollups up to date; returns their new metric_keys summary rows.

    Three cases. A series that only grows (the normal case) folds its new points into the rollups in one
    vectorized pass over all such series. A series that just got long enough has its rollups built from
    its stored points. A batch that rewrites or fills in earlier steps recomputes the range it touched.
    """
    summaries: list[tuple[Any, ...]] = []
    growing = [s for s in series if s.chunk_shift is not None and s.appends]
    if growing:
        _fold_in(conn, cursor, sql, growing)
        summaries.extend(_summary_appended(s) for s in growing)
    for s in series:
        if s.chunk_shift is None:
            count = s.count + int(s.steps.size) if s.appends else _count(conn, sql, s.id)
            if count < ROLLUP_MIN_POINTS:
                summaries.append(_summary_from_points(conn, s))
                continue
            # Long enough now: size the chunks from the series as stored and build every level from scratch.
            steps, values, walls = read_points(conn, s.id, 0, MAX_STEP)
            s.chunk_shift = choose_chunk_shift(steps)
            points = Chunks.of_points(np.full(steps.size, s.id, dtype=np.int64), steps, values, walls)
            _upsert_rollups(cursor, sql, _level_rows(points, np.array([s.chunk_shift])))
            summaries.append(_summary_from_top(conn, sql, s))
        elif not s.appends:
            _rebuild_range(conn, cursor, sql, s)
            summaries.append(_summary_from_top(conn, sql, s))
    return summaries


def _level_rows(
    points: Chunks, shifts: np.ndarray, stored: Callable[[int, Chunks], Chunks] | None = None
) -> list[Any]:
    """metric_rollups rows (laid end to end) of every level for these points; `stored` folds in what a level already holds.

    `shifts` gives each point's series chunk_shift (or one shift for all). Each level is built from the new
    points alone and only then merged with its stored rows, so no stored point is ever counted twice.
    """
    rows: list[Any] = []
    new = points
    for level in range(ROLLUP_LEVELS):
        new = new.regroup(new.chunk >> (shifts if level == 0 else LEVEL_BITS))
        rows.extend((new if stored is None else new.merged_with(stored(level, new))).rows(level))
    return rows


def _fold_in(conn: Connection, cursor: Any, sql: _Sql, growing: list[_Series]) -> None:
    """Fold points that come after everything stored into their series' rollups, all series at once.

    Only a level's first new chunk per series can already exist (it may hold the series' previous last
    points), so exactly those stored rows are read and merged.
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
    last = {s.id: (s.last_step, s.chunk_shift) for s in growing}

    def stored(level: int, new: Chunks) -> Chunks:
        firsts = _group_starts(new.key)
        wanted = []
        for key_id, chunk in zip(new.key[firsts].tolist(), new.chunk[firsts].tolist(), strict=True):
            last_step, shift = last[key_id]
            # A stored chunk with this id exists only if the series' stored last point falls in it.
            if (
                last_step is not None
                and shift is not None
                and last_step >> level_shift(shift, level) == chunk
            ):
                wanted.append((key_id, chunk))
        return _select_chunks(cursor, sql, level, wanted)

    _upsert_rollups(cursor, sql, _level_rows(points, shifts, stored))


def _select_chunks(cursor: Any, sql: _Sql, level: int, wanted: list[tuple[int, int]]) -> Chunks:
    """Stored rollup rows of one level for these (series, chunk) pairs, sorted by series and chunk."""
    rows: list[Any] = []
    for start in range(0, len(wanted), 300):
        part = wanted[start : start + 300]
        terms = " OR ".join(["(key_id = ? AND chunk = ?)"] * len(part))
        cursor.execute(
            sql.q(ROLLUP_SELECT + f"WHERE level = ? AND ({terms})"),
            (level, *(v for pair in part for v in pair)),
        )
        rows.extend(cursor.fetchall())
    rows.sort(key=lambda r: (r[0], r[1]))
    return Chunks.of_rows(rows)


def _rebuild_range(conn: Connection, cursor: Any, sql: _Sql, s: _Series) -> None:
    """Recompute one series' rollups over the step range a batch touched, from the stored points up.

    The slow path, for batches that overwrite or fill in earlier steps (a retry, a resumed run): an
    overwrite can lower a chunk's maximum, so stored summaries are recomputed rather than merged.
    """
    assert s.chunk_shift is not None
    shift = s.chunk_shift
    lo, hi = int(s.steps[0]) >> shift, int(s.steps[-1]) >> shift
    steps, values, walls = read_points(conn, s.id, lo << shift, ((hi + 1) << shift) - 1)
    points = Chunks.of_points(np.full(steps.size, s.id, dtype=np.int64), steps, values, walls)
    _upsert_rollups(cursor, sql, points.regroup(steps >> shift).rows(0))
    for level in range(1, ROLLUP_LEVELS):
        lo, hi = lo >> LEVEL_BITS, hi >> LEVEL_BITS
        cursor.execute(
            sql.q(ROLLUP_SELECT + "WHERE key_id = ? AND level = ? AND chunk BETWEEN ? AND ? ORDER BY chunk"),
            (s.id, level - 1, lo << LEVEL_BITS, ((hi + 1) << LEVEL_BITS) - 1),
        )
        children = Chunks.of_rows(cursor.fetchall())
        _upsert_rollups(cursor, sql, children.regroup(children.chunk >> LEVEL_BITS).rows(level))


def read_points(conn: Connection, key_id: int, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A series' stored points with lo <= step <= hi, in step order: (steps, values with NaN, wall times)."""
    cursor = conn.connection.dbapi_connection.cursor()  # type: ignore[union-attr]
    try:
        cursor.execute(
            _Sql(conn).q(
                "SELECT step, value, wall_time FROM metric_points WHERE key_id = ? AND step BETWEEN ? AND ? "
                "ORDER BY step"
            ),
            (key_id, lo, hi),
        )
        rows = cursor.fetchall()
    finally:
        cursor.close()
    if not rows:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float64), np.zeros(0, dtype=np.float64)
    # float64 conversion reads NULL (how NaN is stored) back as NaN; steps are exact up to MAX_STEP.
    table = np.array(rows, dtype=np.float64).reshape(len(rows), 3)
    return table[:, 0].astype(np.int64), np.ascontiguousarray(table[:, 1]), np.ascontiguousarray(table[:, 2])


def _count(conn: Connection, sql: _Sql, key_id: int) -> int:
    """How many points a series has stored."""
    row = conn.exec_driver_sql(sql.q("SELECT count(*) FROM metric_points WHERE key_id = ?"), (key_id,)).one()
    return int(row[0])


# -- summaries ----------------------------------------------------------------------------------------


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
    s: _Series,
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


def _summary_from_points(conn: Connection, s: _Series) -> tuple[Any, ...]:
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


def _summary_appended(s: _Series) -> tuple[Any, ...]:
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


def _summary_from_top(conn: Connection, sql: _Sql, s: _Series) -> tuple[Any, ...]:
    """The summary recomputed from the coarsest rollup level (a handful of rows) and the first stored step."""
    top = Chunks.of_rows(
        conn.exec_driver_sql(
            sql.q(ROLLUP_SELECT + "WHERE key_id = ? AND level = ? ORDER BY chunk"), (s.id, ROLLUP_LEVELS - 1)
        ).all()
    )
    first = conn.exec_driver_sql(
        sql.q("SELECT min(step) FROM metric_points WHERE key_id = ?"), (s.id,)
    ).one()[0]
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
