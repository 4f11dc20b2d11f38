"""The append-only audit log: every state change and operator action."""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.models import AuditEntry


def record(db: Session, actor: str, action: str, entity: str, entity_id: int | None, before: dict[str, Any] | None = None, after: dict[str, Any] | None = None) -> AuditEntry:
    entry = AuditEntry(actor=actor, action=action, entity=entity, entity_id=entity_id, before=before, after=after)
    db.add(entry)
    db.flush()
    return entry


def entries(db: Session, *, entity: str | None = None, entity_id: int | None = None, limit: int = 1000, after_id: int = 0) -> list[AuditEntry]:
    q = select(AuditEntry).where(AuditEntry.id > after_id).order_by(AuditEntry.id).limit(limit)
    if entity is not None:
        q = q.where(AuditEntry.entity == entity)
    if entity_id is not None:
        q = q.where(AuditEntry.entity_id == entity_id)
    return list(db.scalars(q))
