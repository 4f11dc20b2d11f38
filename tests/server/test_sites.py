"""Several sites on one database (issue 15): a site is a named server (``COMANIP_SITE``); its
running-trial rule, its recovery and its E-STOP latch are its own."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from server.client import ApiError
from server.core.config import Settings
from tests.server.conftest import Lab
from tests.server.test_api import enrolled_in_block_1


def test_two_sites_on_one_database_run_trials_at_the_same_time_and_restart_independently(tmp_path: Path, db_url: str) -> None:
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
        with pytest.raises(ApiError) as busy:
            a.api.start_trial(second["session_id"])
        assert busy.value.status == 409
        assert ta["trial_key"] in str(busy.value)
        # A site does not stop the other's robot.
        with pytest.raises(ApiError) as theirs:
            b.api.stop_trial(ta["id"])
        assert theirs.value.status == 409
        assert "runs at site 'lab-a'" in str(theirs.value)

        # Site B restarts: only its own trial died with it (recovery aborted every running trial).
        b.close()
        b = Lab(tmp_path / "b", db_url, site="lab-b")
        assert b.api.trial(tb["id"])["state"] == "aborted"
        assert a.api.trial(ta["id"])["state"] == "running"
        assert b.api.trial(ta["id"])["state"] == "running"
        with pytest.raises(ApiError) as twice:  # nor runs a session whose trial runs elsewhere
            b.api.start_trial(pa["session_id"])
        assert twice.value.status == 409
        assert "running at site 'lab-a'" in str(twice.value)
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
        with pytest.raises(ApiError) as latched:
            b.api.start_trial(pb["session_id"])
        assert latched.value.status == 409
        assert "E-STOP is latched" in str(latched.value)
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
