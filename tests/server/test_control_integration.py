"""The server drives the real control process (its supervisor and worker, the sim lab)."""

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
    settings = Settings(
        data_dir=tmp_path / "data",
        admin_password=ADMIN_PASSWORD,
        secret_key="s",
        control="sim",
        viser=False,
        realtime=False,
    )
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


def test_the_estop_listener_stops_the_control_worker_while_the_server_process_is_frozen(tmp_path: Path) -> None:
    """The E-STOP listener is a process of its own with its own line to the control worker
    (server/estop_process.py, control/runtime/stopline.py): with the server process stopped dead
    (SIGSTOP: no event loop, no thread, no interpreter lock of its runs) a press is still
    answered, the worker having acknowledged it; the server latches and audits it once it runs
    again."""
    import os
    import signal

    import httpx

    from experiments.localserver import LocalServer

    with LocalServer(tmp_path, password=ADMIN_PASSWORD, realtime=False, viser=False) as server:
        token = server.token()
        deadline = time.monotonic() + 120
        while (server.control_status() or {}).get("state") != "configured":
            assert time.monotonic() < deadline
            time.sleep(0.2)
        url = server.api("GET", "/api/control", token=token)["estop_url"]
        assert server.process is not None
        os.kill(server.process.pid, signal.SIGSTOP)
        try:
            answer = httpx.post(url, json={"reason": "server frozen"}, timeout=30.0).json()
            with pytest.raises(httpx.TimeoutException):  # the server itself does not answer meanwhile
                httpx.get(server.url + "/api/health", timeout=0.5)
        finally:
            os.kill(server.process.pid, signal.SIGCONT)
        assert answer["sent"] is True, answer
        assert answer["via"] == "control process"
        assert answer["journal"] == "written"
        deadline = time.monotonic() + 30
        while not server.api("GET", "/api/control", token=token)["estop"]["latched"]:
            assert time.monotonic() < deadline
            time.sleep(0.1)
        rows = [
            e for e in server.api("GET", "/api/audit?entity=control", token=token) if e["action"] == "control.estop"
        ]
        deadline = time.monotonic() + 30
        while not rows:
            assert time.monotonic() < deadline
            time.sleep(0.2)
            rows = [
                e for e in server.api("GET", "/api/audit?entity=control", token=token) if e["action"] == "control.estop"
            ]
        assert rows[-1]["after"]["via"] == "control process"
        assert rows[-1]["after"]["reason"] == "server frozen"
        # The worker holds the press (it would refuse a start that was on its way) until the
        # operator's reset releases it there.
        deadline = time.monotonic() + 30
        while server.api("GET", "/api/control", token=token).get("estop_held") != 1:
            assert time.monotonic() < deadline
            time.sleep(0.1)
        server.api("POST", "/api/control/estop/reset", {"reason": "robot checked"}, token=token)
        while server.api("GET", "/api/control", token=token).get("estop_held") != 0:
            assert time.monotonic() < deadline
            time.sleep(0.1)
