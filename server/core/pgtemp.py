"""A throwaway PostgreSQL cluster in a temporary directory, listening on 127.0.0.1 only: the
test suite's PostgreSQL and ``comanip bench server --database postgresql``'s."""

from __future__ import annotations

import glob
import itertools
import os
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path

from control.errors import ComanipError


def pg_bin(name: str) -> str | None:
    found = shutil.which(name)
    if found:
        return found
    candidates = sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"))
    return candidates[-1] if candidates else None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class PostgresServer:
    """``initdb`` and ``pg_ctl start`` in a temp dir (as the ``postgres`` user when run as root,
    which initdb refuses); :meth:`new_database` creates an empty database and returns its URL."""

    def __init__(self) -> None:
        initdb, pg_ctl = pg_bin("initdb"), pg_bin("pg_ctl")
        if not initdb or not pg_ctl:
            raise ComanipError("PostgreSQL is not installed (make test installs it: apt-get install postgresql)")
        self.root = Path(tempfile.mkdtemp(prefix="comanip-pg-"))
        self.data = self.root / "data"
        self.port = _free_port()
        self.as_user: list[str] = []
        if os.geteuid() == 0:
            shutil.chown(self.root, "postgres")
            self.as_user = ["runuser", "-u", "postgres", "--"]
        subprocess.run(
            [*self.as_user, initdb, "-D", str(self.data), "-A", "trust", "-U", "comanip", "--no-sync", "-E", "UTF8"],
            check=True,
            capture_output=True,
        )
        opts = (
            f"-k {self.root} -p {self.port} -c listen_addresses=127.0.0.1 -c fsync=off -c full_page_writes=off -c "
            "max_connections=200"
        )
        subprocess.run(
            [*self.as_user, pg_ctl, "-D", str(self.data), "-o", opts, "-l", str(self.root / "log"), "-w", "start"],
            check=True,
            capture_output=True,
        )
        self.pg_ctl = pg_ctl
        self._counter = itertools.count()

    def url(self, database: str) -> str:
        return f"postgresql+psycopg://comanip@127.0.0.1:{self.port}/{database}"

    def new_database(self) -> str:
        import psycopg

        name = f"t{os.getpid()}_{next(self._counter)}"
        with psycopg.connect(f"host=127.0.0.1 port={self.port} user=comanip dbname=postgres", autocommit=True) as conn:
            conn.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)

    def stop(self) -> None:
        subprocess.run(
            [*self.as_user, self.pg_ctl, "-D", str(self.data), "-m", "immediate", "stop"], capture_output=True
        )
        shutil.rmtree(self.root, ignore_errors=True)

    def __enter__(self) -> PostgresServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
