"""The leader among server processes (server/leader.py) on PostgreSQL: one leads, and a failed start is not a lead."""

from __future__ import annotations

import pytest

from server.db import is_sqlite
from server.leader import Leader

pytestmark = pytest.mark.backends


def _postgres_only(db_url: str) -> None:
    if is_sqlite(db_url):
        pytest.skip("on SQLite there is one process, and it always leads")


def test_one_process_leads_and_the_lead_passes_on_when_it_steps_down(db_url: str) -> None:
    _postgres_only(db_url)
    events: list[str] = []
    first = Leader(
        db_url, name="test-pass", on_gain=lambda: events.append("a+"), on_lose=lambda: events.append("a-")
    )
    second = Leader(
        db_url, name="test-pass", on_gain=lambda: events.append("b+"), on_lose=lambda: events.append("b-")
    )
    try:
        assert first.try_once()
        assert not second.try_once()
        first.stop()
        assert second.try_once()
        assert events == ["a+", "a-", "b+"]
    finally:
        first.stop()
        second.stop()


def test_work_that_fails_to_start_gives_the_lead_up_and_is_tried_again(db_url: str) -> None:
    """An exception from on_gain left the process marked as leader with no work running (and, in the background
    loop, ended the loop): no webhook would have been sent by any process."""
    _postgres_only(db_url)
    starts: list[int] = []

    def flaky_start() -> None:
        starts.append(1)
        if len(starts) == 1:
            raise RuntimeError("the sender could not start")

    leader = Leader(db_url, name="test-flaky", on_gain=flaky_start, on_lose=lambda: None)
    other = Leader(db_url, name="test-flaky", on_gain=lambda: None, on_lose=lambda: None)
    try:
        assert not leader.try_once()
        assert not leader.held
        assert other.try_once()  # the lock was released, so another process may lead
        other.stop()
        assert leader.try_once()
        assert len(starts) == 2
    finally:
        leader.stop()
        other.stop()
