"""One server per site on a shared database: two servers with the same site
name (both default to ``main``, different data directories) ran side by side, and the second's
start-up marked the first's live trial aborted, then started its own trial."""

from __future__ import annotations

import socket
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from control.errors import ComanipError
from server.core import sitelease
from server.models import SiteLease, TrialAttempt
from tests.server.conftest import Lab
from tests.server.test_api import enrolled_in_competency


def test_a_second_server_of_the_same_site_refuses_to_start_and_touches_nothing(
    tmp_path: Path, db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    first = Lab(tmp_path / "a", db_url)
    try:
        p = enrolled_in_competency(first)
        running = first.api.start_trial(p["session_id"], task="translation", direction="left")
        monkeypatch.setattr(sitelease, "PROCESS_HOLDER", "another-process")  # as a second process is
        monkeypatch.setattr(sitelease, "_HELD", {})
        # (How long ago the lease was renewed depends on the machine's speed.)
        with pytest.raises(
            ComanipError,
            match=r"site 'main' is run by another server \(pid \d+ on .*, data directory .*a/data; its lease renewed "
            r"\d+ s ago\)",
        ):
            Lab(tmp_path / "b", db_url)
        with first.app.state.database.session() as db:
            attempt = db.get(TrialAttempt, running["id"])
            assert attempt is not None
            assert attempt.state == "running"  # was: marked aborted by the second server's start-up
        other_site = Lab(tmp_path / "c", db_url, site="lab-2")  # another site on the same database is fine
        other_site.close()
    finally:
        first.close()


def test_a_lease_left_by_a_dead_or_long_silent_server_is_taken_over(
    tmp_path: Path, db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    first = Lab(tmp_path / "a", db_url)
    database = first.app.state.database
    first.close()  # gave its lease back
    for host, pid, age_s in (
        (socket.gethostname(), 2**22 + 12345, 1.0),
        ("another-machine", 1, sitelease.LEASE_S + 5.0),
    ):
        with database.session() as db:
            db.merge(
                SiteLease(
                    site="main",
                    holder="a-dead-server",
                    host=host,
                    pid=pid,
                    data_dir="/elsewhere",
                    renewed_at=datetime.now(UTC) - timedelta(seconds=age_s),
                )
            )
        lab = Lab(tmp_path / "b", db_url)  # this machine's pid gone, or silent for longer than a lease
        try:
            with lab.app.state.database.session() as db:
                row = db.get(SiteLease, "main")
                assert row is not None
                assert row.holder == sitelease.PROCESS_HOLDER
        finally:
            lab.close()
