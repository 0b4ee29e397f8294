"""no schema change: the revision numbered 0003 changes nothing and keeps the chain without a gap

0004 was written as a child of 0002 and the number 0003 was never used, so the chain read 0001, 0002,
0004, 0005 and left a reader looking for a lost revision. This one sits between 0002 and 0004 and does
nothing either way. Revision ids already stored in a database's alembic_version stay valid: a database at
0002 upgrades through this revision to 0004 and on; one at 0004 or later never runs it.

Revision ID: 0003_no_schema_change
Revises: 0002_metrics
"""

from __future__ import annotations

from collections.abc import Sequence

revision: str = "0003_no_schema_change"
down_revision: str | None = "0002_metrics"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    """Nothing: the schema of 0002 is the schema 0004 starts from."""


def downgrade() -> None:
    """Nothing, likewise."""
