"""Non-finite numbers in the server's JSON: written "NaN", "Infinity", "-Infinity"; read in any spelling.

Plain JSON has no NaN or infinity, and Python's json writes bare `NaN`/`Infinity` tokens that browsers,
strict parsers and PostgreSQL's json type refuse. Everything the server writes spells them through this
module: API answers (`CanaryJSONResponse`, series columns, the metric key summaries), the 422s that echo a
value, JSON stored in the database, and the CSV export. Response models do the same through pydantic's
`ser_json_inf_nan="strings"` (server.schemas). A metric batch may spell them any of the ways trackers do;
`READ_SPELLINGS` is what ingest accepts. The SDK's side of the wire is canary/nonfinite.py, with the same
three strings.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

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
