"""ended sign-ins: signing out ends that sign-in only (its token's sid)

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-18 02:30:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "ended_sign_ins",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("sid", sa.String(length=32), nullable=False, unique=True),
        sa.Column("operator_id", sa.Integer(), sa.ForeignKey("operators.id"), nullable=False),
        sa.Column("expires_at", sa.DateTime(timezone=True), nullable=False),
    )


def downgrade() -> None:
    op.drop_table("ended_sign_ins")
