"""One server per site on a shared database.

Two servers started with the same site name on one PostgreSQL (both default to ``main``, each
with its own data directory) used to run side by side: the second's start-up marked the first's
live trial aborted and then started its own. The data directory's lock cannot see that, so the
site itself is leased in the database (``site_leases``): a server takes its site's lease at
start-up, before it recovers anything, renews it every :data:`RENEW_S` and gives it back when it
stops. A lease renewed within :data:`LEASE_S` by another server refuses the start, naming the
holder; one not renewed for that long (its server was killed on another machine), or held by a
process of this machine that is gone, is taken over. Apps of one process share the lease (an app
started twice, as tests and the API fuzzer do).
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import uuid
from datetime import UTC, datetime
from pathlib import Path

from sqlalchemy import delete, text, update

from control.errors import ComanipError
from server.core.db import Database
from server.models import SiteLease

log = logging.getLogger(__name__)

LEASE_S = 20.0
RENEW_S = 5.0
PROCESS_HOLDER = uuid.uuid4().hex  # this process
_HELD: dict[tuple[str, str], int] = {}  # (database url, site) -> apps of this process holding it
_HELD_LOCK = threading.Lock()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class Lease:
    """The lease of ``site`` for this process (:meth:`acquire`, then :meth:`release`)."""

    def __init__(self, database: Database, site: str, data_dir: Path) -> None:
        self.database = database
        self.site = site
        self.data_dir = str(Path(data_dir).resolve())
        self.key = (str(database.engine.url), site)
        self.holder = PROCESS_HOLDER
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def acquire(self) -> None:
        """Take the site's lease, or share this process's.

        Raises:
            ComanipError: another server holds it.
        """
        with _HELD_LOCK:
            if _HELD.get(self.key):
                _HELD[self.key] += 1
                return
            self._take()
            _HELD[self.key] = 1
        self._thread = threading.Thread(target=self._renew, name="site-lease", daemon=True)
        self._thread.start()

    def _take(self) -> None:
        host = socket.gethostname()
        now = datetime.now(UTC)
        with self.database.session() as db:
            if db.get_bind().dialect.name == "postgresql":
                db.execute(text("LOCK TABLE site_leases IN SHARE ROW EXCLUSIVE MODE"))  # one start-up at a time
            else:
                db.execute(text("UPDATE site_leases SET site = site WHERE 0"))  # SQLite's write lock, taken first
            row = db.get(SiteLease, self.site)
            if row is not None and row.holder != self.holder:
                renewed = row.renewed_at if row.renewed_at.tzinfo else row.renewed_at.replace(tzinfo=UTC)
                age = (now - renewed).total_seconds()
                gone = row.host == host and not _alive(row.pid)
                if age < LEASE_S and not gone:
                    raise ComanipError(
                        f"site {self.site!r} is run by another server (pid {row.pid} on {row.host}, data directory "
                        f"{row.data_dir}; "
                        f"its lease renewed {age:.0f} s ago): give this server its own COMANIP_SITE, or stop that one"
                    )
                log.warning(
                    "taking over site %r from pid %d on %s (%s)",
                    self.site,
                    row.pid,
                    row.host,
                    "gone" if gone else f"silent for {age:.0f} s",
                )
            if row is None:
                db.add(
                    SiteLease(
                        site=self.site,
                        holder=self.holder,
                        host=host,
                        pid=os.getpid(),
                        data_dir=self.data_dir,
                        renewed_at=now,
                    )
                )
            else:
                row.holder, row.host, row.pid, row.data_dir, row.renewed_at = (
                    self.holder,
                    host,
                    os.getpid(),
                    self.data_dir,
                    now,
                )

    def _renew(self) -> None:
        while not self._stop.wait(RENEW_S):
            try:
                with self.database.session() as db:
                    done = db.execute(
                        update(SiteLease)
                        .where(SiteLease.site == self.site, SiteLease.holder == self.holder)
                        .values(renewed_at=datetime.now(UTC))
                    )
                if done.rowcount == 0:  # type: ignore[attr-defined]
                    log.error(
                        "site %r: this server's lease was taken over by another server; stop one of them", self.site
                    )
            except Exception as exc:  # a busy database: the next renewal tries again
                log.warning("site %r: the lease could not be renewed: %s", self.site, exc)

    def release(self) -> None:
        with _HELD_LOCK:
            held = _HELD.get(self.key, 0)
            if held > 1:
                _HELD[self.key] = held - 1
                return
            _HELD.pop(self.key, None)
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        try:
            with self.database.session() as db:
                db.execute(delete(SiteLease).where(SiteLease.site == self.site, SiteLease.holder == self.holder))
        except Exception as exc:  # it expires by itself
            log.warning(
                "site %r: the lease could not be given back (it expires in %.0f s): %s", self.site, LEASE_S, exc
            )
