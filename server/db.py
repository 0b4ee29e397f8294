"""The database: engine, sessions, the single writer path, and migrations to head.

SQLite is the embedded default; PostgreSQL (`postgresql+psycopg://…`) is the other supported database, with
the same schema and migrations. SQLite allows one writer at a time, so every write in this process goes through
`Database.write_lock` and opens its transaction with `BEGIN IMMEDIATE`: the write lock is taken up front, and
other processes (or a second server) wait on the busy timeout instead of failing with "database is locked"
halfway through a transaction. Reads use plain deferred transactions and never block behind writers (WAL).
On PostgreSQL the lock and the hooks are not needed for correctness (row locks and SKIP LOCKED are), but the
lock stays: one write at a time per server process keeps both backends behaving alike.
"""

from __future__ import annotations

import json
import threading
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from server import nonfinite
from server.settings import Settings

SQLITE_BUSY_TIMEOUT_MS = 30_000
SQLITE_CACHE_KIB = 32 * 1024
SQLITE_MMAP_BYTES = 256 * 1024 * 1024
WRITE_OPTION = "canary_write"
MIGRATIONS_DIR = Path(__file__).resolve().parent.parent / "migrations"


def is_sqlite(url: str) -> bool:
    """Whether a database URL points at SQLite."""
    return make_url(url).get_backend_name() == "sqlite"


def _install_sqlite_hooks(engine: Engine) -> None:
    """Turn on WAL, the busy timeout and foreign keys, and let us choose how each transaction begins."""

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn: Any, _record: Any) -> None:
        # pysqlite's own implicit BEGIN is switched off so the "begin" hook below decides the mode.
        dbapi_conn.isolation_level = None
        cursor = dbapi_conn.cursor()
        cursor.execute(f"PRAGMA busy_timeout = {SQLITE_BUSY_TIMEOUT_MS}")
        cursor.execute("PRAGMA journal_mode = WAL")
        # NORMAL in WAL mode syncs at checkpoints, not at every commit: the database never corrupts, but a
        # power loss (not a crash of the process) may drop the last few committed transactions.
        cursor.execute("PRAGMA synchronous = NORMAL")
        cursor.execute("PRAGMA foreign_keys = ON")
        # Page cache of up to SQLITE_CACHE_KIB per connection (the default is 2 MiB), reads through a memory
        # map of the file, and sorts and temporary indexes kept in memory.
        cursor.execute(f"PRAGMA cache_size = -{SQLITE_CACHE_KIB}")
        cursor.execute(f"PRAGMA mmap_size = {SQLITE_MMAP_BYTES}")
        cursor.execute("PRAGMA temp_store = MEMORY")
        cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Any) -> None:
        write = conn.get_execution_options().get(WRITE_OPTION, False)
        conn.exec_driver_sql("BEGIN IMMEDIATE" if write else "BEGIN")


# How each backend writes JSON columns. SQLite keeps Python's bare NaN/Infinity tokens, so its slow path is the
# standard library's own; PostgreSQL's json type refuses them, so its slow path spells them.
SQLITE_JSON_WRITER = nonfinite.fast_writer(json.dumps)
POSTGRES_JSON_WRITER = nonfinite.fast_writer(nonfinite.dumps)


def make_engine(database_url: str) -> Engine:
    """An engine for a database URL, with the SQLite settings Canary depends on."""
    if is_sqlite(database_url):
        path = make_url(database_url).database
        if path and path != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(
            database_url,
            connect_args={"check_same_thread": False, "timeout": SQLITE_BUSY_TIMEOUT_MS / 1000},
            pool_size=16,
            max_overflow=16,
            json_serializer=SQLITE_JSON_WRITER,
        )
        _install_sqlite_hooks(engine)
        return engine
    return create_engine(
        database_url,
        pool_pre_ping=True,
        pool_size=16,
        max_overflow=16,
        json_serializer=POSTGRES_JSON_WRITER,
    )


class FairLock:
    """A mutex granted in arrival order: a writer that just released it cannot take it again ahead of a waiter.

    A plain threading.Lock lets the releasing thread win the race to re-acquire, so a big ingest stored in
    slices could starve a heartbeat waiting between them. Here release hands the lock to the oldest waiter.
    """

    def __init__(self) -> None:
        self._guard = threading.Lock()
        self._held = False
        self._waiters: deque[threading.Lock] = deque()

    def acquire(self) -> bool:
        """Wait for the lock (after everyone who asked before)."""
        with self._guard:
            if not self._held:
                self._held = True
                return True
            turn = threading.Lock()
            turn.acquire()
            self._waiters.append(turn)
        try:
            turn.acquire()  # released by the holder's release(), which hands the lock over still held
        except BaseException:
            # Interrupted while waiting: leave the queue, or pass on a lock that was just handed over.
            with self._guard:
                if turn in self._waiters:
                    self._waiters.remove(turn)
                    raise
            self.release()
            raise
        return True

    def release(self) -> None:
        """Hand the lock to the oldest waiter, or free it."""
        with self._guard:
            if self._waiters:
                self._waiters.popleft().release()
            else:
                self._held = False

    @property
    def waiting(self) -> int:
        """How many threads wait for the lock now."""
        return len(self._waiters)

    def __enter__(self) -> FairLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


class Database:
    """One database: an engine, read and write session factories, and the lock that makes writes single-file."""

    def __init__(self, database_url: str) -> None:
        self.url = database_url
        self.engine = make_engine(database_url)
        self.sqlite = is_sqlite(database_url)
        self.sessionmaker = sessionmaker(bind=self.engine, expire_on_commit=False)
        self.write_sessionmaker = sessionmaker(
            bind=self.engine.execution_options(**{WRITE_OPTION: True}), expire_on_commit=False
        )
        self.write_lock = FairLock()

    @classmethod
    def from_settings(cls, settings: Settings) -> Database:
        """The database the settings name."""
        return cls(settings.db_url)

    @contextmanager
    def read(self) -> Iterator[Session]:
        """A read session (deferred transaction), closed at the end."""
        with self.sessionmaker() as session:
            yield session

    @contextmanager
    def write(self) -> Iterator[Session]:
        """The single writer path: hold the write lock, BEGIN IMMEDIATE, commit on success, roll back on error."""
        with self.write_lock, self.write_sessionmaker() as session:
            try:
                yield session
                session.commit()
            except BaseException:
                session.rollback()
                raise

    def dispose(self) -> None:
        """Close every pooled connection."""
        self.engine.dispose()


def alembic_config(database_url: str) -> Config:
    """A programmatic Alembic config pointing at the migrations package."""
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    # '%' is ConfigParser's interpolation character; URLs with escaped passwords contain it.
    cfg.set_main_option("sqlalchemy.url", database_url.replace("%", "%%"))
    return cfg


def run_migrations(database_url: str) -> None:
    """Upgrade the database to the newest schema revision."""
    if is_sqlite(database_url):
        path = make_url(database_url).database
        if path and path != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
    command.upgrade(alembic_config(database_url), "head")
