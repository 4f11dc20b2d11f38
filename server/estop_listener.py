"""The E-STOP's own listener: an HTTP server on threads of its own, in a process of its own
(server/estop_process.py runs it; nothing in the server process can slow it: not the event loop,
the database pool, a locked database, or the interpreter lock). Each connection has its own thread, reads at
most :data:`server.core.estop.MAX_BODY` bytes within :data:`READ_TIMEOUT_S`, then, in this order:
checks the caller (:class:`server.core.estop.EstopGate`: the lab's networks, or an operator's
Bearer token; from a browser page, only this server's console), tells the control process to
stop (and waits until it is told), counts the press against the per-caller and total rates, and
latches it in the journal (fsync'd), the server auditing it (:mod:`server.core.estop_journal`). ::

    POST /estop   (or /api/control/estop)   any body: JSON {"reason": ...}, text, a form, nothing
    GET  /health

The console's E-STOP button presses here first (its address is in ``GET /api/control``,
``estop_url``) and falls back to the application's own route. ``estop_port`` fixes the port (a
foot pedal or a script needs to know it); 0 picks a free one.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable, Mapping
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from server.core.estop import MAX_BODY, EstopGate, origin_allowed, reason_of

log = logging.getLogger(__name__)

READ_TIMEOUT_S = 2.0
PATHS = ("/estop", "/api/control/estop")


class EstopListener:
    """Serves E-STOP presses on ``host:port`` until :meth:`close`.

    Args:
        gate: who may press, from where, how often.
        send: tells the control process to stop: ``(why it could not or None, which way)``.
        record: latches and audits a press: ``record(actor, reason, error, via)`` -> the answer.
        signed_in: whether a request's headers carry an operator's token (no database).
        console_ports: the ports of this server's console (the pages whose presses count).
    """

    def __init__(
        self,
        host: str,
        port: int,
        *,
        gate: EstopGate,
        send: Callable[[str], tuple[str | None, str]],
        record: Callable[[str, str, str | None, str], dict[str, Any]],
        signed_in: Callable[[Mapping[str, str]], bool],
        console_ports: list[int],
    ) -> None:
        self.gate = gate
        self.send = send
        self.record = record
        self.signed_in = signed_in
        self.console_ports = console_ports
        self.presses = 0
        self.refused = 0
        self.health: dict[str, Any] = {}  # what GET /health adds (the listener process's scheduling)
        self.server = ThreadingHTTPServer((host, port), self._handler())
        self.server.daemon_threads = True
        self.host = host
        self.port = int(self.server.server_address[1])
        self.thread = threading.Thread(target=self.server.serve_forever, name="estop-listener", daemon=True)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/estop"

    def start(self) -> str:
        self.thread.start()
        return self.url

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()
        self.thread.join(timeout=2.0)

    def press(
        self, peer: str | None, headers: Mapping[str, str], body: bytes
    ) -> tuple[int, dict[str, Any], dict[str, str]]:
        """One press: ``(status, answer, extra headers)``; the answer says how long after the
        request was read the robot was told to stop (``stop_ms``: the control process's
        acknowledgement, or the server's when the stop went its way) and which way (``via``)."""
        t0 = time.perf_counter()
        origin = headers.get("origin")
        if not origin_allowed(origin, headers.get("host"), self.console_ports):
            self.refused += 1
            return (
                403,
                {
                    "detail": f"an E-STOP from the page {origin} is refused: only this server's console (or a script, "
                    "a button, a pedal) may press it"
                },
                {},
            )
        caller = self.gate.caller(peer, headers.get("x-forwarded-for"))
        if not self.gate.may_press(caller, signed_in=self.signed_in(headers)):
            self.refused += 1
            return (
                403,
                {
                    "detail": f"E-STOP without signing in is allowed from the lab's networks only (not {caller}): sign "
                    "in, or add it to estop_networks"
                },
                {},
            )
        reason = reason_of(body, headers.get("content-type"))
        error, via = self.send(reason)  # first: nothing else is done before the robot is told
        stop_ms = round(1000.0 * (time.perf_counter() - t0), 3)
        self.presses += 1
        if not self.gate.take(caller):
            body_ = {
                "detail": f"too many E-STOPs (from {caller}, or from all callers together); the robot was told to stop",
                "sent": error is None,
                "error": error,
                "via": via,
                "stop_ms": stop_ms,
            }
            return 429, body_, {"Retry-After": str(self.gate.retry_after_s(caller))}
        return 200, {**self.record(f"estop@{caller}", reason, error, via), "stop_ms": stop_ms}, {}

    def _handler(self) -> type[BaseHTTPRequestHandler]:
        listener = self

        class Handler(BaseHTTPRequestHandler):
            timeout = READ_TIMEOUT_S  # a slow or silent sender loses its own connection only

            def _headers(self) -> dict[str, str]:
                return {k.lower(): v for k, v in self.headers.items()}

            def _reply(self, code: int, body: dict[str, Any], extra: dict[str, str] | None = None) -> None:
                data = json.dumps(body, default=str).encode()
                self.send_response(code)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.send_header("Cache-Control", "no-store")
                origin = self.headers.get("Origin")
                if origin and origin_allowed(origin, self.headers.get("Host"), listener.console_ports):
                    self.send_header("Access-Control-Allow-Origin", origin)  # the console may read the answer
                    self.send_header("Vary", "Origin")
                for key, value in (extra or {}).items():
                    self.send_header(key, value)
                self.end_headers()
                self.wfile.write(data)

            def do_OPTIONS(self) -> None:  # the console's preflight
                origin = self.headers.get("Origin")
                if (
                    not origin_allowed(origin, self.headers.get("Host"), listener.console_ports)
                    or self.path.split("?")[0] not in PATHS
                ):
                    self._reply(403, {"detail": "not from this server's console"})
                    return
                self._reply(
                    204,
                    {},
                    {
                        "Access-Control-Allow-Methods": "POST",
                        "Access-Control-Allow-Headers": "Content-Type, Authorization",
                        "Access-Control-Max-Age": "600",
                    },
                )

            def do_GET(self) -> None:
                if self.path.split("?")[0] == "/health":
                    self._reply(
                        200,
                        {"status": "ok", "presses": listener.presses, "refused": listener.refused, **listener.health},
                    )
                else:
                    self._reply(404, {"detail": "E-STOP: POST /estop"})

            def do_POST(self) -> None:
                if self.path.split("?")[0] not in PATHS:
                    self._reply(404, {"detail": "E-STOP: POST /estop"})
                    return
                try:
                    length = min(max(int(self.headers.get("Content-Length") or 0), 0), MAX_BODY)
                except ValueError:
                    length = 0
                try:
                    body = self.rfile.read(length) if length else b""
                except OSError:
                    body = b""  # a body that does not arrive in time: the press stops all the same
                try:
                    code, answer, extra = listener.press(self.client_address[0], self._headers(), body)
                except Exception as exc:  # never a dropped connection without an answer
                    log.exception("E-STOP listener")
                    code, answer, extra = 500, {"detail": f"E-STOP failed: {exc}"}, {}
                self._reply(code, answer, extra)

            def log_message(self, format: str, *args: Any) -> None:
                return

        return Handler
