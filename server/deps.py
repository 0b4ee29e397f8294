"""FastAPI dependencies: what a route may ask of the app it runs in, each as an `Annotated` alias.

`create_app` builds every object here once and keeps it on `app.state`; a route names the alias it needs
(`session: ReadSession`, `hooks: AfterStoreDep`) instead of reading `request.app.state` itself, so what a
route depends on is written in its signature.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated

from fastapi import Depends, Request

from server.collapse import CollapseWatch
from server.ingest import AfterStore
from server.queue import OnRollback
from server.services.recordings import ViewerPool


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


CollapseDep = Annotated[CollapseWatch, Depends(get_collapse)]
AfterStoreDep = Annotated[Sequence[AfterStore], Depends(get_after_store)]
OnRollbackDep = Annotated[Sequence[OnRollback], Depends(get_on_rollback)]
ViewersDep = Annotated[ViewerPool, Depends(get_viewers)]
