"""FastAPI dependencies: what a route may ask of the app it runs in, each as an `Annotated` alias.

`create_app` builds every object here once and keeps it on `app.state`; a route names the alias it needs
(`session: ReadSession`, `settings: SettingsDep`, `hooks: AfterStoreDep`) instead of reading
`request.app.state` itself, so what a route depends on is written in its signature.

The session dependencies are the unit of work: a write session commits when the route returns and rolls
back when it raises; services only flush.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from server.collapse import CollapseWatch
from server.db import Database
from server.metrics.store import AfterStore
from server.queue import OnRollback
from server.services.recordings import ViewerPool
from server.settings import Settings


def get_db(request: Request) -> Database:
    """The app's Database."""
    db: Database = request.app.state.db
    return db


def get_settings(request: Request) -> Settings:
    """The settings the app was made with."""
    settings: Settings = request.app.state.settings
    return settings


def get_token(request: Request) -> str:
    """The API token the app enforces on writes."""
    token: str = request.app.state.token
    return token


def get_session(db: Annotated[Database, Depends(get_db)]) -> Iterator[Session]:
    """For reads: a session on a deferred transaction."""
    with db.read() as session:
        yield session


def write_session(db: Annotated[Database, Depends(get_db)]) -> Iterator[Session]:
    """For writes: the single writer path; commits on success, rolls back on error.

    Declared through `WriteSession` (scope="function") so the commit happens before the response is sent:
    with FastAPI's default request scope a client could read before the write it was answered about commits.
    """
    with db.write() as session:
        yield session


def get_collapse(request: Request) -> CollapseWatch:
    """The app's collapse watch (its alert hub feeds the live stream)."""
    watch: CollapseWatch = request.app.state.collapse
    return watch


def get_after_store(request: Request) -> Sequence[AfterStore]:
    """The hooks ingest calls after storing a batch, in its transaction (the collapse watch's feed)."""
    hooks: Sequence[AfterStore] = request.app.state.after_store
    return hooks


def get_on_rollback(request: Request) -> Sequence[OnRollback]:
    """The hooks a heartbeat calls when it delivers a rollback, in its transaction."""
    hooks: Sequence[OnRollback] = request.app.state.on_rollback
    return hooks


def get_viewers(request: Request) -> ViewerPool:
    """The app's pool of Rerun web viewers."""
    pool: ViewerPool = request.app.state.rerun_viewers
    return pool


DbDep = Annotated[Database, Depends(get_db)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
TokenDep = Annotated[str, Depends(get_token)]
ReadSession = Annotated[Session, Depends(get_session, scope="function")]
WriteSession = Annotated[Session, Depends(write_session, scope="function")]
CollapseDep = Annotated[CollapseWatch, Depends(get_collapse)]
AfterStoreDep = Annotated[Sequence[AfterStore], Depends(get_after_store)]
OnRollbackDep = Annotated[Sequence[OnRollback], Depends(get_on_rollback)]
ViewersDep = Annotated[ViewerPool, Depends(get_viewers)]
