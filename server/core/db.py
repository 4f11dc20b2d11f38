"""Database engine and sessions; Alembic migrations are applied at start."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from alembic import command
from alembic.config import Config
from sqlalchemy import Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker

MIGRATIONS = Path(__file__).resolve().parent.parent / "migrations"


POOL_SIZE = 10
POOL_OVERFLOW = 20
POOL_TIMEOUT_S = 10.0  # a request that cannot get a connection in this long is answered 503
SQLITE_BUSY_S = 10.0  # ... as is one that waited this long for SQLite's write lock


def make_engine(url: str, *, pool_size: int = POOL_SIZE, pool_timeout_s: float = POOL_TIMEOUT_S) -> Engine:
    """The engine: a bounded pool (``pool_size`` + :data:`POOL_OVERFLOW` connections), bounded
    waits (a full pool or a held SQLite lock is a 503 with Retry-After, never a 500)."""
    if url.startswith("sqlite:///"):
        Path(url.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
    sqlite = url.startswith("sqlite")
    pool = (
        {}
        if url in ("sqlite://", "sqlite:///:memory:")
        else {"pool_size": pool_size, "max_overflow": POOL_OVERFLOW, "pool_timeout": pool_timeout_s}
    )
    engine = create_engine(
        url, connect_args={"timeout": SQLITE_BUSY_S} if sqlite else {}, pool_pre_ping=not sqlite, **pool
    )
    if url.startswith("sqlite:///") and url != "sqlite:///:memory:":
        _watch_file(engine, Path(url.removeprefix("sqlite:///")))
    if sqlite:

        @event.listens_for(engine, "connect")
        def _pragmas(dbapi_connection, _record):  # type: ignore[no-untyped-def]
            cursor = dbapi_connection.cursor()
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.execute("PRAGMA journal_mode=WAL")  # readers do not block the writer
            cursor.execute("PRAGMA synchronous=NORMAL")
            cursor.close()

    return engine


class DatabaseFileGone(RuntimeError):
    """The SQLite file was deleted or replaced under the running server."""


def _watch_file(engine: Engine, path: Path) -> None:
    """Each connection taken from the pool first checks that the database file is the one the
    server opened (its device and inode): a file deleted under the running server went on taking
    writes into the unlinked inode, and the next start found an empty database (9 participants, 0).
    Now every request after the change is refused (503) until the server is restarted."""
    opened: list[tuple[int, int] | None] = []

    def identity() -> tuple[int, int] | None:
        try:
            st = os.stat(path)
        except FileNotFoundError:
            return None
        return st.st_dev, st.st_ino

    @event.listens_for(engine, "checkout")
    def _same_file(_dbapi_connection, _record, _proxy):  # type: ignore[no-untyped-def]
        now = identity()
        if not opened:
            opened.append(now)
            return
        if now != opened[0]:
            what = "deleted" if now is None else "replaced by another file"
            raise DatabaseFileGone(
                f"the database file {path} was {what} while the server ran: it takes no more requests; restore the "
                "file and restart the server"
            )


def alembic_config(url: str) -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def migrate(url: str) -> None:
    """Bring the database at ``url`` to the newest schema (from empty, too)."""
    command.upgrade(alembic_config(url), "head")


class Database:
    def __init__(
        self,
        url: str,
        *,
        apply_migrations: bool = True,
        pool_size: int = POOL_SIZE,
        pool_timeout_s: float = POOL_TIMEOUT_S,
    ) -> None:
        if apply_migrations:
            migrate(url)
        self.engine = make_engine(url, pool_size=pool_size, pool_timeout_s=pool_timeout_s)
        self.factory = sessionmaker(self.engine, expire_on_commit=False)

    @contextmanager
    def session(self) -> Iterator[Session]:
        with self.factory() as s:
            try:
                yield s
                s.commit()
            except Exception:
                s.rollback()
                raise
