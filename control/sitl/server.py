"""``comanip sitl``: the SITL lab, its control port (status, faults, the leader's tablet), and the
``hardware.toml`` that points the hardware backend at it.

Control port (HTTP/JSON on loopback; its address is in ``DIR/sitl.json``)::

    GET    /status            the lab, Baxter's arm modes and largest commanded torques, devices, faults
    POST   /fault             {"fault": "NAME[:ARG]", "after_s": 0, "after_go": false}   inject now, or after_s
                              after the next trial starts (see control/sitl/lab.py)
    POST   /clear             every fault off, the fault log, arm statistics and last leader emptied
    PUT    /task              the tablet shows a task: {"trial_id", "task", "direction", "seed", ...}
    POST   /task/go           the trial starts: the leader lifts and performs it
    GET    /task              {"trial_id", "ready", "running", "done", ...}
    DELETE /task              the trial is over: the board goes back on its rest
    POST   /push              an operator's push (board frame):
                              {"force_n": [fx, fy, fz], "seconds": S, "at": "handles"|"middle"}
"""

from __future__ import annotations

import json
import os
import signal
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

from control.errors import ComanipError, ConfigError
from control.sitl.devices import LOOPBACK
from control.sitl.lab import SitlLab, parse_fault


def make_handler(lab: SitlLab) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        def _reply(self, code: int, body: Any) -> None:
            data = json.dumps(body).encode()
            self.send_response(code)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def _body(self) -> dict[str, Any]:
            length = int(self.headers.get("Content-Length") or 0)
            if length > 65536:
                raise ConfigError("request body too large")
            raw = self.rfile.read(length) if length else b"{}"
            try:
                out = json.loads(raw or b"{}")
            except ValueError:
                raise ConfigError("the body is not JSON") from None
            if not isinstance(out, dict):
                raise ConfigError("the body must be a JSON object")
            return out

        def _route(self, method: str) -> None:
            try:
                path = self.path.split("?", 1)[0]
                if method == "GET" and path == "/status":
                    return self._reply(200, lab.status())
                if method == "GET" and path == "/task":
                    return self._reply(200, lab.tablet_state())
                if method == "PUT" and path == "/task":
                    return self._reply(200, lab.show_task(self._body()))
                if method == "POST" and path == "/task/go":
                    return self._reply(200, lab.go())
                if method == "DELETE" and path == "/task":
                    return self._reply(200, lab.clear_task())
                if method == "POST" and path == "/push":
                    return self._reply(200, lab.push_board(self._body()))
                if method == "POST" and path == "/fault":
                    body = self._body()
                    name, arg, at = parse_fault(str(body.get("fault", "")))
                    after = body.get("after_s", at)
                    lab.inject(
                        name,
                        arg,
                        float(after) if after is not None else None,
                        after_go=bool(body.get("after_go", False)),
                    )
                    return self._reply(200, {"injected": name, "arg": arg})
                if method == "POST" and path == "/clear":
                    lab.clear()
                    return self._reply(200, {"cleared": True})
                return self._reply(404, {"error": f"no {method} {path}"})
            except ComanipError as exc:
                return self._reply(400, {"error": str(exc)})

        def do_GET(self) -> None:
            self._route("GET")

        def do_PUT(self) -> None:
            self._route("PUT")

        def do_POST(self) -> None:
            self._route("POST")

        def do_DELETE(self) -> None:
            self._route("DELETE")

        def log_message(self, *args: Any) -> None:
            return None

    return Handler


class SitlServer:
    """The lab, its control port and its files; ``start()`` then ``stop()``, or ``serve()``."""

    def __init__(
        self, out_dir: str | Path, *, faults: list[str] | None = None, control_port: int = 0, **lab_options: Any
    ) -> None:
        self.out_dir = Path(out_dir)
        parsed = [parse_fault(f) for f in faults or []]
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"--out {out_dir}: {exc.strerror}") from None
        self.lab = SitlLab(**lab_options)
        for name, arg, at in parsed:
            self.lab.inject(name, arg, at, after_go=at is not None)
        self.http = ThreadingHTTPServer((LOOPBACK, control_port), make_handler(self.lab))
        self.control_url = f"http://{LOOPBACK}:{self.http.server_address[1]}"
        self._thread: threading.Thread | None = None

    def hardware_toml(self) -> str:
        return self.lab.hardware_toml() + f'\n[hardware.tablet]\nurl = "{self.control_url}"\n'

    def start(self) -> dict[str, Any]:
        self.lab.start()
        self._thread = threading.Thread(target=self.http.serve_forever, name="sitl-control", daemon=True)
        self._thread.start()
        config = self.out_dir / "hardware.toml"
        config.write_text(self.hardware_toml())
        info = {
            "hardware_config": str(config.resolve()),
            "control_url": self.control_url,
            "pid": os.getpid(),
            "mocap": self.lab.mocap.stats(),
        }
        (self.out_dir / "sitl.json").write_text(json.dumps(info, indent=2) + "\n")
        return info

    def stop(self) -> None:
        self.http.shutdown()
        self.http.server_close()
        self.lab.stop()

    def serve(self) -> None:
        """Until SIGINT or SIGTERM."""
        stop = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
        try:
            stop.wait()
        finally:
            self.stop()
