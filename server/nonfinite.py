"""Non-finite numbers in the server's JSON: written "NaN", "Infinity", "-Infinity"; read in any spelling.

Plain JSON has no NaN or infinity, and Python's json writes bare `NaN`/`Infinity` tokens that browsers,
strict parsers and PostgreSQL's json type refuse. Everything the server writes spells them through this
module: API answers (`CanaryJSONResponse`, series columns, the metric key summaries), the 422s that echo a
value, JSON stored in PostgreSQL, and the CSV export (SQLite's JSON columns keep Python's bare tokens, which
it stores and reads back as they are; both backends write through `fast_writer`, which takes orjson's faster
path for values with only finite numbers). Response models do the same through pydantic's
`ser_json_inf_nan="strings"` (server.schemas). A metric batch may spell them any of the ways trackers do;
`READ_SPELLINGS` is what ingest accepts. The SDK's side of the wire is canary/nonfinite.py, with the same
three strings.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import orjson

NAN = "NaN"
INFINITY = "Infinity"
NEG_INFINITY = "-Infinity"

# The strings a metric value may be instead of a number, matched without regard to case ("NaN", "inf",
# "-Infinity", ...): trackers and loggers spell the non-finite floats every which way, and a spelling is never
# a reason to lose a batch. JSON null is NaN too (what JavaScript's JSON.stringify writes for NaN and the
# infinities).
READ_SPELLINGS = {
    "nan": math.nan,
    "inf": math.inf,
    "-inf": -math.inf,
    "infinity": math.inf,
    "-infinity": -math.inf,
}
# The same set as a JSON Schema pattern (ECMA regexes have no case-insensitive flag, hence the classes).
READ_PATTERN = "^([Nn][Aa][Nn]|-?[Ii][Nn][Ff]([Ii][Nn][Ii][Tt][Yy])?)$"


def spell(value: float) -> float | str:
    """One float as JSON can carry it: itself when finite, else its string spelling."""
    if math.isfinite(value):
        return value
    if math.isnan(value):
        return NAN
    return INFINITY if value > 0 else NEG_INFINITY


def spell_optional(value: float | None) -> float | str | None:
    """`spell`, with None (a missing value) left as null."""
    return None if value is None else spell(value)


def spell_column(values: np.ndarray) -> list[Any]:
    """A float column as a JSON list, non-finite values spelled (one pass over the few that are)."""
    out: list[Any] = values.tolist()
    for i in np.flatnonzero(~np.isfinite(values)).tolist():
        out[i] = spell(out[i])
    return out


def encode_nonfinite(value: Any) -> Any:
    """`value` with every NaN/±Infinity float (in mappings, lists and tuples too) replaced by its spelling."""
    if isinstance(value, float):
        return spell(value)
    if isinstance(value, Mapping):
        return {k: encode_nonfinite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [encode_nonfinite(v) for v in value]
    return value


def dumps(value: Any, **options: Any) -> str:
    """Strict JSON text of `value` (json.dumps `options` otherwise), non-finite numbers spelled.

    Only a value that really carries a non-finite number pays for the walk that spells it.
    """
    try:
        return json.dumps(value, allow_nan=False, **options)
    except ValueError:
        return json.dumps(encode_nonfinite(value), allow_nan=False, **options)


# orjson's types beyond plain JSON (datetimes, dataclasses) are refused as json.dumps refuses them, so a value
# the slow path cannot write is not written differently by the fast one.
_FAST_OPTIONS = orjson.OPT_NON_STR_KEYS | orjson.OPT_PASSTHROUGH_DATETIME | orjson.OPT_PASSTHROUGH_DATACLASS


_SEQUENCES = frozenset((list, tuple))


def _all_finite(values: list[Any] | tuple[Any, ...]) -> bool | None:
    """Whether a list of numbers (or of lists of numbers) holds only finite ones, in one C-level sum; None
    when it holds anything else. NaN and infinities carry through a sum, so a finite sum means finite
    terms (a sum that overflows is reported non-finite: the caller then takes its slow, exact path)."""
    if not values:
        return True
    try:
        if type(values[0]) in _SEQUENCES:
            if not set(map(type, values)) <= _SEQUENCES:  # a mapping would add up its keys, not its values
                return None
            total = sum(itertools.chain.from_iterable(values))
        else:
            total = sum(values)
        return math.isfinite(total)
    except (TypeError, OverflowError):  # not all numbers; an integer too large for a float
        return None


def has_nonfinite(value: Any) -> bool:
    """Whether `value` (mappings, lists and tuples walked) holds a NaN or an infinity anywhere."""
    stack = [value]
    while stack:
        item = stack.pop()
        if isinstance(item, float):
            if not math.isfinite(item):
                return True
        elif isinstance(item, Mapping):
            stack.extend(item.values())
        elif isinstance(item, list | tuple):
            finite = _all_finite(item)
            if finite is None:
                stack.extend(item)
            elif not finite:
                return True
    return False


def fast_writer(slow: Callable[[Any], str]) -> Callable[[Any], str]:
    """A JSON writer for database columns: orjson for a value with only finite numbers, `slow` for the rest.

    orjson writes NaN and the infinities as null, so a value that holds one goes to `slow` (which spells or
    keeps them as the backend needs); so does one orjson refuses (an integer past 64 bits, a lone surrogate).
    The collapse detectors' state, stored with every ingest batch, is mostly float histories: orjson writes it
    several times faster than the standard library.
    """

    def write(value: Any) -> str:
        if not has_nonfinite(value):
            try:
                return orjson.dumps(value, option=_FAST_OPTIONS).decode()
            except TypeError:  # orjson.JSONEncodeError is one
                pass
        return slow(value)

    return write
