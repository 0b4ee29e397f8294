"""Writers of metric points as the loggers people use write them: JSON Lines (gzip) or CSV (gzip).

A point is {"step", "wall_time", "key", "value"}. Non-finite values are written as the logger in question
writes them: Python's json module writes the bare tokens NaN / Infinity (`encoding="python"`); pandas'
`to_json` and JavaScript's `JSON.stringify` write `null` (`encoding="null"`); a CSV writer writes Python's
`str(float)`: "nan", "inf", "-inf". The values themselves are never changed.
"""

from __future__ import annotations

import csv
import gzip
import json
import math
from pathlib import Path
from typing import Any

ENCODINGS = ("python", "null", "csv")


class PointsWriter:
    """Appends points to one gzip file in one of ENCODINGS."""

    def __init__(self, path: Path, encoding: str = "python") -> None:
        if encoding not in ENCODINGS:
            raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
        self.encoding = encoding
        self._fh = gzip.open(path, "wt", newline="")  # noqa: SIM115 - closed by close()
        self._csv: Any = None
        if encoding == "csv":
            self._csv = csv.writer(self._fh)
            self._csv.writerow(["step", "wall_time", "key", "value"])

    def write(self, step: int, wall_time: float, key: str, value: float) -> None:
        """One point; `value` exactly as training produced it."""
        if self._csv is not None:
            self._csv.writerow([int(step), round(wall_time, 4), key, repr(float(value))])
            return
        written: float | None = float(value)
        if self.encoding == "null" and not math.isfinite(value):
            written = None
        point = {"step": int(step), "wall_time": round(wall_time, 4), "key": key, "value": written}
        self._fh.write(json.dumps(point) + "\n")

    def close(self) -> None:
        self._fh.close()
