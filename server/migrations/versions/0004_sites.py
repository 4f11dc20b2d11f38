"""sites: each trial attempt belongs to the site (server) that ran it; one running trial per site

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-17 23:30:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

RUNNING = "state = 'running'"


def upgrade() -> None:
    with op.batch_alter_table("trial_attempts") as batch:
        batch.add_column(sa.Column("site", sa.String(length=32), nullable=False, server_default="main"))
        batch.drop_index("one_running_trial", sqlite_where=sa.text(RUNNING), postgresql_where=sa.text(RUNNING))
        batch.create_index(
            "one_running_trial_per_site",
            ["site"],
            unique=True,
            sqlite_where=sa.text(RUNNING),
            postgresql_where=sa.text(RUNNING),
        )


def downgrade() -> None:
    # Back to one running trial in the whole database: only possible when at most one runs.
    with op.batch_alter_table("trial_attempts") as batch:
        batch.drop_index("one_running_trial_per_site", sqlite_where=sa.text(RUNNING), postgresql_where=sa.text(RUNNING))
        batch.create_index(
            "one_running_trial",
            ["state"],
            unique=True,
            sqlite_where=sa.text(RUNNING),
            postgresql_where=sa.text(RUNNING),
        )
        batch.drop_column("site")
