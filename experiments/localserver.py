"""`comanip serve` in a subprocess on a free loopback port, for the browser tests and the
console benchmark: its own data directory, its own control process, restartable in place."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx

from server.client import ApiError, ComanipClient

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class LocalServer:
    """A server for one run. ``studies`` maps extra study keys to their TOML text."""

    def __init__(
        self,
        root: Path,
        *,
        password: str,
        realtime: bool,
        viser: bool,
        studies: dict[str, str] | None = None,
        database_url: str | None = None,
        site: str | None = None,
    ) -> None:
        # The server runs with its working directory at the repository: a relative root (a
        # relative --out) would name another folder there.
        self.root = root = Path(root).resolve()
        self.password = password
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        (root / "studies").mkdir(parents=True, exist_ok=True)
        for key, text in (studies or {}).items():
            (root / "studies" / f"{key}.toml").write_text(text)
        self.env = {
            **os.environ,
            "COMANIP_DATA_DIR": str(root / "data"),
            "COMANIP_STUDIES_DIR": str(root / "studies"),
            "COMANIP_ADMIN_PASSWORD": password,
            "COMANIP_REALTIME": "true" if realtime else "false",
            "COMANIP_VISER": "true" if viser else "false",
            "COMANIP_CONTROL": "sim",
        }
        if database_url is not None:
            self.env["COMANIP_DATABASE_URL"] = database_url
        if site is not None:
            self.env["COMANIP_SITE"] = site
        self.process: subprocess.Popen[bytes] | None = None
        self.log = root / "server.log"

    def start(self, timeout_s: float = 90.0) -> None:
        command = [sys.executable, "-m", "server.cli", "serve", "--host", "127.0.0.1", "--port", str(self.port)]
        with self.log.open("ab") as log:
            self.process = subprocess.Popen(command, env=self.env, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"the server exited: {self.log.read_text()[-3000:]}")
            status = self.control_status()
            if status and status.get("state") in ("configured", "idle"):
                return
            time.sleep(0.3)
        raise RuntimeError(f"the server did not start its control process: {self.log.read_text()[-3000:]}")

    def api(self, method: str, path: str, body: Any = None, token: str | None = None) -> Any:
        with ComanipClient(self.url, token=token, timeout_s=10.0) as client:
            return client.request(method, path, json=body)

    def token(self) -> str:
        return str(self.api("POST", "/api/auth/login", {"username": "admin", "password": self.password})["token"])

    def control_status(self) -> dict[str, Any] | None:
        """``GET /api/control``, or ``None`` while the server is not answering yet."""
        try:
            return dict(self.api("GET", "/api/control", token=self.token()))
        except (httpx.HTTPError, ApiError):
            return None

    def session_in_competency(self, study: str) -> dict[str, Any]:
        """Enrol a participant and record consent and demographics: the session is in competency_1."""
        token = self.token()
        p = self.api("POST", f"/api/studies/{study}/participants", token=token)
        self.api("POST", f"/api/participants/{p['id']}/consent", {"version": "2024-01"}, token=token)
        demographics = {
            "age": 30,
            "gender": "male",
            "handedness": "right",
            "field_of_study": "physics",
            "robot_familiarity": 3,
        }
        self.api("POST", f"/api/participants/{p['id']}/demographics", demographics, token=token)
        return dict(p)

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.process = None

    def restart(self) -> None:
        self.stop()
        self.start()

    def __enter__(self) -> LocalServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
