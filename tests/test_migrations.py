"""The Alembic chain: one line of revisions numbered without a gap, and databases stamped with any stored
revision id (0002, 0004, 0005) upgrade to head keeping their rows."""

from __future__ import annotations

import itertools
import re
from pathlib import Path

import sqlalchemy as sa
from alembic import command
from alembic.script import ScriptDirectory

from server.db import alembic_config

INSERT_RUN = sa.text(
    "INSERT INTO runs (id, project, tags, config, status, source, summary, created_at, started_at) "
    "VALUES (1, 'p', '[]', '{}', 'running', 'sdk', '{}', '2026-01-01 09:00:00', '2026-01-01 10:00:00')"
)


def _url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'canary.db'}"


def _stored_revision(url: str) -> str:
    engine = sa.create_engine(url)
    try:
        with engine.connect() as conn:
            return str(conn.execute(sa.text("SELECT version_num FROM alembic_version")).scalar_one())
    finally:
        engine.dispose()


def _columns(url: str, table: str) -> set[str]:
    engine = sa.create_engine(url)
    try:
        return {c["name"] for c in sa.inspect(engine).get_columns(table)}
    finally:
        engine.dispose()


def _insert_run(url: str) -> None:
    engine = sa.create_engine(url)
    try:
        with engine.begin() as conn:
            conn.execute(INSERT_RUN)
    finally:
        engine.dispose()


def _head(url: str) -> str:
    """The newest revision (later ones than those named here only add to the chain)."""
    head = ScriptDirectory.from_config(alembic_config(url)).get_current_head()
    assert head is not None
    return head


def _script(tmp_path: Path) -> ScriptDirectory:
    return ScriptDirectory.from_config(alembic_config(_url(tmp_path)))


def test_the_revisions_form_one_chain_numbered_without_a_gap(tmp_path: Path) -> None:
    script = _script(tmp_path)
    assert len(script.get_heads()) == 1
    chain = [r.revision for r in script.walk_revisions()][::-1]  # base first
    assert all(re.fullmatch(r"\d{4}_[a-z0-9_]+", rev) for rev in chain)
    assert [int(rev[:4]) for rev in chain] == list(range(1, len(chain) + 1))
    for parent, child in itertools.pairwise(chain):
        revision = script.get_revision(child)
        assert revision is not None
        assert revision.down_revision == parent
    files = sorted(p.stem for p in (Path(script.dir) / "versions").glob("[0-9]*.py"))
    assert files == chain  # every revision file is on the chain


def test_stored_revision_ids_stay_valid_and_0004_does_not_rerun_0003(tmp_path: Path) -> None:
    """The ids databases already hold keep naming the same revisions; from 0004 only 0005 is left to run."""
    script = _script(tmp_path)
    for stored in ("0001_core", "0002_metrics", "0004_collapse_actions", "0005_run_last_seen"):
        assert script.get_revision(stored) is not None
    after_0004 = [r.revision for r in script.iterate_revisions("heads", "0004_collapse_actions")]
    assert after_0004[-1] == "0005_run_last_seen"
    assert "0003_no_schema_change" not in after_0004
    after_0002 = [r.revision for r in script.iterate_revisions("heads", "0002_metrics")]
    assert after_0002[-3:] == ["0005_run_last_seen", "0004_collapse_actions", "0003_no_schema_change"]


def test_a_database_at_0002_upgrades_to_head_keeping_its_rows(tmp_path: Path) -> None:
    url = _url(tmp_path)
    cfg = alembic_config(url)
    command.upgrade(cfg, "0002_metrics")
    _insert_run(url)
    command.upgrade(cfg, "head")
    assert _stored_revision(url) == _head(url)
    assert {"record_next_eval"} <= _columns(url, "jobs")  # 0004 ran, after 0003
    assert {"generation", "updated_at"} <= _columns(url, "alerts")
    engine = sa.create_engine(url)
    try:
        with engine.connect() as conn:
            seen = conn.execute(sa.text("SELECT last_seen_at FROM runs WHERE id = 1")).scalar_one()
    finally:
        engine.dispose()
    assert str(seen).startswith("2026-01-01 10:00:00")  # 0005 ran on the row that was already there


def test_a_database_at_0004_or_head_upgrades_unaffected(tmp_path: Path) -> None:
    url = _url(tmp_path)
    cfg = alembic_config(url)
    command.upgrade(cfg, "0004_collapse_actions")
    assert _stored_revision(url) == "0004_collapse_actions"
    _insert_run(url)
    command.upgrade(cfg, "head")
    assert _stored_revision(url) == _head(url)
    assert "last_seen_at" in _columns(url, "runs")
    command.upgrade(cfg, "head")  # already at head: nothing to do, nothing lost
    assert _stored_revision(url) == _head(url)
    engine = sa.create_engine(url)
    try:
        with engine.connect() as conn:
            assert conn.execute(sa.text("SELECT count(*) FROM runs")).scalar_one() == 1
    finally:
        engine.dispose()


def test_the_chain_downgrades_through_0003_and_back(tmp_path: Path) -> None:
    url = _url(tmp_path)
    cfg = alembic_config(url)
    command.upgrade(cfg, "head")
    command.downgrade(cfg, "0002_metrics")
    assert _stored_revision(url) == "0002_metrics"
    assert "generation" not in _columns(url, "alerts")
    command.upgrade(cfg, "head")
    assert _stored_revision(url) == _head(url)
