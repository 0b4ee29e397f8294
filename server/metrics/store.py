"""Storing metric batches: points upserted, rollups and summaries kept, then the after-store hooks.

Points are stored with an upsert on (series, step): a retry or a replayed spool overwrites instead of
duplicating, and the last write wins. A big batch is stored in slices of bounded size, each its own write
transaction (`store_in_slices`), so no other write waits long behind it. Every stored batch also updates each
touched series' summary row (`summaries`) and rollups (`rollups`). The caller names the after-store hooks
that then see the batch inside the same transaction (the app hands in the collapse detectors' feed), so a
reader of `store_batch` sees everything that runs in it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from contextlib import AbstractContextManager
from datetime import datetime
from typing import Any

import numpy as np
from sqlalchemy import Connection, case, or_, update
from sqlalchemy.orm import Session

from server.errors import NotFoundError
from server.metrics import rollups, summaries
from server.metrics.batch import MAX_STEP, Batch
from server.metrics.dialect import Sql, raw_cursor
from server.metrics.points import count_points, read_points, upsert_points
from server.metrics.rollups import ROLLUP_MIN_POINTS, group_starts
from server.metrics.summaries import SUMMARY_UPDATE, SeriesUpdate
from server.models import Run, utcnow

log = logging.getLogger("canary.ingest")

SeriesBatch = Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray]]  # per key: (steps, values, wall times)
# Called as hook(session, run_id, {key: (steps, values, wall times)}) after a batch is stored, in its transaction.
AfterStore = Callable[[Session, int, SeriesBatch], None]


def store_in_slices(
    write: Callable[[], AbstractContextManager[Session]],
    *,
    run_id: int,
    batch: Batch,
    slice_points: int,
    now: Callable[[], datetime] = utcnow,
    after_store: Sequence[AfterStore] = (),
) -> int:
    """Store a validated batch as consecutive slices of at most `slice_points` points, one write each.

    `write()` opens one write transaction (Database.write): the write lock is held for one slice at a time, so
    a heartbeat or a claim waits behind one slice, never behind a million points. Slices follow the order the
    points were sent, as smaller batches would have: per point the outcome is the same (upsert on series and
    step, the later write wins). What changes is that a big batch is no longer all-or-nothing if the server
    dies midway; the client, unanswered, sends it again whole, and the upsert makes that harmless. The batch
    was validated whole before this is called, so a bad point still stores nothing. Each slice is handed to
    the `after_store` hooks as a batch of its own.
    """
    if slice_points < 1:
        raise ValueError(f"slice_points must be at least 1, got {slice_points}")
    accepted = 0
    # An empty batch still takes one transaction: it says the run is alive, and that the run exists.
    for start in range(0, max(len(batch), 1), slice_points):
        with write() as session:
            part = batch.slice(start, start + slice_points)
            accepted += store_batch(
                session, run_id=run_id, batch=part, seen_at=now(), after_store=after_store
            )
    return accepted


def store_batch(
    session: Session,
    *,
    run_id: int,
    batch: Batch,
    seen_at: datetime | None = None,
    after_store: Sequence[AfterStore] = (),
) -> int:
    """Store a validated batch for a run (upsert on series and step), update summaries; returns points accepted.

    Runs inside the caller's write transaction: either all of the batch is stored or, on error, none of it.
    The run's last_seen_at becomes `seen_at` (default now), even for an empty batch: the SDK's keep-alive;
    its last_step becomes the batch's highest step if that is higher.
    Then each `after_store` hook sees the stored points, in the same transaction (see `_notify`).
    """
    conn = session.connection()
    sql = Sql(conn)
    alive: dict[str, Any] = {"last_seen_at": seen_at or utcnow()}
    if len(batch):
        # One update of the run's (wide) row per batch, not two: its last step moves here too.
        top = int(batch.step.max())
        alive["last_step"] = case(
            (or_(Run.last_step.is_(None), Run.last_step < top), top), else_=Run.last_step
        )
    seen = conn.execute(update(Run).where(Run.id == run_id).values(**alive))
    if seen.rowcount == 0:
        raise NotFoundError("run", run_id)
    if len(batch) == 0:
        return 0

    # Sort by (key, step) so the B-tree sees sequential inserts, and keep only the last write of a repeated
    # (key, step) inside the batch: that is what the upsert would leave anyway. lexsort is stable, so "last"
    # is the order the client sent.
    order = np.lexsort((batch.step, batch.key))
    key_idx, steps = batch.key[order], batch.step[order]
    values, walls = batch.value[order], batch.wall_time[order]
    keep = np.ones(key_idx.size, dtype=bool)
    keep[:-1] = (key_idx[1:] != key_idx[:-1]) | (steps[1:] != steps[:-1])
    key_idx, steps, values, walls = key_idx[keep], steps[keep], values[keep], walls[keep]

    starts = group_starts(key_idx)
    ends = np.append(starts[1:], key_idx.size)
    used = [batch.keys[int(key_idx[i])] for i in starts]
    stored = summaries.series_rows(conn, sql, run_id, used)
    series = [
        SeriesUpdate(**stored[name], steps=steps[a:b], values=values[a:b], walls=walls[a:b])
        for name, a, b in zip(used, starts.tolist(), ends.tolist(), strict=True)
    ]

    sizes = ends - starts
    key_ids = np.repeat(np.array([s.id for s in series], dtype=np.int64), sizes)
    # A point past its series' stored last step cannot overwrite one. That holds until commit because the
    # UPDATE of the run's row above holds its row lock: another transaction storing a batch for this run
    # (another server process on PostgreSQL; on SQLite writes are one at a time anyway) waits for it.
    stored_last = np.array([-1 if s.last_step is None else s.last_step for s in series], dtype=np.int64)
    fresh = steps > np.repeat(stored_last, sizes)
    with raw_cursor(conn) as cursor:
        upsert_points(conn, cursor, sql, (key_ids, steps, walls, values), fresh)
        cursor.executemany(sql.q(SUMMARY_UPDATE), _update_series(conn, cursor, sql, series))
    if after_store:
        _notify(session, run_id, {s.key: (s.steps, s.values, s.walls) for s in series}, after_store)
    return len(batch)


def _update_series(
    conn: Connection, cursor: Any, sql: Sql, series: list[SeriesUpdate]
) -> list[tuple[Any, ...]]:
    """Bring the touched series' rollups up to date; returns their new metric_keys summary rows.

    Three cases. A series that only grows (the normal case) folds its new points into the rollups in one
    vectorized pass over all such series. A series that just got long enough has its rollups built from
    its stored points. A batch that rewrites or fills in earlier steps recomputes the range it touched.
    """
    rows: list[tuple[Any, ...]] = []
    growing = [s for s in series if s.chunk_shift is not None and s.appends]
    if growing:
        rollups.fold_in(cursor, sql, growing)
        rows.extend(summaries.appended(s) for s in growing)
    for s in series:
        if s.chunk_shift is None:
            count = s.count + int(s.steps.size) if s.appends else count_points(conn, sql, s.id)
            if count < ROLLUP_MIN_POINTS:
                rows.append(summaries.from_points(conn, s))
                continue
            # Long enough now: size the chunks from the series as stored and build every level from scratch.
            points = read_points(conn, s.id, 0, MAX_STEP)
            s.chunk_shift = rollups.choose_chunk_shift(points[0])
            rollups.build_levels(cursor, sql, s.id, s.chunk_shift, points)
            rows.append(summaries.from_top(conn, sql, s))
        elif not s.appends:
            rollups.rebuild_range(conn, cursor, sql, s)
            rows.append(summaries.from_top(conn, sql, s))
    return rows


def _notify(session: Session, run_id: int, points: SeriesBatch, after_store: Sequence[AfterStore]) -> None:
    """Hand a stored batch to every hook, each in a savepoint: a failing hook loses its own writes, never the points."""
    for hook in after_store:
        try:
            with session.begin_nested():
                hook(session, run_id, points)
        except Exception:  # the batch is stored either way; a hook's failure is logged, not the client's
            log.exception("after-store hook %r failed on run %s", hook, run_id)
