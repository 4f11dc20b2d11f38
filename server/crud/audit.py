"""The append-only audit log: every state change and operator action."""

from __future__ import annotations

from typing import Any

from sqlalchemy import Engine, event, select, text
from sqlalchemy.orm import Session

from server.core.auditchain import GENESIS, row_hash
from server.core.auditchain import verify as verify_rows
from server.core.audithead import AuditHead
from server.core.audithead import check as check_head
from server.models import AuditEntry
from server.models.tables import utcnow

AUDIT_LOCK = 0x636F6D61  # the PostgreSQL advisory lock that orders the chain's writers ("coma")


def record(
    db: Session,
    actor: str,
    action: str,
    entity: str,
    entity_id: int | None,
    before: dict[str, Any] | None = None,
    after: dict[str, Any] | None = None,
) -> AuditEntry:
    """Append one row, chained to the last (:mod:`server.core.auditchain`). Writers take turns
    until their transaction ends, so no two rows chain to the same predecessor: PostgreSQL by an
    advisory lock, SQLite by its write lock (taken before the last row is read)."""
    if db.get_bind().dialect.name == "postgresql":
        db.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": AUDIT_LOCK})
    else:
        db.execute(text("UPDATE audit_log SET id = id WHERE 0"))  # begins the write: the newest state
    last = db.execute(select(AuditEntry.id, AuditEntry.hash).order_by(AuditEntry.id.desc()).limit(1)).first()
    prev_id, prev = (last[0], last[1]) if last is not None else (0, GENESIS)
    at = utcnow()
    fields: dict[str, Any] = {
        "id": prev_id + 1,
        "at": at,
        "actor": actor,
        "action": action,
        "entity": entity,
        "entity_id": entity_id,
        "before": before,
        "after": after,
    }
    digest = row_hash(prev, **fields)
    entry = AuditEntry(**fields, hash=digest)
    db.add(entry)
    db.flush()
    head = _HEAD.get(id(db.get_bind().engine))
    if head is not None:
        event.listen(db, "after_commit", lambda _s: head.advance(entry.id, digest), once=True)
    return entry


# The audit head each engine's rows advance (server.core.audithead), set by the server at start.
_HEAD: dict[int, AuditHead] = {}


def keep_head(engine: Engine, head: AuditHead | None) -> None:
    """Advance ``head`` after every committed row written through ``engine`` (None: no more)."""
    if head is None:
        _HEAD.pop(id(engine), None)
    else:
        _HEAD[id(engine)] = head


def verify(db: Session, head: AuditHead | None = None) -> dict[str, Any]:
    """``comanip audit verify``: the whole log against its chain, and its end against ``head``
    (the newest row this server wrote, kept outside the database with a MAC)."""
    result = verify_rows(db.scalars(select(AuditEntry).order_by(AuditEntry.id)).yield_per(1000))
    if head is None:
        return result
    kept = head.read()
    row_hash = (
        None
        if kept is None or not kept.get("ok")
        else db.scalar(select(AuditEntry.hash).where(AuditEntry.id == kept["id"]))
    )
    last_id = db.scalar(select(AuditEntry.id).order_by(AuditEntry.id.desc()).limit(1))
    checked = check_head(kept, row_hash, last_id)
    out = {**result, "head": checked}
    if result["ok"] and not checked["ok"]:
        out.update(ok=False, reason=checked["reason"], first_bad_id=checked.get("id"))
    return out


def entries(
    db: Session, *, entity: str | None = None, entity_id: int | None = None, limit: int = 1000, after_id: int = 0
) -> list[AuditEntry]:
    q = select(AuditEntry).where(AuditEntry.id > after_id).order_by(AuditEntry.id).limit(limit)
    if entity is not None:
        q = q.where(AuditEntry.entity == entity)
    if entity_id is not None:
        q = q.where(AuditEntry.entity_id == entity_id)
    return list(db.scalars(q))
