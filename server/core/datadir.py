"""The data directory: private to the operator's account, and used by one server at a time.

It holds the SQLite database (password hashes, demographics, consent), the secret key, the
generated admin password and the trial files: the directory is made 0700 and the database file
0600 (SQLite gives its journal and WAL files the database's mode). A server holds an exclusive
lock on ``server.lock`` from before it touches the database until it exits, so a second
``comanip serve`` on the same directory refuses to start instead of "recovering" the first
server's running trial.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import threading
from pathlib import Path

from sqlalchemy.engine import make_url

from control.errors import ComanipError

LOCK_NAME = "server.lock"


def prepare(path: Path) -> None:
    """Create the directory (0700), or make an existing one of ours private."""
    path.mkdir(parents=True, exist_ok=True, mode=0o700)
    if path.stat().st_uid == os.getuid():
        path.chmod(0o700)


def restrict_sqlite(url: str) -> None:
    """Create the SQLite database file 0600 before SQLite does (then its journals follow)."""
    parsed = make_url(url)
    if parsed.get_backend_name() != "sqlite" or not parsed.database or parsed.database == ":memory:":
        return
    db = Path(parsed.database)
    if not db.exists():
        os.close(os.open(db, os.O_WRONLY | os.O_CREAT, 0o600))
    for f in (db, *(db.with_name(db.name + suffix) for suffix in ("-wal", "-shm", "-journal"))):
        with contextlib.suppress(FileNotFoundError, PermissionError):
            if f.stat().st_uid == os.getuid():
                f.chmod(0o600)


_HELD: dict[Path, tuple[int, int]] = {}  # this process's locks: path -> (fd, holders)
_HELD_LOCK = threading.Lock()


class DataDirLock:
    """The exclusive lock of one server process on its data directory (released when it exits).
    Within one process it is shared (an app started twice, as tests and the API fuzzer do);
    another process is refused."""

    def __init__(self, path: Path) -> None:
        self.path = (path / LOCK_NAME).resolve()
        self.held = False

    def acquire(self) -> None:
        with _HELD_LOCK:
            if self.path in _HELD:
                fd, holders = _HELD[self.path]
                _HELD[self.path] = (fd, holders + 1)
                self.held = True
                return
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.read(fd, 64).decode(errors="replace").strip() or "unknown"
                os.close(fd)
                raise ComanipError(
                    f"another comanip server (pid {holder}) is using the data directory {self.path.parent}; stop it "
                    "first, or give this one its own COMANIP_DATA_DIR"
                ) from None
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
            _HELD[self.path] = (fd, 1)
            self.held = True

    def release(self) -> None:
        with _HELD_LOCK:
            if not self.held or self.path not in _HELD:
                return
            self.held = False
            fd, holders = _HELD[self.path]
            if holders > 1:
                _HELD[self.path] = (fd, holders - 1)
                return
            del _HELD[self.path]
            with contextlib.suppress(OSError):
                os.close(fd)
