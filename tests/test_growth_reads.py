"""Reads whose cost must not grow with the store: a long series and a Compare read go through the rollups."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
from sqlalchemy import event

from server.db import Database
from server.metrics import compare_reads, dialect, points, rollups, series
from server.metrics.batch import validate_batch
from server.metrics.store import store_batch
from server.models import Run

pytestmark = pytest.mark.backends


@contextmanager
def statements(db: Database) -> Iterator[list[str]]:
    """Every SQL statement run through SQLAlchemy meanwhile."""
    seen: list[str] = []

    def record(_conn: Any, _cursor: Any, statement: str, *_args: Any) -> None:
        seen.append(statement)

    event.listen(db.engine, "before_cursor_execute", record)
    try:
        yield seen
    finally:
        event.remove(db.engine, "before_cursor_execute", record)


class TracingCursor:
    """A DBAPI cursor that records each statement it runs."""

    def __init__(self, cursor: Any, seen: list[str]) -> None:
        self._cursor, self._seen = cursor, seen

    def execute(self, statement: str, *args: Any) -> Any:
        self._seen.append(statement)
        return self._cursor.execute(statement, *args)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._cursor, name)


@contextmanager
def raw_statements(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[str]]:
    """Every statement the metric reads run on raw DBAPI cursors meanwhile (those bypass SQLAlchemy's events)."""
    seen: list[str] = []
    original = dialect.raw_cursor

    @contextmanager
    def traced(conn: Any) -> Iterator[Any]:
        with original(conn) as cursor:
            yield TracingCursor(cursor, seen)

    for module in (points, rollups, compare_reads):
        monkeypatch.setattr(module, "raw_cursor", traced)
    yield seen


def long_run(db: Database, n: int = 40_000) -> int:
    with db.write() as session:
        run = Run(project="growth", status="succeeded")
        session.add(run)
        session.flush()
        run_id = run.id
    steps = list(range(0, 2 * n, 2))
    body = {"keys": ["r"], "key": [0] * n, "step": steps, "value": np.sin(np.arange(n) / 300.0).tolist()}
    with db.write() as session:
        store_batch(session, run_id=run_id, batch=validate_batch(body))
    return run_id


def scans_points(statements: list[str]) -> list[str]:
    """Statements that read a range of metric_points (a lookup of one step by key and step is fine)."""
    return [s for s in statements if "metric_points" in s and "step = " not in s]


def test_long_series_read_never_scans_metric_points(db: Database, monkeypatch: pytest.MonkeyPatch) -> None:
    run_id = long_run(db)
    with raw_statements(monkeypatch) as raw, statements(db) as orm, db.read() as session:
        for x in ("step", "wall_time"):
            answer = series.series_view(session, run_id=run_id, key="r", x=x, max_points=1_000)
            assert answer["downsampled"]
    assert any("metric_rollups" in s for s in raw)
    assert scans_points(raw + orm) == []


def test_compare_read_of_long_series_never_scans_metric_points(
    db: Database, monkeypatch: pytest.MonkeyPatch
) -> None:
    run_id = long_run(db)
    cache = compare_reads.ReadCache()
    with db.read() as session:
        summaries = compare_reads.series_summaries(session, [run_id], ["r"])
    want = compare_reads.SeriesRead(run_id, "r", "step", compare_reads.read_budget(200))
    with raw_statements(monkeypatch) as raw, statements(db) as orm, db.read() as session:
        got = compare_reads.prefetch(session, [(want, summaries[(run_id, "r")])], cache=cache)
    xs, _values = got[want]
    assert xs[0] == 0
    assert xs[-1] == 2 * 40_000 - 2
    assert scans_points(raw + orm) == []
