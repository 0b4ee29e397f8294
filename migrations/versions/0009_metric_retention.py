"""metric retention and the Runs list's order: thinned series and runs marked, runs indexed by creation

`metric_keys.thinned` says a series' raw points were thinned to the extremes and last point of each of its
finest rollup chunks, so its reads go through the rollups; `runs.metrics_thinned_at` says when the retention
pass finished a run (NULL: never thinned). `ix_runs_created_at_id` is the Runs list's default order (newest
first, read backwards), so a page of it is read from the index instead of sorting every run.

Revision ID: 0009_metric_retention
Revises: 0008_sweeps
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0009_metric_retention"
down_revision: str | None = "0008_sweeps"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("metric_keys") as batch:
        batch.add_column(sa.Column("thinned", sa.Boolean(), nullable=False, server_default=sa.false()))
    with op.batch_alter_table("runs") as batch:
        batch.add_column(sa.Column("metrics_thinned_at", sa.DateTime(), nullable=True))
    op.create_index("ix_runs_created_at_id", "runs", ["created_at", "id"])


def downgrade() -> None:
    op.drop_index("ix_runs_created_at_id", table_name="runs")
    with op.batch_alter_table("runs") as batch:
        batch.drop_column("metrics_thinned_at")
    with op.batch_alter_table("metric_keys") as batch:
        batch.drop_column("thinned")
