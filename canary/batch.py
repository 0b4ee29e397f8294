"""The wire batch: the columnar body of POST /api/runs/{id}/metrics, and the names and steps it may carry.

A `Batch` is what `Run` cuts from its buffer and what `Delivery` sends, spools and, when the server refuses
some of it for good, splits: `isolate_refused` cuts out exactly the key or point a 422 names (else halves
the batch) so the refused points never hold up the rest. `canary sync` uses the same cut for spooled files.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from typing import Any

from canary.errors import ServerError
from canary.nonfinite import dumps

try:
    import orjson
except ImportError:  # an optional speed-up: the stdlib encoder writes the same batches, 15-20x slower
    orjson = None  # type: ignore[assignment]

MAX_KEY_LENGTH = 256  # what the server's ingest accepts
MAX_STEP = 2**53  # likewise: steps stay exact in a float64 (and in the browser that draws them)
# The names the server's ingest accepts (server/ingest.py KEY_PATTERN, the same text; a test holds them
# equal): no control characters, no lone UTF-16 surrogates, no white space at either end. Checked when a name
# is first logged, so a bad name is the script's error at once, not a batch the server refuses later.
_SPACE = "\\t\\n\\v\\f\\r \\x85\\xa0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000\\ufeff"
_CONTROL = "\\x00-\\x1f\\x7f-\\x9f\\ud800-\\udfff"
KEY_PATTERN = f"^[^{_SPACE}{_CONTROL}]([^{_CONTROL}]*[^{_SPACE}{_CONTROL}])?$"
_KEY = re.compile(KEY_PATTERN)
_BAD_KEY_CHAR = re.compile(f"[{_CONTROL}]")
EMPTY_BATCH = b'{"keys":[],"key":[],"step":[],"value":[]}'
# The fields of a refused batch whose index names one point (a 422's loc is ["body", field, index]).
_POINT_FIELDS = ("key", "step", "value", "wall_time")


def key_problem(key: object) -> str | None:
    """Why the server would refuse this metric name, or None when it is fine."""
    if not isinstance(key, str) or not key.strip():
        return f"metric names must be non-empty strings, got {key!r}"
    if len(key) > MAX_KEY_LENGTH:
        return f"metric name {key[:40]!r}… is {len(key)} characters; at most {MAX_KEY_LENGTH}"
    if _KEY.fullmatch(key) is None:
        bad = _BAD_KEY_CHAR.search(key)
        if bad is None:
            return f"metric name {key!r} starts or ends with white space"
        char = bad.group()
        what = "a lone UTF-16 surrogate" if "\ud800" <= char <= "\udfff" else "a control character"
        return (
            f"metric name {key!r} holds {what} (U+{ord(char):04X} at position {bad.start()}); "
            "a metric name must be printable text"
        )
    return None


# -- batches --------------------------------------------------------------------------------------------


class Batch:
    """A columnar batch of points, exactly the body of POST /api/runs/{id}/metrics."""

    __slots__ = ("key", "keys", "step", "value", "wall_time")

    def __init__(
        self, keys: list[str], key: list[int], step: list[int], value: list[float], wall_time: list[float]
    ) -> None:
        self.keys = keys
        self.key = key
        self.step = step
        self.value = value
        self.wall_time = wall_time

    def __len__(self) -> int:
        return len(self.step)

    def body(self) -> dict[str, Any]:
        """The JSON body for the ingest endpoint."""
        return {
            "keys": self.keys,
            "key": self.key,
            "step": self.step,
            "value": self.value,
            "wall_time": self.wall_time,
        }

    def encode(self) -> bytes:
        """Strict JSON bytes, non-finite values spelled as strings."""
        if orjson is not None and _finite(self.value) and _finite(self.wall_time):
            # orjson writes NaN and infinity as null, which the server would read as NaN (losing an
            # infinity's sign), so it only gets columns that hold none; it refuses an int beyond 64 bits.
            try:
                return orjson.dumps(self.body())
            except orjson.JSONEncodeError:
                pass
        return dumps(self.body())

    @classmethod
    def decode(cls, payload: bytes) -> Batch:
        """A batch back from its JSON bytes (non-finite values stay as their strings, which the server takes)."""
        body = json.loads(payload)
        return cls(body["keys"], body["key"], body["step"], body["value"], body["wall_time"])

    def split(self) -> tuple[Batch, Batch]:
        """Two halves, in order: for a batch the server refused as too big, or to isolate a bad point."""
        h = len(self) // 2
        return (
            Batch(self.keys, self.key[:h], self.step[:h], self.value[:h], self.wall_time[:h]),
            Batch(self.keys, self.key[h:], self.step[h:], self.value[h:], self.wall_time[h:]),
        )

    def take(self, rows: Sequence[int], keys: list[str] | None = None) -> Batch:
        """The points at these positions, in order; with `keys`, renumbered to name the same keys in that list."""
        if keys is None:
            return Batch(
                self.keys,
                [self.key[i] for i in rows],
                [self.step[i] for i in rows],
                [self.value[i] for i in rows],
                [self.wall_time[i] for i in rows],
            )
        where = {name: j for j, name in enumerate(keys)}
        renumber = [where.get(name, -1) for name in self.keys]
        return Batch(
            keys,
            [renumber[self.key[i]] for i in rows],
            [self.step[i] for i in rows],
            [self.value[i] for i in rows],
            [self.wall_time[i] for i in rows],
        )

    def compact(self) -> Batch:
        """The same points naming only the keys they use (the server refuses a batch for any bad name listed)."""
        used = sorted(set(self.key))
        if len(used) == len(self.keys):
            return self
        return self.take(range(len(self)), [self.keys[i] for i in used])

    def without_key(self, index: int) -> tuple[Batch, Batch]:
        """(every point of the other keys, which no longer lists keys[index]; the points of keys[index])."""
        name = self.keys[index]
        mine = [i for i, k in enumerate(self.key) if k == index]
        others = [i for i, k in enumerate(self.key) if k != index]
        rest = self.take(others, [k for j, k in enumerate(self.keys) if j != index])
        return rest, self.take(mine, [name])

    def without_point(self, index: int) -> tuple[Batch, Batch]:
        """(every point but the one at `index`; that point alone)."""
        return self.take([i for i in range(len(self)) if i != index]), self.take([index])


def _finite(column: list[Any]) -> bool:
    """Whether every number of a column is finite (False too for a column holding strings or huge ints).

    One C-speed sum instead of a test per point: a NaN or an infinity anywhere makes the sum non-finite,
    and so, harmlessly, does an overflow, which only sends the batch down the slower, spelling path.
    """
    try:
        return math.isfinite(sum(column))
    except (TypeError, OverflowError):
        return False


def isolate_refused(batch: Batch, exc: ServerError) -> tuple[list[Batch], Batch | None]:
    """After the server refused `batch` for good: what to send instead, in order, and what to set aside.

    A 422 that names a key (keys[i]) or a point (value[j], step[j], ...) sets aside exactly that and sends the
    rest; a 413 or a 422 that names neither is halved until the bad point stands alone; any other refusal
    (a run that is gone, a conflict) sets the whole batch aside.
    """
    field, index = _refused_at(exc)
    if field == "keys" and index is not None and 0 <= index < len(batch.keys):
        rest, refused = batch.without_key(index)
        return ([rest] if len(rest) else []), refused
    if field in _POINT_FIELDS and index is not None and 0 <= index < len(batch):
        rest, refused = batch.without_point(index)
        return ([rest] if len(rest) else []), refused
    if exc.status in (413, 422) and len(batch) > 1:
        return list(batch.split()), None
    return [], batch


def _refused_at(exc: ServerError) -> tuple[str | None, int | None]:
    """The field and index a 422 names first, as ingest's loc ["body", field, index] gives them."""
    detail = exc.detail
    if exc.status != 422 or not isinstance(detail, list) or not detail or not isinstance(detail[0], dict):
        return None, None
    loc = detail[0].get("loc")
    if not isinstance(loc, list) or len(loc) != 3 or loc[0] != "body":
        return None, None
    field, index = loc[1], loc[2]
    if not isinstance(field, str) or type(index) is not int:
        return None, None
    return field, index
