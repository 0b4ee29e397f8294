"""One logged scalar, and how the log readers read a value: numbers and every spelling of a non-finite one.

Shared by canary.logreaders (JSON Lines, CSV, TensorBoard) and canary.sb3_logs (SB3's text log, Monitor files
and evaluations), which read other tools' files; canary.nonfinite is how Canary writes non-finite numbers itself.
"""

from __future__ import annotations

import gzip
import io
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from canary.errors import CanaryError

MAX_STEP = 2**53  # the largest step the server stores (every integer up to it is exact as a float)

# Spellings of a non-finite value, compared lower-cased. A JSON `null` and an empty CSV cell are NaN too: pandas'
# to_json, JavaScript's JSON.stringify(NaN) and many loggers write a NaN or an infinity as null, pandas' to_csv as
# an empty cell. A non-finite point is a signal (often the collapse itself), never a reason to reject a log.
_NON_FINITE_STRINGS = {
    "nan": math.nan,
    "+nan": math.nan,
    "-nan": math.nan,
    "null": math.nan,
    "none": math.nan,
    "": math.nan,
    "infinity": math.inf,
    "+infinity": math.inf,
    "-infinity": -math.inf,
    "inf": math.inf,
    "+inf": math.inf,
    "-inf": -math.inf,
}


@dataclass(frozen=True)
class Point:
    """One logged scalar."""

    step: int
    wall_time: float | None
    key: str
    value: float


def parse_value(raw: Any, *, where: str) -> float:
    """A metric value from a number or one of the non-finite spellings; anything else is an error naming `where`."""
    if raw is None:
        return math.nan
    if isinstance(raw, bool):
        raise CanaryError(f"{where}: value must be a number, got a boolean")
    if isinstance(raw, int | float):
        return float(raw)
    if isinstance(raw, str):
        text = raw.strip()
        special = _NON_FINITE_STRINGS.get(text.lower())
        if special is not None:
            return special
        try:
            return float(text)
        except ValueError:
            pass
    raise CanaryError(f"{where}: value must be a number, null or NaN/Infinity/-Infinity, got {raw!r}")


def open_text(path: Path) -> IO[str]:
    """A log file as text, gzip or plain (told by its first bytes, not its name), without a leading byte-order
    mark (Excel and Windows PowerShell write one before a CSV's header, which would otherwise hide its step)."""
    with path.open("rb") as probe:
        magic = probe.read(2)
    if magic == b"\x1f\x8b":
        return io.TextIOWrapper(gzip.open(path, "rb"), encoding="utf-8-sig")
    return path.open("r", encoding="utf-8-sig")


class Lines:
    """A text file's lines as they are read, knowing whether the last one given out was cut short (no newline).

    A line without its newline can only be a file's last: the writer stopped in the middle of it (a run killed
    mid-write, a disk that filled), which is what a log of a run that died often ends with.
    """

    def __init__(self, lines: Iterable[str]) -> None:
        self._lines = iter(lines)
        self.last = ""

    def __iter__(self) -> Lines:
        return self

    def __next__(self) -> str:
        self.last = next(self._lines)
        return self.last

    @property
    def torn(self) -> bool:
        """Whether the last line given out ends the file without its newline."""
        return bool(self.last) and not self.last.endswith(("\n", "\r"))


class TornOnly(list[str]):
    """A `skipped` list for a strict read: it notes a torn last line, and any other bad line is still an error."""


def leave_out(exc: CanaryError, skipped: list[str] | None, *, torn: bool) -> None:
    """What a line that cannot be read does: it is an error, unless `skipped` collects it (and its reason) or it
    is the file's torn last line, the end of a write that stopped, which is left out and noted in `skipped`."""
    if torn:
        if skipped is not None:
            skipped.append(f"{exc} (the end of the file, cut short by a write that stopped: left out)")
        return
    if skipped is None or isinstance(skipped, TornOnly):
        raise exc
    skipped.append(str(exc))
