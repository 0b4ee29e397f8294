"""Non-finite numbers in JSON, spelled as the Canary API spells them: "NaN", "Infinity", "-Infinity".

Plain JSON has no NaN or infinity: Python's json writes bare `NaN`/`Infinity` tokens that strict parsers
and browsers refuse. The server writes and reads these three strings, so everything on the client side that
writes or reads JSON goes through this module: request bodies and spooled batches, answers from the API,
`canary train --log-jsonl`, `canary doctor --json` and the other `--json` outputs. One spelling, the API's.
(Reading other tools' logs, which spell them many ways, is canary/logreaders.py's job.)
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from typing import Any

NAN = "NaN"
INFINITY = "Infinity"
NEG_INFINITY = "-Infinity"
_DECODE = {NAN: math.nan, INFINITY: math.inf, NEG_INFINITY: -math.inf}


def spell(value: float) -> float | str:
    """One float as JSON can carry it: itself when finite, else its string spelling."""
    if math.isfinite(value):
        return value
    if value != value:
        return NAN
    return INFINITY if value > 0 else NEG_INFINITY


def encode_nonfinite(obj: Any) -> Any:
    """Return `obj` with every NaN/±Inf float (in mappings, lists and tuples too) replaced by its spelling."""
    if isinstance(obj, float):
        return spell(obj)
    if isinstance(obj, Mapping):
        return {k: encode_nonfinite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [encode_nonfinite(v) for v in obj]
    return obj


def decode_nonfinite(obj: Any) -> Any:
    """Return `obj` with the strings "NaN", "Infinity", "-Infinity" turned back into floats."""
    if isinstance(obj, str):
        return _DECODE.get(obj, obj)
    if isinstance(obj, dict):
        return {k: decode_nonfinite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [decode_nonfinite(v) for v in obj]
    return obj


def dumps(body: Any) -> bytes:
    """A request body (or a spooled batch) as compact strict JSON bytes, non-finite floats spelled."""
    try:
        return json.dumps(body, allow_nan=False, separators=(",", ":")).encode()
    except ValueError:
        # Rare path: only bodies that actually hold a NaN or an infinity pay for the walk.
        return json.dumps(encode_nonfinite(body), allow_nan=False, separators=(",", ":")).encode()


def to_text(obj: Any, *, indent: int | None = None, default: Callable[[Any], Any] | None = None) -> str:
    """`obj` as strict JSON text for a person or a file (a `--json` output, a JSON Lines row)."""
    return json.dumps(encode_nonfinite(obj), indent=indent, allow_nan=False, default=default)
