"""The audit log's hash chain.

Each row carries ``hash``: SHA-256 over the previous row's hash and the row's own fields (id,
time, actor, action, entity, before, after), the first row chained to :data:`GENESIS`. Changing,
removing or inserting a row anywhere breaks every hash from there on, so ``comanip audit verify``
names the first row that does not follow. (The database's triggers refuse UPDATE, DELETE and
TRUNCATE on the table; the chain is what tells, afterwards, if someone with the rights to drop
them changed the log anyway.)
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from datetime import UTC, datetime
from typing import Any

GENESIS = "0" * 64


def _instant(at: datetime) -> str:
    """The row's time in one spelling whatever the database gave back (SQLite: naive UTC)."""
    if at.tzinfo is None:
        at = at.replace(tzinfo=UTC)
    return at.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def row_hash(
    prev: str,
    *,
    id: int,
    at: datetime,
    actor: str,
    action: str,
    entity: str,
    entity_id: int | None,
    before: Any,
    after: Any,
) -> str:
    fields = [id, _instant(at), actor, action, entity, entity_id, before, after]
    payload = json.dumps(
        fields, sort_keys=True, separators=(",", ":"), ensure_ascii=False
    )  # a NaN as Python writes it (NaN): as SQLite keeps it
    return hashlib.sha256(f"{prev}\n{payload}".encode()).hexdigest()


def hash_of(prev: str, row: Any) -> str:
    """:func:`row_hash` of an :class:`~server.models.AuditEntry` (or a row with its fields)."""
    return row_hash(
        prev,
        id=row.id,
        at=row.at,
        actor=row.actor,
        action=row.action,
        entity=row.entity,
        entity_id=row.entity_id,
        before=row.before,
        after=row.after,
    )


def verify(rows: Iterable[Any]) -> dict[str, Any]:
    """Walk ``rows`` in id order: ``ok``, how many rows, and the first that breaks the chain."""
    prev, expected_id, n = GENESIS, None, 0
    for row in rows:
        n += 1
        if expected_id is not None and row.id != expected_id:
            return {
                "ok": False,
                "rows": n,
                "first_bad_id": row.id,
                "reason": f"row {expected_id} is missing (the log goes from {expected_id - 1} to {row.id})",
            }
        if row.hash != hash_of(prev, row):
            return {
                "ok": False,
                "rows": n,
                "first_bad_id": row.id,
                "reason": f"row {row.id} does not match its hash: it, or a row before it, was changed",
            }
        prev, expected_id = row.hash, row.id + 1
    return {"ok": True, "rows": n, "first_bad_id": None, "reason": None, "head": prev}
