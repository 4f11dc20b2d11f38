"""the audit log is hash-chained, and the database refuses to change or remove its rows

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-17 12:50:00

The rows already there are chained in id order (the chain then vouches for the log from this
migration on); then triggers refuse UPDATE and DELETE (and TRUNCATE on PostgreSQL).
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from server.core.auditchain import GENESIS, hash_of

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

REFUSAL = "the audit log is append-only"


def upgrade() -> None:
    with op.batch_alter_table("audit_log") as batch:
        batch.add_column(sa.Column("hash", sa.String(length=64), nullable=True))
    conn = op.get_bind()
    log = sa.table(
        "audit_log",
        *(sa.column(c) for c in ("id", "actor", "action", "entity", "entity_id", "hash")),
        sa.column("before", sa.JSON),
        sa.column("after", sa.JSON),
        sa.column("at", sa.DateTime(timezone=True)),
    )
    prev = GENESIS
    for row in conn.execute(sa.select(log).order_by(log.c.id)).all():
        prev = hash_of(prev, row)
        conn.execute(log.update().where(log.c.id == row.id).values(hash=prev))
    with op.batch_alter_table("audit_log") as batch:
        batch.alter_column("hash", existing_type=sa.String(length=64), nullable=False)
    if conn.dialect.name == "postgresql":
        op.execute(
            "CREATE FUNCTION audit_log_append_only() RETURNS trigger LANGUAGE plpgsql AS $$ BEGIN RAISE EXCEPTION "
            f"'{REFUSAL}'; END $$"
        )
        op.execute(
            "CREATE TRIGGER audit_log_no_change BEFORE UPDATE OR DELETE ON audit_log FOR EACH ROW EXECUTE FUNCTION "
            "audit_log_append_only()"
        )
        op.execute(
            "CREATE TRIGGER audit_log_no_truncate BEFORE TRUNCATE ON audit_log FOR EACH STATEMENT EXECUTE FUNCTION "
            "audit_log_append_only()"
        )
    else:
        op.execute(
            f"CREATE TRIGGER audit_log_no_update BEFORE UPDATE ON audit_log BEGIN SELECT RAISE(ABORT, '{REFUSAL}'); END"
        )
        op.execute(
            f"CREATE TRIGGER audit_log_no_delete BEFORE DELETE ON audit_log BEGIN SELECT RAISE(ABORT, '{REFUSAL}'); END"
        )


def downgrade() -> None:
    if op.get_bind().dialect.name == "postgresql":
        op.execute("DROP TRIGGER audit_log_no_truncate ON audit_log")
        op.execute("DROP TRIGGER audit_log_no_change ON audit_log")
        op.execute("DROP FUNCTION audit_log_append_only()")
    else:
        op.execute("DROP TRIGGER audit_log_no_delete")
        op.execute("DROP TRIGGER audit_log_no_update")
    with op.batch_alter_table("audit_log") as batch:
        batch.drop_column("hash")
