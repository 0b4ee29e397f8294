"""Metric batches: decode a columnar request body and validate it whole, column by column.

The body is the columnar form of docs/internals.md: `{keys, key, step, value, wall_time}`. A batch of 10,000
points is validated column by column (no per-point objects), so the common case costs a few C-speed passes;
only a rejected batch walks its points to name the first bad one. Nothing of a bad batch gets through.
"""

from __future__ import annotations

import json
import math
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from server.errors import InvalidInputError
from server.nonfinite import READ_SPELLINGS

try:
    import orjson
except ImportError:  # an optional speed-up: the stdlib decoder gives the same answers, slower
    orjson = None  # type: ignore[assignment]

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
            if type(v) is str and v.lower() not in READ_SPELLINGS:
                raise InvalidInputError(
                    f"value[{i}] is the string {_show(v)}: the only strings a value may be are 'NaN', 'inf', "
                    "'-inf', 'Infinity' and '-Infinity' (in any case)",
                    loc=("body", "value", i),
                )
        col = [READ_SPELLINGS[v.lower()] if type(v) is str else v for v in col]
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
