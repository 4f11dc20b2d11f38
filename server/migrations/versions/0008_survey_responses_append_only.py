"""survey responses append-only: the database refuses to change or remove one

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-24 05:40:00
"""

from collections.abc import Sequence

from alembic import op

revision: str = "0008"
down_revision: str | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

REFUSAL = "survey responses are append-only"


def upgrade() -> None:
    if op.get_bind().dialect.name == "postgresql":
        op.execute(
            "CREATE FUNCTION survey_responses_append_only() RETURNS trigger LANGUAGE plpgsql AS $$ BEGIN RAISE "
            f"EXCEPTION '{REFUSAL}'; END $$"
        )
        op.execute(
            "CREATE TRIGGER survey_responses_no_change BEFORE UPDATE OR DELETE ON survey_responses FOR EACH ROW "
            "EXECUTE FUNCTION survey_responses_append_only()"
        )
        op.execute(
            "CREATE TRIGGER survey_responses_no_truncate BEFORE TRUNCATE ON survey_responses FOR EACH STATEMENT "
            "EXECUTE FUNCTION survey_responses_append_only()"
        )
    else:
        op.execute(
            "CREATE TRIGGER survey_responses_no_update BEFORE UPDATE ON survey_responses BEGIN SELECT RAISE(ABORT, "
            f"'{REFUSAL}'); END"
        )
        op.execute(
            "CREATE TRIGGER survey_responses_no_delete BEFORE DELETE ON survey_responses BEGIN SELECT RAISE(ABORT, "
            f"'{REFUSAL}'); END"
        )


def downgrade() -> None:
    if op.get_bind().dialect.name == "postgresql":
        op.execute("DROP TRIGGER survey_responses_no_truncate ON survey_responses")
        op.execute("DROP TRIGGER survey_responses_no_change ON survey_responses")
        op.execute("DROP FUNCTION survey_responses_append_only()")
    else:
        op.execute("DROP TRIGGER survey_responses_no_delete")
        op.execute("DROP TRIGGER survey_responses_no_update")
