"""run notes: free text a person writes about a run (what was tried, why it was stopped)

A new nullable column, so every run already stored keeps all it had and simply has no notes yet.

Revision ID: 0006_run_notes
Revises: 0005_run_last_seen
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006_run_notes"
down_revision: str | None = "0005_run_last_seen"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("runs") as batch:
        batch.add_column(sa.Column("notes", sa.Text(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("runs") as batch:
        batch.drop_column("notes")
