"""The Runs list reads a page of runs off an index, so its cost does not grow with every run stored."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from sqlalchemy import event

from server.db import Database
from server.models import Run
from server.services import runs as runs_service

pytestmark = pytest.mark.backends


@contextmanager
def statements(db: Database) -> Iterator[list[tuple[str, Any]]]:
    """Every SQL statement run on the database meanwhile, with its parameters."""
    seen: list[tuple[str, Any]] = []

    def record(_conn: Any, _cursor: Any, statement: str, parameters: Any, _context: Any, _many: bool) -> None:
        seen.append((statement, parameters))

    event.listen(db.engine, "before_cursor_execute", record)
    try:
        yield seen
    finally:
        event.remove(db.engine, "before_cursor_execute", record)


def page_query(db: Database, **kwargs: Any) -> tuple[str, Any]:
    """The statement list_runs reads its page of runs with."""
    with statements(db) as seen, db.read() as session:
        runs_service.list_runs(session, limit=50, config_paths=[], latest_keys=[], **kwargs)
    pages = [(sql, params) for sql, params in seen if "FROM runs" in sql and "LIMIT" in sql.upper()]
    assert len(pages) == 1, seen
    return pages[0]


def plan_of(db: Database, sql: str, params: Any) -> str:
    """The query plan as text; on PostgreSQL with sorts and sequential scans priced out, so the plan shows
    whether an index can give the order at all (on a small table it would rightly sort instead)."""
    with db.read() as session:
        conn = session.connection()
        if db.sqlite:
            rows = conn.exec_driver_sql(f"EXPLAIN QUERY PLAN {sql}", params).all()
            return "\n".join(str(r[-1]) for r in rows)
        conn.exec_driver_sql("SET LOCAL enable_sort = off")
        conn.exec_driver_sql("SET LOCAL enable_seqscan = off")
        return "\n".join(str(r[0]) for r in conn.exec_driver_sql(f"EXPLAIN {sql}", params).all())


def seed(db: Database, n: int = 30) -> None:
    start = datetime(2026, 1, 1, tzinfo=UTC)
    with db.write() as session:
        for i in range(n):
            session.add(
                Run(project="p", name=f"r{i}", status="succeeded", created_at=start + timedelta(hours=i))
            )


def test_runs_list_default_page_reads_the_created_at_index(db: Database) -> None:
    seed(db)
    sql, params = page_query(db)
    plan = plan_of(db, sql, params)
    assert "ix_runs_created_at_id" in plan, plan
    assert "TEMP B-TREE" not in plan, plan
    assert "Sort" not in plan, plan


def test_runs_list_pages_in_order_newest_first(db: Database) -> None:
    seed(db)
    with db.read() as session:
        first, total = runs_service.list_runs(session, limit=10, config_paths=[], latest_keys=[])
        second, _ = runs_service.list_runs(session, limit=10, offset=10, config_paths=[], latest_keys=[])
        oldest, _ = runs_service.list_runs(
            session, limit=5, sort="created_at", config_paths=[], latest_keys=[]
        )
        named, _ = runs_service.list_runs(session, limit=30, sort="-name", config_paths=[], latest_keys=[])
    assert total == 30
    assert [r["name"] for r in first + second] == [f"r{i}" for i in range(29, 9, -1)]
    assert [r["name"] for r in oldest] == [f"r{i}" for i in range(5)]
    assert [r["name"] for r in named] == sorted((f"r{i}" for i in range(30)), reverse=True)
