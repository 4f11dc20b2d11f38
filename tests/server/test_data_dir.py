"""The data directory: the SQLite database (password hashes, demographics, consent)
was 0644 in a 0755 directory; the generated admin password also went to the server's log; a
second ``comanip serve`` on the same directory marked the first one's running trial aborted."""

from __future__ import annotations

import logging
import re
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.core.config import Settings
from tests.server.conftest import Lab


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_the_data_directory_and_the_database_are_private(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    data = tmp_path / "data"
    settings = Settings(data_dir=data, secret_key="k", control="none")  # no admin password given: one is generated
    with caplog.at_level(logging.DEBUG), TestClient(create_app(settings)):
        assert mode(data) == 0o700
        assert mode(data / "comanip.sqlite3") == 0o600
        password = (data / "admin_password").read_text().strip()
        assert mode(data / "admin_password") == 0o600
    assert password
    assert all(password not in record.getMessage() for record in caplog.records)
    assert any("admin_password" in record.getMessage() for record in caplog.records)  # it says where


def test_a_second_server_on_the_same_data_directory_refuses_before_touching_anything(lab: Lab, tmp_path: Path) -> None:
    """A second process (``comanip serve`` on the same COMANIP_DATA_DIR) is refused at startup."""
    assert lab.control is not None
    from tests.server.test_api import enrolled_in_block_1

    p = enrolled_in_block_1(lab)
    running = lab.api.start_trial(p["session_id"])
    script = (
        "import sys\n"
        "from fastapi.testclient import TestClient\n"
        "from server.app import create_app\n"
        "from server.core.config import Settings\n"
        f"settings = Settings(data_dir={str(lab.settings.data_dir)!r}, "
        f"database_url={lab.settings.resolved_database_url!r}, secret_key='k', control='none')\n"
        "try:\n"
        "    with TestClient(create_app(settings)):\n"
        "        pass\n"
        "except Exception as exc:\n"
        "    print(exc)\n"
        "    sys.exit(2)\n"
    )
    second = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert second.returncode == 2, second.stdout + second.stderr
    assert re.search(r"another comanip server \(pid \d+\) is using the data directory", second.stdout), second.stdout
    assert lab.api.request("GET", f"/api/trials/{running['id']}")["state"] == "running"  # not "recovered"


def test_serve_refuses_in_one_line_while_another_server_holds_the_directory(lab: Lab) -> None:
    import os

    env = {**os.environ, "COMANIP_DATA_DIR": str(lab.settings.data_dir), "COMANIP_CONTROL": "none"}
    serve = subprocess.run(
        [sys.executable, "-m", "server.cli", "serve", "--port", "0"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert serve.returncode == 2, serve.stderr[-2000:]
    assert "another comanip server" in serve.stderr
    assert "Traceback" not in serve.stderr
