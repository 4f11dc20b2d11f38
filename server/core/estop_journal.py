"""The E-STOP latch on disk, and its audit when the database can take it.

An E-STOP is answered without the database: the robot is told first, then the press is appended
to ``DATA_DIR/estop.journal`` (one JSON line, written with ``O_APPEND`` and ``fsync``'d before the
answer; the file is 0600) and its audit row is written by :class:`AuditQueue`'s own thread, retried
until the database takes it (a locked or unreachable database delays the row, never the stop or
its answer). A reset is appended the same way. At start-up the latch is the journal's last entry
for this site, and every journal entry that has no audit row yet (matched by its ``id``) gets one.
A torn last line (power lost mid-write) is skipped.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import threading
import uuid
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

JOURNAL = "estop.journal"


class EstopJournal:
    """The append-only file of E-STOP presses and resets."""

    def __init__(self, path: Path, site: str) -> None:
        self.path = Path(path)
        self.site = site
        self._lock = threading.Lock()

    def append(self, action: str, by: str, reason: str, **extra: Any) -> dict[str, Any]:
        """One entry (``action``: ``estop`` or ``reset``), on disk before this returns.

        Raises:
            OSError: the file cannot be written (the caller still stopped the robot).
        """
        entry = {
            "id": uuid.uuid4().hex,
            "action": action,
            "at": datetime.now(UTC).isoformat(),
            "by": by,
            "reason": reason,
            "site": self.site,
            **extra,
        }
        line = (json.dumps(entry, separators=(",", ":"), default=str) + "\n").encode()
        with self._lock:
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o600)
            try:
                os.write(fd, line)
                os.fsync(fd)
            finally:
                os.close(fd)
        return entry

    def entries(self) -> list[dict[str, Any]]:
        """This site's entries, oldest first (lines that do not read are skipped)."""
        try:
            raw = self.path.read_bytes()
        except FileNotFoundError:
            return []
        out = []
        for line in raw.splitlines():
            try:
                entry = json.loads(line)
            except ValueError:
                continue  # a torn last line
            if isinstance(entry, dict) and entry.get("site") == self.site and entry.get("action") in ("estop", "reset"):
                out.append(entry)
        return out

    def latch(self) -> dict[str, Any] | None:
        """The latch the journal's last entry leaves (None: the journal has none for this site)."""
        entries = self.entries()
        if not entries:
            return None
        last = entries[-1]
        return {
            "latched": last["action"] == "estop",
            "at": last.get("at"),
            "by": last.get("by"),
            "reason": last.get("reason"),
        }


class AuditQueue:
    """Writes audit rows on its own thread, retrying each until ``write`` succeeds: ``write(row)``
    raises while the database cannot take it. Rows keep their order."""

    def __init__(self, write: Callable[[dict[str, Any]], None], retry_s: float = 1.0) -> None:
        self.write = write
        self.retry_s = retry_s
        self.rows: queue.Queue[dict[str, Any]] = queue.Queue()
        self.failures = 0
        self.written = 0
        self.pending = 0  # rows put and not yet written
        self._count = threading.Lock()
        self._idle = threading.Event()
        self._idle.set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="estop-audit", daemon=True)
        self._thread.start()

    def put(self, row: dict[str, Any]) -> None:
        with self._count:
            self.pending += 1
            self._idle.clear()
        self.rows.put(row)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                row = self.rows.get(timeout=0.2)
            except queue.Empty:
                continue
            while True:
                try:
                    self.write(row)
                    self.written += 1
                    with self._count:
                        self.pending -= 1
                        if self.pending == 0:
                            self._idle.set()
                    break
                except Exception as exc:  # the database is locked, gone or full: keep the row, retry
                    self.failures += 1
                    if self.failures in (1, 10, 100) or self.failures % 1000 == 0:
                        log.warning(
                            "an E-STOP's audit row waits for the database (%d tries so far): %s", self.failures, exc
                        )
                    if self._stop.wait(self.retry_s):
                        return

    def flush(self, timeout_s: float) -> bool:
        """Wait until every row is written (True) or ``timeout_s`` passed (False)."""
        return self._idle.wait(timeout_s)

    def close(self, timeout_s: float = 2.0) -> None:
        self.flush(timeout_s)
        self._stop.set()
        self._thread.join(timeout=timeout_s)
