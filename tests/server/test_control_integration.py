"""The server drives the real control process (Order 3's supervisor and worker, the sim lab)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from control.runtime.recorder import load_trial, sha256_of
from server.app import create_app
from server.client import ComanipClient
from server.core.config import Settings
from tests.server.conftest import ADMIN_PASSWORD
from tests.server.test_api import DEMOGRAPHICS


@pytest.mark.slow
def test_a_trial_started_through_the_api_runs_in_the_control_process_and_is_recorded(tmp_path: Path):
    settings = Settings(data_dir=tmp_path / "data", admin_password=ADMIN_PASSWORD, secret_key="s", control="sim", viser=False, realtime=False)
    with TestClient(create_app(settings)) as http:
        api = ComanipClient.for_app(http)
        api.login("admin", ADMIN_PASSWORD)
        deadline = time.monotonic() + 120
        while not api.control()["running"] or api.control()["state"] != "configured":
            assert time.monotonic() < deadline, api.control()
            time.sleep(0.2)
        p = api.enrol("hri")
        api.consent(p["id"], "v1")
        api.demographics(p["id"], **DEMOGRAPHICS)
        sid = p["session_id"]
        api.advance(sid, "competency_2")
        api.advance(sid, "block_1")
        started = api.start_trial(sid)
        assert started["state"] == "running"
        assert started["trial_file"]
        ended = api.wait_trial(started["id"], timeout_s=180)
        assert ended["state"] in ("completed", "aborted"), ended
        path, metrics = ended["trial_file"], ended["metrics"]
        assert path is not None
        assert metrics is not None
        assert ended["checksum"] == sha256_of(path)
        data = load_trial(Path(path))
        assert data.counts()["mocap"] > 100
        assert metrics["samples"]["mocap"] == data.counts()["mocap"]
        # the paper's metrics, computed from the recorded file when the trial ended
        from server.analysis.metrics import trial_metrics
        from server.analysis.series import from_trial_file

        expected = trial_metrics(from_trial_file(path))
        for name in ("completion_time_s", "mje", "mtm", "avg_lateral_velocity"):
            if expected[name] is None or (name == "completion_time_s" and ended["state"] != "completed"):
                assert name in metrics["not_computable"]
            else:
                assert metrics[name] == pytest.approx(expected[name])
        assert ended["spec"]["controller"] == api.session(sid)["trials"][0]["controller"]
        # the e-stop reaches the control process whatever state it is in
        assert api.estop("test")["sent"] is True
