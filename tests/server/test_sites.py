"""Several sites on one database: a site is a named server (``COMANIP_SITE``); its
running-trial rule, its recovery and its E-STOP latch are its own."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
from pydantic import ValidationError

from server.client import ApiError
from server.core.config import Settings
from tests.server.conftest import Lab
from tests.server.test_api import enrolled_in_block_1


def _refused(call: Callable[[], object], text: str) -> None:
    """The call is answered 409 with ``text`` in its message."""
    with pytest.raises(ApiError) as err:
        call()
    assert err.value.status == 409
    assert text in str(err.value)


def test_two_sites_on_one_database_run_trials_at_the_same_time_and_restart_independently(
    tmp_path: Path, db_url: str
) -> None:
    a = Lab(tmp_path / "a", db_url, site="lab-a")
    b = Lab(tmp_path / "b", db_url, site="lab-b")
    try:
        pa, pb = enrolled_in_block_1(a), enrolled_in_block_1(b)
        ta = a.api.start_trial(pa["session_id"])
        tb = b.api.start_trial(pb["session_id"])  # was 409: the one-running-trial rule was database-wide
        assert (ta["state"], ta["site"]) == ("running", "lab-a")
        assert (tb["state"], tb["site"]) == ("running", "lab-b")
        # Each site still runs one trial at a time.
        second = enrolled_in_block_1(a)
        _refused(lambda: a.api.start_trial(second["session_id"]), ta["trial_key"])
        # A site does not stop the other's robot.
        _refused(lambda: b.api.stop_trial(ta["id"]), "runs at site 'lab-a'")

        # Site B restarts: only its own trial died with it (recovery aborted every running trial).
        b.close()
        b = Lab(tmp_path / "b", db_url, site="lab-b")
        assert b.api.trial(tb["id"])["state"] == "aborted"
        assert a.api.trial(ta["id"])["state"] == "running"
        assert b.api.trial(ta["id"])["state"] == "running"
        _refused(
            lambda: b.api.start_trial(pa["session_id"]), "running at site 'lab-a'"
        )  # nor runs a session whose trial runs elsewhere
        assert a.control is not None
        a.control.finish()
        assert a.api.trial(ta["id"])["state"] == "completed"  # stored as completed, not aborted by B's restart

        # An E-STOP latches the site where it was pressed, and a restart keeps it so.
        b.api.estop("participant let go at B")
        assert b.api.control()["estop"]["latched"] is True
        assert (a.api.control()["site"], a.api.control()["estop"]["latched"]) == ("lab-a", False)
        again = a.api.start_trial(second["session_id"])
        assert again["state"] == "running"
        a.control.finish()
        _refused(lambda: b.api.start_trial(pb["session_id"]), "E-STOP is latched")
        a.close()
        a = Lab(tmp_path / "a", db_url, site="lab-a")
        assert a.api.control()["estop"]["latched"] is False
        b.close()
        b = Lab(tmp_path / "b", db_url, site="lab-b")
        assert b.api.control()["estop"]["latched"] is True
    finally:
        a.close()
        b.close()


def test_a_site_name_is_checked() -> None:
    assert Settings(site="bay-2").site == "bay-2"
    for bad in ("", "Lab A", "a" * 33, "../x"):
        with pytest.raises(ValidationError) as err:
            Settings(site=bad)
        assert "site" in str(err.value)
