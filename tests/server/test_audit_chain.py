"""The audit log is hash-chained and append-only in the database itself: raw SQL cannot
change or remove a row while the triggers stand, and a change made without them is found by
``comanip audit verify``."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from sqlalchemy import text
from sqlalchemy.exc import DatabaseError

from server.core.auditchain import GENESIS
from server.crud import audit
from tests.server.conftest import Lab


def _drop_the_triggers(db: object, dialect: str) -> None:
    """What someone with the database owner's rights could do: the chain must still tell."""
    if dialect == "postgresql":
        db.execute(text("DROP TRIGGER audit_log_no_change ON audit_log"))  # type: ignore[attr-defined]
    else:
        db.execute(text("DROP TRIGGER audit_log_no_update"))  # type: ignore[attr-defined]
        db.execute(text("DROP TRIGGER audit_log_no_delete"))  # type: ignore[attr-defined]


def _verify_cli(url: str, data_dir: Path, **extra: str) -> tuple[int, dict[str, object]]:
    env = {"COMANIP_DATABASE_URL": url, "COMANIP_DATA_DIR": str(data_dir), "PATH": "/usr/bin:/bin", **extra}
    done = subprocess.run(
        [sys.executable, "-m", "server.cli", "audit", "verify", "--json"], env=env, capture_output=True, text=True
    )
    assert done.stderr == "" or "Traceback" not in done.stderr, done.stderr
    return done.returncode, json.loads(done.stdout)


def test_every_row_is_chained_and_raw_sql_cannot_change_or_remove_one(lab: Lab) -> None:
    p = lab.api.enrol("hri")
    lab.api.consent(p["id"], "v1")
    with lab.app.state.database.session() as db:
        result = audit.verify(db)
        assert result["ok"], result
        assert result["rows"] >= 3
        first = db.execute(text("SELECT hash FROM audit_log ORDER BY id LIMIT 1")).scalar()
        assert isinstance(first, str)
        assert len(first) == 64
        assert first != GENESIS
    for statement in ("UPDATE audit_log SET actor = 'someone else' WHERE id = 1", "DELETE FROM audit_log WHERE id = 1"):
        with lab.app.state.database.session() as db, pytest.raises(DatabaseError, match="append-only"):
            db.execute(text(statement))
    if lab.app.state.database.engine.dialect.name == "postgresql":
        with lab.app.state.database.session() as db, pytest.raises(DatabaseError, match="append-only"):
            db.execute(text("TRUNCATE audit_log"))
    with lab.app.state.database.session() as db:
        assert audit.verify(db)["ok"]


@pytest.mark.parametrize("tampering", ["change", "remove"])
def test_a_row_changed_or_removed_behind_the_triggers_is_named_by_audit_verify(
    lab: Lab, tmp_path: Path, tampering: str
) -> None:
    for _ in range(3):
        lab.api.enrol("hri")
    url = lab.settings.resolved_database_url
    assert _verify_cli(url, lab.settings.data_dir)[0] == 0
    with lab.app.state.database.session() as db:
        dialect = db.get_bind().dialect.name
        _drop_the_triggers(db, dialect)
        if tampering == "change":
            db.execute(text("UPDATE audit_log SET actor = 'someone else' WHERE id = 2"))
        else:
            db.execute(text("DELETE FROM audit_log WHERE id = 2"))
        db.commit()
    code, report = _verify_cli(url, lab.settings.data_dir)
    assert code == 1
    assert report["ok"] is False
    if tampering == "change":
        assert report["first_bad_id"] == 2
        assert "does not match its hash" in str(report["reason"])
    else:
        assert report["first_bad_id"] == 3
        assert "row 2 is missing" in str(report["reason"])


@pytest.mark.parametrize("tampering", ["cut the tail", "rewrite with the hashes recomputed", "edit the head file"])
def test_a_cut_tail_or_a_recomputed_rewrite_is_found_against_the_head_kept_outside_the_database(
    lab: Lab, tampering: str
) -> None:
    """``audit verify`` missed 5 rows deleted from the end (still "ok") and a rewrite with the
    hashes recomputed (the chain has no secret)."""
    from server.core.auditchain import hash_of
    from server.models import AuditEntry

    for _ in range(3):
        lab.api.enrol("hri")
    url, data_dir = lab.settings.resolved_database_url, lab.settings.data_dir
    key = {"COMANIP_SECRET_KEY": "test-secret"}  # the Lab's
    code, report = _verify_cli(url, data_dir, **key)
    assert code == 0, report
    head = report["head"]
    assert isinstance(head, dict)
    assert head["ok"] is True
    last = int(head["id"])
    with lab.app.state.database.session() as db:
        _drop_the_triggers(db, db.get_bind().dialect.name)
        if tampering == "cut the tail":
            db.execute(text(f"DELETE FROM audit_log WHERE id > {last - 2}"))
        elif tampering == "rewrite with the hashes recomputed":
            db.execute(text("UPDATE audit_log SET actor = 'someone else' WHERE id = 2"))
            prev = GENESIS
            for row in db.query(AuditEntry).order_by(AuditEntry.id):
                db.execute(text("UPDATE audit_log SET hash = :h WHERE id = :i"), {"h": hash_of(prev, row), "i": row.id})
                prev = hash_of(prev, row)
        db.commit()
    if tampering == "edit the head file":
        path = data_dir / "audit.head"
        path.write_text(path.read_text().replace(f'"id": {last}', f'"id": {last - 1}'))
    with lab.app.state.database.session() as db:
        assert audit.verify(db)["ok"] is True  # the chain alone sees nothing wrong
    code, report = _verify_cli(url, data_dir, **key)
    assert code == 1
    assert report["ok"] is False
    expected = {
        "cut the tail": f"rows were cut from the end of the log: row {last}, the last this server wrote, is gone",
        "rewrite with the hashes recomputed": f"row {last} was rewritten",
        "edit the head file": "was altered",
    }[tampering]
    assert expected in str(report["reason"])


def test_writers_at_the_same_time_extend_one_chain(lab: Lab) -> None:
    database = lab.app.state.database
    errors: list[BaseException] = []

    def write(k: int) -> None:
        try:
            for i in range(5):
                with database.session() as db:
                    audit.record(db, f"writer-{k}", "session.note", "session", None, None, {"i": i})
                    db.commit()
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=write, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    with database.session() as db:
        result = audit.verify(db)
        notes = db.execute(text("SELECT count(*) FROM audit_log WHERE actor LIKE 'writer-%'")).scalar()
    assert result["ok"], result
    assert notes == 40


def test_the_migration_chains_the_rows_already_there(db_url: str) -> None:
    from datetime import UTC, datetime

    from alembic import command

    from server.core.db import alembic_config, make_engine, migrate
    from server.crud.audit import verify

    command.upgrade(alembic_config(db_url), "0002")  # a database from before the chain
    engine = make_engine(db_url)
    with engine.begin() as conn:
        for i in range(3):
            conn.execute(
                text(
                    "INSERT INTO audit_log (at, actor, action, entity, entity_id, before, after) VALUES (:at, 'admin', "
                    "'study.register', 'study', :i, NULL, :after)"
                ),
                {
                    "at": datetime(2026, 12, 1, 9, 0, i, 250_000, tzinfo=UTC),
                    "i": i,
                    "after": json.dumps({"k": i, "name": "Zoë"}),
                },
            )
    migrate(db_url)
    from sqlalchemy.orm import Session

    with Session(engine) as db:
        result = verify(db)
    engine.dispose()
    assert result["ok"], result
    assert result["rows"] == 3
