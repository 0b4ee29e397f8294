"""A run's series as one long table (step, wall_time, key, value), written as CSV or Parquet."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.errors import InvalidInputError, NotFoundError
from server.metrics.batch import MAX_STEP
from server.metrics.points import read_points
from server.models import MetricKey, Run
from server.nonfinite import spell

# A spreadsheet runs a cell that starts with one of these as a formula (OWASP, "CSV Injection").
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")
FORMATS = ("csv", "parquet")
MEDIA_TYPES = {"csv": "text/csv; charset=utf-8", "parquet": "application/vnd.apache.parquet"}
COLUMNS = ("step", "wall_time", "key", "value")


@dataclass
class LongTable:
    """Every exported point, one row each, ordered by key then step."""

    step: np.ndarray
    wall_time: np.ndarray
    key: list[str]
    value: np.ndarray


def parse_keys(raw: str | None) -> list[str] | None:
    """The comma-separated `keys` query parameter as a list; None (every series) when absent or empty."""
    if raw is None or not raw.strip():
        return None
    return [k.strip() for k in raw.split(",") if k.strip()]


def long_table(session: Session, *, run_id: int, keys: Sequence[str] | None = None) -> LongTable:
    """The run's points of `keys` (every series when None); NotFoundError for an unknown run or key."""
    if session.scalar(select(Run.id).where(Run.id == run_id)) is None:
        raise NotFoundError("run", run_id)
    stmt = select(MetricKey).where(MetricKey.run_id == run_id).order_by(MetricKey.key)
    rows = list(session.scalars(stmt).all())
    if keys is not None:
        by_name = {row.key: row for row in rows}
        missing = [k for k in keys if k not in by_name]
        if missing:
            raise NotFoundError("metric", f"{', '.join(repr(k) for k in missing)} of run {run_id}")
        rows = [by_name[k] for k in dict.fromkeys(keys)]
    conn = session.connection()
    steps, walls, values, names = [], [], [], []
    for row in rows:
        s, v, w = read_points(conn, row.id, 0, MAX_STEP)
        steps.append(s)
        values.append(v)
        walls.append(w)
        names += [row.key] * int(s.size)
    if not steps:
        empty = np.zeros(0, dtype=np.float64)
        return LongTable(np.zeros(0, dtype=np.int64), empty, [], empty)
    return LongTable(np.concatenate(steps), np.concatenate(walls), names, np.concatenate(values))


def spreadsheet_text(text: str) -> str:
    """A text cell as a spreadsheet will show it, not run it: one starting like a formula gets a leading `'`.

    Every CSV the server writes passes its text cells (metric names, labels, config values) through this;
    numbers it wrote itself are left alone, so `-1.5` stays a number.
    """
    return "'" + text if text.startswith(FORMULA_STARTS) else text


def _csv_number(x: float) -> str:
    spelled = spell(x)
    return spelled if isinstance(spelled, str) else repr(spelled)


def to_csv(table: LongTable) -> bytes:
    """The table as CSV with a header; non-finite values spelled NaN, Infinity, -Infinity as in the API.

    A key a spreadsheet would take for a formula (`=HYPERLINK(…)`) is written escaped (spreadsheet_text).
    """
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(COLUMNS)
    for step, wall, key, value in zip(
        table.step.tolist(), table.wall_time.tolist(), table.key, table.value.tolist(), strict=True
    ):
        writer.writerow(
            (step, "" if math.isnan(wall) else repr(wall), spreadsheet_text(key), _csv_number(value))
        )
    return out.getvalue().encode("utf-8")


def to_parquet(table: LongTable) -> bytes:
    """The table as a Parquet file (key dictionary-encoded; NaN and infinities kept as floats)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as exc:  # pragma: no cover - pyarrow ships with rerun-sdk
        raise InvalidInputError(
            f"Parquet export needs pyarrow on the server ({exc}); use format=csv", loc=("query", "format")
        ) from None
    arrow = pa.table(
        {
            "step": pa.array(table.step, type=pa.int64()),
            "wall_time": pa.array(table.wall_time, type=pa.float64()),
            "key": pa.array(table.key, type=pa.string()).dictionary_encode(),
            "value": pa.array(table.value, type=pa.float64()),
        }
    )
    sink = io.BytesIO()
    pq.write_table(arrow, sink)
    return sink.getvalue()


def export_run(
    session: Session, *, run_id: int, fmt: str, keys: Sequence[str] | None = None
) -> tuple[bytes, str, str]:
    """The run's series in `fmt`: (body, media type, file name)."""
    if fmt not in FORMATS:
        raise InvalidInputError(f"format={fmt!r} is unknown; use csv or parquet", loc=("query", "format"))
    table = long_table(session, run_id=run_id, keys=keys)
    body = to_csv(table) if fmt == "csv" else to_parquet(table)
    return body, MEDIA_TYPES[fmt], f"run-{run_id}.{fmt}"
