"""run liveness: runs get last_seen_at, so a script's run that went silent can be shown as crashed

Runs that exist already are taken as last seen when they finished, started or were created (the newest
known sign of life), so an old run left `running` by a dead script shows as crashed once the server is
upgraded, and a live one comes back to running with its next batch.

Revision ID: 0005_run_last_seen
Revises: 0004_collapse_actions
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0005_run_last_seen"
down_revision: str | None = "0004_collapse_actions"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("runs") as batch:
        batch.add_column(sa.Column("last_seen_at", sa.DateTime(), nullable=True))
    op.execute("UPDATE runs SET last_seen_at = COALESCE(finished_at, started_at, created_at)")


def downgrade() -> None:
    with op.batch_alter_table("runs") as batch:
        batch.drop_column("last_seen_at")
