"""Alembic environment: runs revisions against the URL the programmatic config carries."""

from __future__ import annotations

from alembic import context

from server.db import WRITE_OPTION, is_sqlite, make_engine
from server.models import Base

config = context.config
target_metadata = Base.metadata


def run_migrations_offline() -> None:
    """Emit SQL for the configured URL without connecting."""
    url = config.get_main_option("sqlalchemy.url")
    assert url is not None, "migrations need sqlalchemy.url in the Alembic config"
    context.configure(
        url=url,
        target_metadata=target_metadata,
        literal_binds=True,
        render_as_batch=is_sqlite(url),
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    """Connect and upgrade; on SQLite the transaction takes the write lock up front."""
    url = config.get_main_option("sqlalchemy.url")
    assert url is not None, "migrations need sqlalchemy.url in the Alembic config"
    engine = make_engine(url)
    try:
        with engine.execution_options(**{WRITE_OPTION: True}).connect() as connection:
            raw = connection.connection.dbapi_connection
            if is_sqlite(url) and raw is not None:
                # A batch migration rebuilds a table (copy, drop, rename); with foreign keys on, dropping the
                # old `jobs` would cascade-delete every job_events row. SQLite ignores this pragma inside a
                # transaction, so it is set on the raw connection before the migration's BEGIN.
                raw.execute("PRAGMA foreign_keys = OFF")
            context.configure(
                connection=connection,
                target_metadata=target_metadata,
                render_as_batch=is_sqlite(url),
            )
            with context.begin_transaction():
                context.run_migrations()
            if is_sqlite(url) and raw is not None:
                raw.execute("PRAGMA foreign_keys = ON")
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
