"""The databases tests/conftest.py hands out: each a copy at head of one migrated database, and a test's own."""

from __future__ import annotations

from pathlib import Path

import pytest
import sqlalchemy as sa
from alembic.script import ScriptDirectory
from conftest import PostgresDatabases

from server.db import Database, alembic_config
from server.settings import Settings

# Each database test runs on SQLite and on PostgreSQL (see tests/conftest.py).
pytestmark = pytest.mark.backends


def stored_revision_and_runs(url: str) -> tuple[str, int]:
    """The revision stamped in the database at `url`, and how many runs it holds."""
    engine = sa.create_engine(url, poolclass=sa.pool.NullPool)
    try:
        with engine.connect() as conn:
            revision = str(conn.execute(sa.text("SELECT version_num FROM alembic_version")).scalar_one())
            return revision, int(conn.execute(sa.text("SELECT count(*) FROM runs")).scalar_one())
    finally:
        engine.dispose()


def head_template_url(backend: str, sqlite_at_head: Path, request: pytest.FixtureRequest) -> str:
    """The URL of the migrated database this test's database was copied from."""
    if backend == "sqlite":
        return f"sqlite:///{sqlite_at_head}"
    server: PostgresDatabases = request.getfixturevalue("postgres_server")
    assert server.head_template is not None
    return server.url_of(server.head_template)


def test_a_test_database_is_at_head_and_what_it_stores_stays_its_own(
    db: Database, db_url: str, backend: str, sqlite_at_head: Path, request: pytest.FixtureRequest
) -> None:
    head = ScriptDirectory.from_config(alembic_config(db_url)).get_current_head()
    assert stored_revision_and_runs(db_url) == (head, 0)
    with db.engine.begin() as conn:
        conn.execute(
            sa.text(
                "INSERT INTO runs (project, tags, config, status, source, summary, created_at) "
                "VALUES ('p', '[]', '{}', 'running', 'sdk', '{}', '2026-01-01 09:00:00')"
            )
        )
    assert stored_revision_and_runs(db_url) == (head, 1)
    # The copy's rows never reach the database the next test copies.
    assert stored_revision_and_runs(head_template_url(backend, sqlite_at_head, request)) == (head, 0)


def test_the_settings_database_is_at_head_before_the_app_starts(settings: Settings) -> None:
    head = ScriptDirectory.from_config(alembic_config(settings.db_url)).get_current_head()
    assert stored_revision_and_runs(settings.db_url) == (head, 0)
