"""PostgreSQL metric ingest: points and rollups lose their per-row foreign key checks; fill factors for updates

On PostgreSQL a foreign key is checked by a trigger that runs once per inserted row (a lookup and a row lock
on metric_keys): storing a 10,000-point batch spent 54 of its 92 ms of INSERT there. Ingest takes its key ids
from metric_keys rows it has just read or created in the same transaction, under the run's row lock, so the
check guards nothing ingest could get wrong. The ON DELETE CASCADE it gave is kept by one statement-level
trigger: deleting series (or the runs that own them) deletes their points and rollups, once per statement.

metric_keys and metric_rollups are updated in place on every batch (a series' summary; the last chunk of
each rollup level), never in an indexed column, so free room on each page lets PostgreSQL keep those updates
on the page (HOT) instead of adding index entries; metric_points is append-only and keeps the default.

SQLite keeps its foreign keys: there a check is an index probe inside the same B-tree walk, and cheap.

Revision ID: 0010_pg_metric_ingest
Revises: 0009_metric_retention
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

revision: str = "0010_pg_metric_ingest"
down_revision: str | None = "0009_metric_retention"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

FOREIGN_KEYS = {
    "metric_points": "fk_metric_points_key_id_metric_keys",
    "metric_rollups": "fk_metric_rollups_key_id_metric_keys",
}
CASCADE_FUNCTION = """
CREATE FUNCTION metric_keys_delete_data() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    DELETE FROM metric_points WHERE key_id IN (SELECT id FROM deleted_keys);
    DELETE FROM metric_rollups WHERE key_id IN (SELECT id FROM deleted_keys);
    RETURN NULL;
END
$$
"""
CASCADE_TRIGGER = (
    "CREATE TRIGGER metric_keys_delete_data AFTER DELETE ON metric_keys "
    "REFERENCING OLD TABLE AS deleted_keys FOR EACH STATEMENT EXECUTE FUNCTION metric_keys_delete_data()"
)
# Percent of each heap page filled by inserts; the rest is room for updates of that page's rows.
FILL_FACTORS = {"metric_keys": 70, "metric_rollups": 90}


def upgrade() -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    for table, name in FOREIGN_KEYS.items():
        op.drop_constraint(name, table, type_="foreignkey")
    op.execute(CASCADE_FUNCTION)
    op.execute(CASCADE_TRIGGER)
    for table, percent in FILL_FACTORS.items():
        op.execute(f"ALTER TABLE {table} SET (fillfactor = {percent})")


def downgrade() -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    for table in FILL_FACTORS:
        op.execute(f"ALTER TABLE {table} RESET (fillfactor)")
    op.execute("DROP TRIGGER metric_keys_delete_data ON metric_keys")
    op.execute("DROP FUNCTION metric_keys_delete_data()")
    for table, name in FOREIGN_KEYS.items():
        # Rows whose series is gone could only come from a write outside ingest; the key refuses them.
        op.execute(f"DELETE FROM {table} WHERE key_id NOT IN (SELECT id FROM metric_keys)")
        op.create_foreign_key(name, table, "metric_keys", ["key_id"], ["id"], ondelete="CASCADE")
