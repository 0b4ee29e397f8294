"""The FastAPI application: `create_app(settings)` wires database, auth, routers, hooks and background threads.

Everything the app runs is built in `create_app` and named there: the routers it serves, the collapse watch
handed to metric ingest as an after-store hook (and to the heartbeat as its rollback hook), and one lifespan
that starts and stops the lease reaper, the webhook dispatcher and the Rerun viewer pool. Routes reach these
objects through the dependencies of `server.deps`.

`serve(settings, processes=N)` runs N processes on one port (PostgreSQL only). Nothing a process must share
lives only in its memory: detector state is in the database (fed one batch at a time per run), live alerts
cross processes by LISTEN/NOTIFY (server.notify), webhooks are sent by one leader (server.leader), leases
are reaped with SKIP LOCKED claims, and the sweep driver and the retention pass act under row locks.
"""

from __future__ import annotations

import importlib.util
import json
import logging
import os
import re
import socket
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import APIRouter, FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from sqlalchemy.exc import DataError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.responses import Response
from starlette.routing import Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from server import nonfinite, queue
from server.auth import resolve_token
from server.collapse import AlertHub, CollapseWatch, stored_events
from server.db import Database, is_sqlite, run_migrations
from server.errors import InvalidInputError, ServiceError
from server.leader import Leader
from server.models import utcnow
from server.notify import AlertRelay
from server.periodic import Periodic
from server.routers import (
    alerts,
    checkpoints,
    compare,
    configs,
    export,
    health,
    jobs,
    metrics,
    pages,
    projects,
    recordings,
    retention,
    runs,
    schema,
    sweeps,
    workers,
)
from server.schemas import ID_MAX, errors
from server.services.recordings import ViewerPool
from server.services.retention import RetentionLoop
from server.settings import Settings
from server.sweeps.driver import SweepDriver
from server.webhooks import WebhookDispatcher

log = logging.getLogger("canary.server")

# In the order their routes are matched.
ROUTERS: tuple[APIRouter, ...] = (
    health.router,
    jobs.router,
    runs.router,
    projects.router,
    configs.router,
    workers.router,
    checkpoints.router,
    schema.router,
    alerts.router,
    metrics.router,
    compare.router,
    sweeps.router,
    sweeps.schema_router,
    export.router,
    recordings.router,
    retention.router,
    pages.router,
)
STATIC_DIR = Path(__file__).resolve().parent.parent / "web" / "static"


class CanaryJSONResponse(JSONResponse):
    """JSON whose non-finite numbers are the strings "NaN", "Infinity", "-Infinity" (plain JSON has none)."""

    def render(self, content: Any) -> bytes:
        text = nonfinite.dumps(content, ensure_ascii=False, separators=(",", ":"))
        # a lone UTF-16 surrogate (a "\\ud800" escape in the request, echoed by a 422) has no UTF-8 form: written
        # as the JSON escape it came as, the answer is still valid JSON
        return text.encode("utf-8", "backslashreplace")


class BodyLimitMiddleware:
    """Answer 413 to any request body over the limit, whether or not it declares its length."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        for name, value in scope.get("headers", []):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = 0
                if declared > self.max_bytes:
                    await self._reject(send)
                    return
        seen = 0
        started = False
        rejected = False

        async def counting_receive() -> Message:
            nonlocal seen, rejected
            if rejected:
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes and not started:
                    # Answer now and tell the app the client went away; whatever it sends after is dropped.
                    rejected = True
                    await self._reject(send)
                    return {"type": "http.disconnect"}
            return message

        async def guarded_send(message: Message) -> None:
            nonlocal started
            if rejected:
                return
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counting_receive, guarded_send)
        except Exception:
            if not rejected:
                raise

    async def _reject(self, send: Send) -> None:
        body = json.dumps({"detail": f"request body exceeds the limit of {self.max_bytes} bytes"}).encode()
        await send(
            {
                "type": "http.response.start",
                "status": 413,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})


LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
ALL_INTERFACES = ("0.0.0.0", "::", "")


def trusted_hosts(settings: Settings) -> list[str] | None:
    """The Host names the server answers (None: any): loopback names, the bound address, and the setting's.

    Bound to all interfaces, the bound address is this machine's name; the address a connection arrived on
    is always accepted as well (TrustedHostMiddleware), since a client that typed it reached the server
    directly, which no DNS rebinding can do.
    """
    configured = [h.strip().lower().rstrip(".") for h in settings.trusted_hosts if h.strip()]
    if "*" in configured:
        return None
    bound = settings.host.strip("[]").lower()
    own = socket.gethostname().lower() if bound in ALL_INTERFACES else bound
    return list(dict.fromkeys([*LOOPBACK_NAMES, own, *configured]))


def host_name(header: str) -> str:
    """The name in a Host header value, without port, brackets or a trailing dot, lower case."""
    value = header.strip().lower()
    if value.startswith("["):
        return value[1 : value.find("]")] if "]" in value else value
    name = value.rsplit(":", 1)[0] if value.count(":") == 1 else value
    return name.rstrip(".")


class TrustedHostMiddleware:
    """Answer 400 to a request whose Host header names no host this server is (the DNS-rebinding guard).

    A page on a site whose name was made to resolve to this server's address can read the open endpoints
    in a visitor's browser; its requests still carry that site's name as Host, which is refused here.
    """

    def __init__(self, app: ASGIApp, hosts: list[str] | None) -> None:
        self.app = app
        self.hosts = hosts

    def _trusted(self, name: str, scope: Scope) -> bool:
        assert self.hosts is not None
        if name in self.hosts:
            return True
        if any(h.startswith("*.") and name.endswith(h[1:]) for h in self.hosts):
            return True
        server = scope.get("server")
        return server is not None and name == str(server[0]).strip("[]").lower()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or self.hosts is None:
            await self.app(scope, receive, send)
            return
        header = next((v.decode("latin-1") for k, v in scope.get("headers", []) if k == b"host"), None)
        # A request without Host (HTTP/1.0) does not come from a browser, and a browser always sends one.
        if header is None or self._trusted(host_name(header), scope):
            await self.app(scope, receive, send)
            return
        body = json.dumps(
            {
                "detail": f"Host {header[:100]!r} is not a name of this server; if it is, add it to the "
                "trusted_hosts setting (CANARY_TRUSTED_HOSTS, a JSON list)"
            }
        ).encode()
        await send(
            {
                "type": "http.response.start",
                "status": 400,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})


class Reaper:
    """A background thread that returns expired leases to the queue every few seconds."""

    def __init__(self, db: Database, settings: Settings) -> None:
        self.db = db
        self.interval = settings.reaper_interval_s
        self._periodic = Periodic(
            "canary-reaper", self.interval, self.run_once, log=log, what="lease reaper sweep", join_s=10.0
        )

    def start(self) -> None:
        self._periodic.start()

    def stop(self) -> None:
        self._periodic.stop()

    def run_once(self) -> int:
        """Reap once; returns how many jobs were requeued or failed."""
        with self.db.write() as session:
            return len(queue.reap_expired(session, now=utcnow()))


def _include_routers(app: FastAPI) -> None:
    for router in ROUTERS:
        app.include_router(router)
    app.state.routers = list(ROUTERS)  # what allowed_methods reads


def allowed_methods(routers: list[APIRouter], scope: Scope) -> list[str]:
    """Every method a route answers at this request's path, for the Allow header of a 405.

    Starlette's own 405 names the methods of the first route whose path matched, so GET and POST on one
    path (two routes) would each be advertised alone.
    """
    methods: set[str] = set()
    probe = {"type": "http", "path": scope["path"], "root_path": scope.get("root_path", ""), "method": ""}
    for router in routers:
        for route in router.routes:
            route_methods = getattr(route, "methods", None)
            if route_methods and route.matches(dict(probe))[0] != Match.NONE:
                methods |= route_methods
    return sorted(methods)


ECHO_CHARS = 200
NUMERIC_OUT_OF_RANGE = "22003"  # the SQLSTATE of PostgreSQL's "integer out of range"


def _has_nul(value: str) -> bool:
    return "\x00" in value


def _is_huge_number(value: str) -> bool:
    digits = value.strip().lstrip("+-")
    return digits.isascii() and digits.isdigit() and int(digits) > ID_MAX


def _echo(value: Any) -> Any:
    """What a 422 repeats of the bad input: a scalar, cut short; an object or list (maybe huge or deep) is not."""
    if isinstance(value, str):
        return value if len(value) <= ECHO_CHARS else value[:ECHO_CHARS] + "…"
    if value is None or isinstance(value, bool | int | float):
        return value
    return f"<{type(value).__name__}>"


_SURROGATE = re.compile(r"[\ud800-\udfff]")


def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(ServiceError)
    async def _service_error(_request: Request, exc: ServiceError) -> JSONResponse:
        if isinstance(exc, InvalidInputError):
            detail: Any = [{"loc": list(exc.loc), "msg": str(exc), "type": "value_error"}]
        else:
            detail = str(exc)
        return CanaryJSONResponse(status_code=exc.status_code, content={"detail": detail})

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_request: Request, exc: RequestValidationError) -> JSONResponse:
        found = []
        for err in exc.errors():
            # ctx may hold the exception object itself, which is not JSON.
            clean = {k: v for k, v in err.items() if k in ("loc", "msg", "type")}
            if err.get("type") == "missing" and err.get("loc") and isinstance(err["loc"][-1], str):
                clean["msg"] = f"{err['loc'][-1]} is required"  # pydantic's "Field required" names nothing
            if "input" in err:
                clean["input"] = _echo(err["input"])
            found.append(nonfinite.encode_nonfinite(json.loads(json.dumps(clean, default=str))))
        return CanaryJSONResponse(status_code=422, content={"detail": found})

    def _invalid(loc: list[str], message: str) -> JSONResponse:
        return CanaryJSONResponse(
            status_code=422, content={"detail": [{"loc": loc, "msg": message, "type": "value_error"}]}
        )

    def _bad_body(message: str) -> JSONResponse:
        return _invalid(["body"], message)

    def _too_deep() -> JSONResponse:
        return _bad_body(
            "the request body nests too deeply to read (JSON is read to about 1,000 levels; "
            "free-form objects may nest 32)"
        )

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> Response:
        # FastAPI answers 400 "error parsing the body" when json.loads runs out of stack on a deeply nested
        # document, or meets bytes that are not UTF-8; that is bad input like any other invalid JSON, which
        # FastAPI answers with 422.
        if exc.status_code == 400 and isinstance(exc.__cause__, RecursionError):
            return _too_deep()
        if exc.status_code == 400 and isinstance(exc.__cause__, UnicodeDecodeError):
            return _bad_body(
                f"the request body is not UTF-8 text ({exc.__cause__.reason} at byte {exc.__cause__.start})"
            )
        if exc.status_code == 405:
            allow = ", ".join(allowed_methods(request.app.state.routers, request.scope))
            if allow:
                exc.headers = {**(exc.headers or {}), "Allow": allow}
        return await http_exception_handler(request, exc)

    @app.exception_handler(RecursionError)
    async def _recursion_error(_request: Request, _exc: RecursionError) -> JSONResponse:
        # Only input nests without bound (a route that parses its own body, a walk over a free-form value).
        return _too_deep()

    @app.exception_handler(DataError)
    async def _unstorable(request: Request, exc: DataError) -> JSONResponse:
        # PostgreSQL cannot hold every value SQLite does: text with a NUL character, an integer beyond its
        # column. Both come from the request; anything else the database refuses is the server's fault.
        orig = exc.orig
        if getattr(orig, "sqlstate", None) == NUMERIC_OUT_OF_RANGE:
            what, bad = "a number too large for the database's column", _is_huge_number
        elif "NUL" in str(orig):
            what, bad = "a NUL character (U+0000), which database text cannot hold", _has_nul
        else:
            raise exc
        for where, params in (("path", request.path_params), ("query", request.query_params)):
            for name, value in params.items():
                if bad(str(value)):
                    return _invalid([where, name], f"{name} holds {what}")
        return _invalid(["body"], f"the request body holds {what}")

    @app.exception_handler(UnicodeEncodeError)
    async def _unencodable(request: Request, exc: UnicodeEncodeError) -> JSONResponse:
        # JSON may carry a lone UTF-16 surrogate ("\\ud800"), which no database text can hold: the request's
        # fault, refused before anything is stored (the unit of work rolled back)
        what = f"a lone UTF-16 surrogate (U+{ord(exc.object[exc.start]):04X}), which stored text cannot hold"
        for where, params in (("path", request.path_params), ("query", request.query_params)):
            for name, value in params.items():
                if _SURROGATE.search(str(value)):
                    return _invalid([where, name], f"{name} holds {what}")
        return _invalid(["body"], f"the request body holds {what}")

    @app.exception_handler(Exception)
    async def _server_error(_request: Request, _exc: Exception) -> JSONResponse:
        # Starlette re-raises after this answer (uvicorn logs the traceback) and uvicorn then closes the
        # socket; saying so lets a keep-alive client open a new connection instead of failing on a dead one.
        return CanaryJSONResponse(
            status_code=500,
            content={"detail": "internal server error; the server's log has the details"},
            headers={"Connection": "close"},
        )


def create_app(settings: Settings | None = None, *, migrate: bool = True) -> FastAPI:
    """The Canary app for these settings: migrates the database, loads the token, serves the API.

    `migrate=False` when the database is at head already: `serve` migrates once before it starts several
    processes, which would otherwise each run the migrations at the same time.
    """
    settings = settings or Settings()
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    settings.artifacts.mkdir(parents=True, exist_ok=True)
    if migrate:
        run_migrations(settings.db_url)
    db = Database.from_settings(settings)
    token = resolve_token(settings.data_dir, settings.token)
    # Detectors on ingest, alerts, webhooks, policies: the watch sees every stored batch and every rollback.
    dispatcher = WebhookDispatcher(db, allow_private=settings.webhook_allow_private)
    hub = AlertHub()
    # Several processes may serve one PostgreSQL database: alerts reach the live streams of all of them, and
    # one of them (the leader) sends the webhooks. SQLite serves one process, which does both itself.
    relay = (
        None
        if db.sqlite
        else AlertRelay(db, publish=hub.publish, load=stored_events, on_event=dispatcher.wake)
    )
    sender = (
        None
        if db.sqlite
        else Leader(settings.db_url, name="webhooks", on_gain=dispatcher.start, on_lose=dispatcher.stop)
    )
    watch = CollapseWatch(db, settings, dispatcher, hub, relay)
    viewers = ViewerPool(max_viewers=settings.max_viewers, idle_s=settings.viewer_idle_s)
    sweeper = SweepDriver(db, settings)  # advances sweeps in the lifespan; prunes their trials on ingest

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # A thread starts only once, so each start of the app gets its own reaper. Every process reaps and
        # advances sweeps: a reap claims its jobs with FOR UPDATE SKIP LOCKED and re-checks them, and a sweep
        # advances under its row lock, so two processes never act on the same job or sweep.
        reaper = Reaper(db, settings)
        app.state.reaper = reaper
        reaper.start()
        if relay is not None:
            relay.start()
        if sender is not None:
            sender.start()
        else:
            dispatcher.start()
        sweeper.start()
        # Metric retention runs only under a policy; POST /api/retention runs a pass on request either way.
        thinning = None
        if settings.retention_days is not None:
            thinning = RetentionLoop(
                db, days=settings.retention_days, interval_s=settings.retention_interval_s
            )
            thinning.start()
        try:
            yield
        finally:
            if thinning is not None:
                thinning.stop()
            sweeper.stop()
            if sender is not None:
                sender.stop()
            else:
                dispatcher.stop()
            if relay is not None:
                relay.stop()
            reaper.stop()
            watch.flush()  # the detector states left behind their Monitors, so a restart need not catch up
            app.state.rerun_viewers.close()  # the pool in use, which a test may have replaced
            db.dispose()

    app = FastAPI(
        title="Canary",
        description="Experiment runner and tracking dashboard for reinforcement learning",
        version="0.1.0",
        default_response_class=CanaryJSONResponse,
        lifespan=lifespan,
        responses=errors(400),  # TrustedHostMiddleware answers it to any request
    )
    app.state.settings = settings
    app.state.db = db
    app.state.token = token
    app.state.collapse = watch
    app.state.webhook_leader = sender
    app.state.after_store = [watch.on_ingest, sweeper.on_ingest]  # what ingest calls after storing a batch
    app.state.sweeps = sweeper
    app.state.on_rollback = [watch.note_rollback]  # what a heartbeat calls when it delivers a rollback
    app.state.rerun_viewers = viewers
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_request_bytes)
    app.add_middleware(TrustedHostMiddleware, hosts=trusted_hosts(settings))  # outermost: checked first
    _install_error_handlers(app)
    _include_routers(app)
    if STATIC_DIR.is_dir():
        app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    return app


class ProcessesError(ValueError):
    """A number of server processes this database cannot be served with."""


def check_processes(settings: Settings, processes: int) -> None:
    """Refuse a process count the database cannot serve, saying why (ProcessesError)."""
    if processes < 1:
        raise ProcessesError(f"--processes must be at least 1, got {processes}")
    if processes > 1 and is_sqlite(settings.db_url):
        raise ProcessesError(
            f"--processes {processes} needs PostgreSQL (CANARY_DATABASE_URL=postgresql+psycopg://…): SQLite "
            "takes one writer at a time, and live alerts reach the other processes only through PostgreSQL's "
            "LISTEN/NOTIFY; on SQLite run one process"
        )


# How `serve` hands its settings to the processes it starts (JSON; Settings ignores it as a CANARY_ variable).
PROCESS_SETTINGS_ENV = "CANARY_SERVER_PROCESS_SETTINGS"
# Seconds a process may leave the supervisor's health check unanswered before it is replaced.
PROCESS_HEALTHCHECK_S = 15


def process_app() -> FastAPI:
    """The app one of several server processes serves, on the settings `serve` handed down.

    Named to uvicorn by import path, so a process imports the app after it starts answering the supervisor's
    health checks (an import takes seconds on a loaded machine, longer than the check waits); the parent
    migrated the database already.
    """
    settings = Settings.model_validate_json(os.environ[PROCESS_SETTINGS_ENV])
    return create_app(settings, migrate=False)


def serve(settings: Settings | None = None, *, processes: int = 1) -> None:
    """Run the server in the foreground (blocking) on the settings' host and port, in `processes` processes.

    Several processes (PostgreSQL only, `check_processes`) share one listening socket, bound here: the
    kernel hands each new connection to one of them, and this process restarts one that dies. The database
    is migrated and the token file made here, once, before any of them starts.
    """
    import uvicorn
    from uvicorn.supervisors import Multiprocess

    settings = settings or Settings()
    check_processes(settings, processes)
    # httptools and uvloop (uvicorn[standard]) parse and schedule requests in C; "auto" would fall back to
    # the pure-Python h11 parser and asyncio loop silently if they were missing.
    options: dict[str, Any] = {
        "host": settings.host,
        "port": settings.port,
        "log_level": "warning",
        "access_log": False,
        "http": "httptools" if importlib.util.find_spec("httptools") else "auto",
        "loop": "uvloop" if importlib.util.find_spec("uvloop") else "auto",
    }
    if processes == 1:
        uvicorn.run(create_app(settings), **options)
        return
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    run_migrations(settings.db_url)
    # Made here when missing: each process would otherwise make a token file of its own at the same moment.
    resolve_token(settings.data_dir, settings.token)
    os.environ[PROCESS_SETTINGS_ENV] = settings.model_dump_json()
    config = uvicorn.Config(
        f"{__name__}:process_app",
        factory=True,
        workers=processes,
        timeout_worker_healthcheck=PROCESS_HEALTHCHECK_S,
        **options,
    )
    Multiprocess(config, sockets=[config.bind_socket()]).run()
