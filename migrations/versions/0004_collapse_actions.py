"""collapse actions: a job's after-alert recording request; alerts get updated_at and a rollback generation

An alert is unique per (run, signature, onset step, generation): replays never duplicate one, but after a
rollback the steps are trained again, and a collapse there is a new alert even at the same onset step.

Revision ID: 0004_collapse_actions
Revises: 0003_no_schema_change (written against 0002_metrics; 0003 changes nothing)
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004_collapse_actions"
down_revision: str | None = "0003_no_schema_change"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        batch.add_column(
            sa.Column("record_next_eval", sa.Boolean(), nullable=False, server_default=sa.false())
        )
    with op.batch_alter_table("alerts") as batch:
        batch.add_column(sa.Column("updated_at", sa.DateTime(), nullable=True))
        batch.add_column(sa.Column("generation", sa.Integer(), nullable=False, server_default="0"))
        batch.drop_constraint("uq_alerts_run_id_signature_onset_step", type_="unique")
        batch.create_unique_constraint(
            "uq_alerts_run_id_signature_onset_step_generation",
            ["run_id", "signature", "onset_step", "generation"],
        )


def downgrade() -> None:
    with op.batch_alter_table("alerts") as batch:
        batch.drop_constraint("uq_alerts_run_id_signature_onset_step_generation", type_="unique")
        batch.create_unique_constraint(
            "uq_alerts_run_id_signature_onset_step", ["run_id", "signature", "onset_step"]
        )
        batch.drop_column("generation")
        batch.drop_column("updated_at")
    with op.batch_alter_table("jobs") as batch:
        batch.drop_column("record_next_eval")
