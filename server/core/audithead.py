"""The audit log's head, kept outside the database.

The hash chain (:mod:`server.core.auditchain`) finds a row changed in the middle, but not rows
deleted from the end (5 deleted: still "ok"), nor a log rewritten with every hash recomputed (the
chain has no secret). So after each audit row is committed, the server writes the newest row's
id and hash to ``DATA_DIR/audit.head`` (atomically, 0600) with an HMAC-SHA256 of them under the
server's secret key. ``comanip audit verify`` then also checks that the head's row is in the
database with that hash: a cut tail ("rows were cut from the end of the log") and a recomputed rewrite
("row N was rewritten") are named, and a head file that was edited fails its MAC. Several servers
on one PostgreSQL each keep the head of the rows they wrote.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import threading
from pathlib import Path
from typing import Any

HEAD = "audit.head"


def head_key(secret: bytes) -> bytes:
    """The key of the head's MAC, derived from the server's secret (which also signs tokens)."""
    return hmac.new(secret, b"comanip audit head", hashlib.sha256).digest()


def _mac(key: bytes, row_id: int, digest: str) -> str:
    return hmac.new(key, f"{row_id}:{digest}".encode(), hashlib.sha256).hexdigest()


class AuditHead:
    def __init__(self, path: Path, key: bytes) -> None:
        self.path = Path(path)
        self.key = key
        self._lock = threading.Lock()
        current = self.read()
        self._id = int(current["id"]) if current and current.get("ok") else 0

    def advance(self, row_id: int, digest: str) -> None:
        """A committed row: the head moves to it (never back: writers may finish out of order)."""
        with self._lock:
            if row_id <= self._id:
                return
            self._id = row_id
            data = json.dumps({"id": row_id, "hash": digest, "mac": _mac(self.key, row_id, digest)}).encode()
            tmp = self.path.with_name(self.path.name + ".tmp")
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            try:
                os.write(fd, data)
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, self.path)

    def read(self) -> dict[str, Any] | None:
        """The head as written (``ok``: its MAC holds), or None when there is none."""
        try:
            head = json.loads(self.path.read_bytes())
            row_id, digest, mac = int(head["id"]), str(head["hash"]), str(head["mac"])
        except FileNotFoundError:
            return None
        except (ValueError, KeyError, TypeError):
            return {"ok": False, "reason": f"the audit head {self.path} does not read"}
        if not hmac.compare_digest(mac, _mac(self.key, row_id, digest)):
            return {
                "ok": False,
                "reason": f"the audit head {self.path} was altered (its MAC does not match the server's key)",
            }
        return {"ok": True, "id": row_id, "hash": digest}


def check(head: dict[str, Any] | None, row_hash: str | None, last_id: int | None) -> dict[str, Any]:
    """The head against the database: its row there with the same hash."""
    if head is None:
        return {"ok": True, "reason": "no head kept (no row written by a server with a data directory here)"}
    if not head["ok"]:
        return {"ok": False, "reason": head["reason"]}
    row_id = head["id"]
    if row_hash is None:
        return {
            "ok": False,
            "id": row_id,
            "reason": f"rows were cut from the end of the log: row {row_id}, the last this server wrote, is gone (the "
            f"log now ends at row {last_id or 0})",
        }
    if row_hash != head["hash"]:
        return {
            "ok": False,
            "id": row_id,
            "reason": f"row {row_id} was rewritten: its hash is not the one this server recorded (the log was "
            "rewritten with the hashes recomputed)",
        }
    return {"ok": True, "id": row_id, "reason": None}
