"""Shared fixtures: a migrated database, settings, an in-process client, and a real server subprocess.

The database-facing fixtures run on SQLite by default. A module marked `pytestmark = pytest.mark.backends`
runs each of its database tests twice, on SQLite and on PostgreSQL: the `backend` fixture is parametrized,
and on PostgreSQL every test gets a database of its own on the server CANARY_TEST_POSTGRES_URL names
(`scripts/test-postgres.sh` starts a throwaway one; `make test` runs the suite inside it), dropped after.
Without that variable the PostgreSQL half skips and says why.

`make test` runs the suite in two processes (pytest-xdist, whole files each), so nothing here may be shared
between test processes: ports are picked free and checked, data lives under tmp_path, databases are unique.
"""

from __future__ import annotations

import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import closing
from pathlib import Path
from typing import Any

import httpx
import psutil
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url
from sqlalchemy.pool import NullPool

from server.app import create_app
from server.db import Database, run_migrations
from server.settings import Settings

TEST_TOKEN = "test-token-0123456789"
REPO_ROOT = Path(__file__).resolve().parent.parent
BACKENDS = ("sqlite", "postgres")
POSTGRES_ENV = "CANARY_TEST_POSTGRES_URL"

# `make test` runs two test processes on two cores (pytest-xdist): a second torch/BLAS thread in each process,
# or in each server and worker they start, only contends for a core. Set before any test module imports torch.
os.environ.setdefault("OMP_NUM_THREADS", "1")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "backends: run the module's database tests on SQLite and on PostgreSQL (`backend` fixture)"
    )


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "backend" in metafunc.fixturenames and metafunc.definition.get_closest_marker("backends"):
        metafunc.parametrize("backend", BACKENDS, indirect=True)


class PostgresDatabases:
    """Creates uniquely named databases on one PostgreSQL server and drops them all at close()."""

    def __init__(self, admin_url: str) -> None:
        self.admin_url = admin_url
        self.engine = create_engine(admin_url, isolation_level="AUTOCOMMIT", poolclass=NullPool)
        self.names: list[str] = []
        self.head_template: str | None = None

    def url_of(self, name: str) -> str:
        """The URL of database `name` on this server."""
        return make_url(self.admin_url).set(database=name).render_as_string(hide_password=False)

    def create(self, *, at_head: bool = False) -> str:
        """A new database, empty or (at_head) a copy of one migrated to head; returns its URL."""
        name = f"canary_test_{uuid.uuid4().hex[:12]}"
        template = f' TEMPLATE "{self._head_template()}"' if at_head else ""
        with self.engine.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"{template}'))
        self.names.append(name)
        return self.url_of(name)

    def _head_template(self) -> str:
        # Migrating a database takes seconds on a busy machine and copying one a fraction of that, so the
        # migrations run into one database per test process and each test that wants a database at head
        # gets a copy of it (PostgreSQL copies a template's files; nothing may be connected to it then).
        if self.head_template is None:
            name = f"canary_head_{uuid.uuid4().hex[:12]}"
            with self.engine.connect() as conn:
                conn.execute(text(f'CREATE DATABASE "{name}"'))
            self.head_template = name
            run_migrations(self.url_of(name))
        return self.head_template

    def drop_all(self) -> None:
        """Drop every database this object created (closing whatever is still connected to them)."""
        with self.engine.connect() as conn:
            for name in self.names:
                conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        self.names.clear()

    def close(self) -> None:
        self.drop_all()
        if self.head_template is not None:
            with self.engine.connect() as conn:
                conn.execute(text(f'DROP DATABASE IF EXISTS "{self.head_template}" WITH (FORCE)'))
            self.head_template = None
        self.engine.dispose()


@pytest.fixture(scope="session")
def postgres_server() -> Iterator[PostgresDatabases]:
    """The PostgreSQL server the tests may use; skips when CANARY_TEST_POSTGRES_URL is unset or unreachable."""
    url = os.environ.get(POSTGRES_ENV)
    if not url:
        pytest.skip(
            f"PostgreSQL half skipped: {POSTGRES_ENV} is unset (`make test` starts a throwaway server "
            "with scripts/test-postgres.sh when the postgresql package is installed)"
        )
    databases = PostgresDatabases(url)
    try:
        with databases.engine.connect() as conn:
            conn.execute(text("SELECT 1"))
    except Exception as exc:  # any driver or network error: say which server and why
        databases.engine.dispose()
        pytest.skip(f"PostgreSQL half skipped: cannot connect to {POSTGRES_ENV}: {exc}")
    yield databases
    databases.close()


@pytest.fixture
def backend(request: pytest.FixtureRequest) -> str:
    """The database backend of this test: "sqlite", unless the module is marked `backends`."""
    return str(getattr(request, "param", "sqlite"))


@pytest.fixture
def fresh_database(backend: str, request: pytest.FixtureRequest) -> Iterator[Callable[..., str | None]]:
    """Makes new PostgreSQL databases for this test (dropped after it); None on SQLite (a file per data dir).

    `fresh_database()` is an empty database; `fresh_database(at_head=True)` one migrated to head.
    """
    if backend != "postgres":
        yield lambda *, at_head=False: None
        return
    server: PostgresDatabases = request.getfixturevalue("postgres_server")

    def make(*, at_head: bool = False) -> str:
        return server.create(at_head=at_head)

    yield make
    server.drop_all()


@pytest.fixture(scope="session")
def sqlite_at_head(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One SQLite file migrated to head for this test process; `copy_database` gives each test its own copy.

    Migrating takes seconds on a busy machine and copying a fraction of a millisecond. The migrations from an
    empty database stay tested: every live server runs them at its start, and tests/test_migrations.py.
    """
    path = tmp_path_factory.mktemp("head") / "canary.db"
    run_migrations(f"sqlite:///{path}")
    return path


def copy_database(source: Path, target: Path) -> None:
    """Copy SQLite file `source` to `target` (a new file) through SQLite's backup, so a WAL is never left out."""
    target.parent.mkdir(parents=True, exist_ok=True)
    with closing(sqlite3.connect(source)) as src, closing(sqlite3.connect(target)) as dst:
        src.backup(dst)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@pytest.fixture
def db_url(tmp_path: Path, fresh_database: Callable[..., str | None], sqlite_at_head: Path) -> str:
    """A fresh database (a SQLite file, or a new PostgreSQL database), migrated to head, as a URL."""
    url = fresh_database(at_head=True)
    if url is None:
        copy_database(sqlite_at_head, tmp_path / "canary.db")
        url = f"sqlite:///{tmp_path / 'canary.db'}"
    return url


@pytest.fixture
def db(db_url: str) -> Iterator[Database]:
    """A Database on the migrated temporary file (for service-level tests)."""
    database = Database(db_url)
    yield database
    database.dispose()


@pytest.fixture
def settings(tmp_path: Path, fresh_database: Callable[..., str | None], sqlite_at_head: Path) -> Settings:
    """Settings rooted in tmp_path, with a known token and a reaper that never fires on its own in a test.

    Their database is at head already (a copy, see `sqlite_at_head`): create_app finds nothing to migrate.
    """
    url = fresh_database(at_head=True)
    if url is None:
        copy_database(sqlite_at_head, tmp_path / "data" / "canary.db")
    return Settings(data_dir=tmp_path / "data", token=TEST_TOKEN, reaper_interval_s=3600, database_url=url)


@pytest.fixture
def token() -> str:
    """The token the `client` fixture's server enforces."""
    return TEST_TOKEN


@pytest.fixture
def auth_headers(token: str) -> dict[str, str]:
    """Headers that authorize a write against `client`."""
    return {"Authorization": f"Bearer {token}"}


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:
    """A TestClient on create_app(settings); `client.token` and `client.auth` hold what writes need.

    No Authorization header is sent by default, so tests say which requests are authorized.
    """
    app = create_app(settings)
    with TestClient(app) as test_client:
        test_client.token = TEST_TOKEN  # type: ignore[attr-defined]
        test_client.auth_headers = {"Authorization": f"Bearer {TEST_TOKEN}"}  # type: ignore[attr-defined]
        yield test_client


PORT_TRIES = 3


class PortTaken(Exception):
    """The port a server was to listen on was taken by something else before it could bind it."""


class LiveServer:
    """A real `python -m server` subprocess on loopback that a test can stop and bring back on the same port."""

    def __init__(self, data_dir: Path, *, port: int | None = None, env: dict[str, str] | None = None) -> None:
        self.data_dir = data_dir
        self.token = TEST_TOKEN
        self.extra_env = dict(env or {})
        self.process: subprocess.Popen[bytes] | None = None
        # A port picked here may be taken before the server binds it (by another test process, or as the
        # local end of a connection); until the server has answered once, start() may move it to another.
        self._may_move = port is None
        self._use_port(port or free_port())

    def _use_port(self, port: int) -> None:
        self.port = port
        self.url = f"http://127.0.0.1:{port}"
        self.log_path = self.data_dir.parent / f"server-{port}.log"

    @property
    def headers(self) -> dict[str, str]:
        """Headers that authorize a write."""
        return {"Authorization": f"Bearer {self.token}"}

    def start(self, timeout: float = 60.0) -> None:
        """Start the server (again) and wait until /api/health answers.

        A first start whose picked port was taken meanwhile starts again on another free port.
        """
        for _ in range(PORT_TRIES - 1):
            try:
                self._start_once(timeout)
                return
            except PortTaken:
                self._use_port(free_port())
        self._start_once(timeout)

    def _start_once(self, timeout: float) -> None:
        if self.process is not None and self.process.poll() is None:
            return
        env = {**os.environ, "CANARY_TOKEN": self.token, **self.extra_env}
        log = self.log_path.open("ab")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "server", "--port", str(self.port), "--data", str(self.data_dir)],
            cwd=REPO_ROOT,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        log.close()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                code, log_tail = self.process.returncode, self.log_path.read_text()[-3000:]
                self.process = None
                if self._may_move and "address already in use" in log_tail:
                    raise PortTaken(self.port)
                raise RuntimeError(f"server exited with {code}:\n{log_tail}")
            try:
                # Another test process's server may hold the port meanwhile: its answer is not ours.
                if httpx.get(f"{self.url}/api/health", timeout=1.0).status_code == 200 and self.listens():
                    self._may_move = False  # from now on a restart must come back on the same port
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        self.stop()
        raise RuntimeError(
            f"server did not answer /api/health within {timeout} s:\n{self.log_path.read_text()[-3000:]}"
        )

    def listens(self) -> bool:
        """Whether this server's process (or a child of it) is the one listening on its port."""
        if self.process is None:
            return False
        try:
            parent = psutil.Process(self.process.pid)
            for proc in (parent, *parent.children(recursive=True)):
                for conn in proc.net_connections(kind="tcp"):
                    if conn.status == psutil.CONN_LISTEN and conn.laddr and conn.laddr.port == self.port:
                        return True
        except psutil.Error:  # it exited meanwhile: start() sees that next
            return False
        return False

    def stop(self) -> None:
        """Stop the server (SIGTERM, then SIGKILL if it lingers); its data dir and port stay for start()."""
        if self.process is None:
            return
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=10)
        self.process = None

    def kill(self) -> None:
        """Kill the server at once (SIGKILL), as a crash would."""
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait(timeout=10)
        self.process = None


@pytest.fixture
def live_server_factory(
    tmp_path: Path, fresh_database: Callable[..., str | None]
) -> Iterator[Callable[..., LiveServer]]:
    """Start real servers with extra environment (e.g. {"CANARY_LEASE_SECONDS": "2"}); all killed at teardown.

    A server on a data dir seen before gets the same database again (a restart); a new one gets a fresh one.
    """
    servers: list[LiveServer] = []
    databases: dict[Path, str | None] = {}

    def make(env: dict[str, str] | None = None, data_dir: Path | None = None) -> LiveServer:
        data_dir = data_dir or tmp_path / f"server-data-{len(servers)}"
        if data_dir not in databases:
            databases[data_dir] = fresh_database()
        env = dict(env or {})
        url = databases[data_dir]
        if url is not None:
            env.setdefault("CANARY_DATABASE_URL", url)
        server = LiveServer(data_dir, env=env)
        servers.append(server)
        server.start()
        return server

    yield make
    for server in servers:
        server.kill()


@pytest.fixture
def live_server(live_server_factory: Callable[..., LiveServer]) -> LiveServer:
    """A real server subprocess on a free 127.0.0.1 port, with .url, .token, .data_dir, .stop(), .start()."""
    return live_server_factory()


@pytest.fixture(scope="module")
def module_live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """One real server subprocess (SQLite) that a module's tests share, killed after the module's last test.

    Starting a server costs seconds, so tests that need no empty database share this one instead of
    `live_server`. They must not depend on what the others stored (they make their own runs, under their own
    names, and assert on those), since any of them may run alone (-k, --lf) or in another order. A test that
    needs a fresh server, or PostgreSQL, takes `live_server`.
    """
    server = LiveServer(tmp_path_factory.mktemp("module-server") / "data")
    server.start()
    yield server
    server.kill()


class BrowserSession:
    """One real server (SQLite) and one headless Chromium that the browser tests of several modules share.

    Starting a server and a browser costs seconds each, and pytest runs the test_browser_* modules one after
    another. Both start on first use and close as soon as the next test is not marked `browser`
    (`pytest_runtest_teardown` below), so the rest of the suite carries no idle Chromium; a later browser test
    starts them again. The server is shared across modules, so its tests must not depend on what others stored
    (each files its runs under names, groups or projects of its own).
    """

    def __init__(self, tmp_path_factory: pytest.TempPathFactory) -> None:
        self.tmp_path_factory = tmp_path_factory
        self._server: LiveServer | None = None
        self._playwright: Any = None
        self._browser: Any = None

    def server(self) -> LiveServer:
        """The shared server, started again (on a fresh data dir) if it is not running."""
        server = self._server
        if server is None or server.process is None or server.process.poll() is not None:
            # Only a server that answered /api/health is kept: one that failed to start is not handed out again.
            server = LiveServer(self.tmp_path_factory.mktemp("shared-server") / "data")
            server.start()
            self._server = server
        return server

    def browser(self) -> Any:
        """The shared headless Chromium (Debian's, see tests/headless.py), launched again if it is not connected.

        A browser that crashed would otherwise fail every later browser module, not only its own.
        """
        if self._browser is not None and not self._browser.is_connected():
            self.close_browser()
        if self._browser is None:
            from headless import CHROMIUM, LAUNCH_ARGS

            sync_api = pytest.importorskip(
                "playwright.sync_api", reason="the playwright python package is not installed"
            )
            self._playwright = sync_api.sync_playwright().start()
            self._browser = self._playwright.chromium.launch(executable_path=CHROMIUM, args=LAUNCH_ARGS)
        return self._browser

    def close_browser(self) -> None:
        """Close the browser and stop Playwright, if they were started."""
        if self._browser is not None:
            if self._browser.is_connected():
                self._browser.close()
            self._browser = None
        if self._playwright is not None:
            self._playwright.stop()
            self._playwright = None

    def close(self) -> None:
        """Close the browser and kill the server, if they were started."""
        self.close_browser()
        if self._server is not None:
            self._server.kill()
            self._server = None


BROWSER_SESSION = pytest.StashKey[BrowserSession]()


@pytest.fixture(scope="session")
def browser_session(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[BrowserSession]:
    """The BrowserSession of this pytest run (see `shared_live_server` and `shared_browser`)."""
    shared = BrowserSession(tmp_path_factory)
    request.config.stash[BROWSER_SESSION] = shared
    yield shared
    shared.close()


@pytest.fixture(scope="module")
def shared_live_server(browser_session: BrowserSession) -> LiveServer:
    """A real server (SQLite) shared by the browser modules: make your own runs and assert only on those."""
    return browser_session.server()


@pytest.fixture(scope="module")
def shared_browser(browser_session: BrowserSession) -> Any:
    """The headless Chromium every browser module shares; give each test a context of its own."""
    return browser_session.browser()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_teardown(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    # After the test's own teardown (its page and context closed): release the shared server and browser
    # once the browser tests are over, rather than at the end of the whole run.
    yield
    shared = item.config.stash.get(BROWSER_SESSION, None)
    if shared is not None and (nextitem is None or nextitem.get_closest_marker("browser") is None):
        shared.close()


@pytest.fixture
def start_worker(tmp_path: Path) -> Iterator[Callable[..., subprocess.Popen[bytes]]]:
    """Start `canary worker` processes; any still running at teardown are killed."""
    started: list[subprocess.Popen[bytes]] = []

    def start(server: Any, *extra: str) -> subprocess.Popen[bytes]:
        log = (tmp_path / f"worker-{len(started)}.log").open("wb")
        env = {**os.environ, "CANARY_SPOOL_DIR": str(tmp_path / "spool"), "OMP_NUM_THREADS": "1"}
        argv = [sys.executable, "-m", "canary.cli", "worker", "--server", server.url, "--token", server.token]
        proc = subprocess.Popen(
            [*argv, "--poll", "0.2", *extra], stdout=log, stderr=subprocess.STDOUT, env=env
        )
        log.close()
        started.append(proc)
        return proc

    yield start
    for proc in started:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
