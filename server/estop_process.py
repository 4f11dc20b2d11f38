"""The E-STOP listener as a process of its own, with its own line to the control worker.

    comanip estop-listener --fd N     # started by the server with one end of a socket pair

Nothing in the server process can slow a press: not its event loop (live streams, downloads),
not its database pool, not its threads, not its interpreter lock. The listener process serves
``POST /estop`` (:class:`server.estop_listener.EstopListener`: the caller checked, the body read
within its timeout) and, for each press, in this order:

1. tells the control worker to stop over the worker's own E-STOP line (a Unix datagram socket
   pair the supervisor makes for each worker and hands to this process, :mod:`control.runtime.stopline`)
   and waits for the worker's acknowledgement (the robot told to stop), at most :data:`ACK_WAIT_S`;
   with no worker, or no acknowledgement in time, it asks the server to send the stop its own
   way (the supervisor's command line) and waits for that, at most :data:`RELAY_WAIT_S`;
2. latches the press in the journal (``DATA_DIR/estop.journal``, fsync'd: the latch survives a
   restart of either process);
3. tells the server (which latches in memory, refuses new trials and audits the press when the
   database can take it), and answers: ``stop_ms`` is the time from the request read to the
   acknowledgement, ``via`` says which way the stop went.

The server side (:class:`EstopProcess`) starts it, hands it each new worker's line, answers its
relays and learns of its presses. If the server goes, the listener exits (and the worker, which
loses its server, holds the robot and exits too). The press counts against the listener's own rates
(the route ``/api/control/estop`` of the application keeps its own).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from control.runtime import messages as m

log = logging.getLogger(__name__)

# Below the control process's SCHED_FIFO 40 (control/runtime/realtime.py), above everything else.
LISTENER_PRIORITY = 30
ACK_WAIT_S = 0.25  # the worker acts at its next tick (2 ms); a worker that does not answer in this is stalled
RELAY_WAIT_S = 2.0
READY_TIMEOUT_S = 20.0
MAX_PACKET = 256 * 1024
HANDLER_STACK_BYTES = 1024 * 1024


class EstopProcessError(RuntimeError):
    """The listener process could not be started."""


@dataclass(frozen=True)
class ListenerConfig:
    """What the listener process needs (sent over the socket pair at its start: the secret never
    appears on a command line or in the environment)."""

    host: str
    port: int
    networks: list[str]
    trusted_proxies: list[str]
    rate: str
    rate_total: str
    console_ports: list[int]
    journal: str
    site: str
    secret_hex: str

    def to_json(self) -> dict[str, Any]:
        return {"op": "config", **self.__dict__}


class Lines:
    """JSON lines over a Unix stream socket, with file descriptors passed alongside (SCM_RIGHTS:
    the descriptors travel in order, each with the line that names it)."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self._buffer = b""
        self._fds: list[int] = []
        self._send = threading.Lock()

    def send(self, message: dict[str, Any], fd: int | None = None) -> None:
        data = (json.dumps(message, separators=(",", ":"), default=str) + "\n").encode()
        with self._send:
            if fd is None:
                self.sock.sendall(data)
            else:
                socket.send_fds(self.sock, [data], [fd])

    def read(self) -> tuple[dict[str, Any], int | None] | None:
        """The next message and the descriptor it carries (if it says ``"fd": true``); None at the
        end of the stream."""
        while b"\n" not in self._buffer:
            data, fds, _flags, _addr = socket.recv_fds(self.sock, MAX_PACKET, 8)
            self._fds.extend(fds)
            if not data:
                return None
            self._buffer += data
        line, self._buffer = self._buffer.split(b"\n", 1)
        try:
            message = json.loads(line)
        except ValueError:
            return {"op": "unreadable"}, None
        fd = self._fds.pop(0) if isinstance(message, dict) and message.get("fd") and self._fds else None
        return (message if isinstance(message, dict) else {"op": "unreadable"}), fd

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()
        for fd in self._fds:
            with contextlib.suppress(OSError):
                os.close(fd)
        self._fds.clear()


# -- the server's side --------------------------------------------------------------------------
class EstopProcess:
    """Starts the listener process and talks to it.

    Args:
        config: the listener's settings.
        relay: sends a stop the server's way (the supervisor), returns why it could not, or None.
        pressed: the server learns of a press: ``pressed(entry, error, via, written)`` (the
            journal entry, written to disk or not; the server latches in memory and queues the
            audit row).
        python: the interpreter for the child.
    """

    def __init__(
        self,
        config: ListenerConfig,
        *,
        relay: Callable[[str], str | None],
        pressed: Callable[[dict[str, Any], str | None, str, bool], None],
        python: str = sys.executable,
    ) -> None:
        self.config = config
        self.relay = relay
        self.pressed = pressed
        self.python = python
        self.process: subprocess.Popen[bytes] | None = None
        self.lines: Lines | None = None
        self.url: str | None = None
        self.presses = 0
        self.scheduling: str | None = None  # what the OS gave the listener (e.g. "SCHED_FIFO 30")
        self._ready = threading.Event()
        self._line: socket.socket | None = None  # the newest worker's line
        self._line_lock = threading.Lock()
        self._reader: threading.Thread | None = None
        self._error: str | None = None

    def start(self) -> str:
        """Start the child and wait until it listens; returns its URL.

        Raises:
            EstopProcessError: it did not start or could not listen.
        """
        parent, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        self.process = subprocess.Popen(
            [self.python, "-m", "server.cli", "estop-listener", "--fd", str(child.fileno())],
            pass_fds=(child.fileno(),),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=None,
        )
        child.close()
        self.lines = Lines(parent)
        self.lines.send(self.config.to_json())
        self._reader = threading.Thread(target=self._read, name="estop-process-reader", daemon=True)
        self._reader.start()
        if not self._ready.wait(READY_TIMEOUT_S) or self.url is None:
            self.close()
            raise EstopProcessError(
                self._error or f"the E-STOP listener process did not start within {READY_TIMEOUT_S:.0f} s"
            )
        with self._line_lock:
            if self._line is not None:
                self._hand_over(self._line)
        return self.url

    def attach_worker(self, stop_line: socket.socket) -> None:
        """Hand the listener a new control worker's E-STOP line (the supervisor's end); the
        process keeps its own copy. A line given before the listener is ready is handed over
        once it is (the worker and the listener start side by side)."""
        with self._line_lock:
            self._line = stop_line
            if self.url is not None:
                self._hand_over(stop_line)

    def _hand_over(self, stop_line: socket.socket) -> None:
        if self.lines is None:
            return
        try:
            self.lines.send({"op": "worker", "fd": True}, fd=stop_line.fileno())
        except OSError as exc:
            log.error("the E-STOP listener could not be given the control worker's line: %s", exc)

    def _read(self) -> None:
        assert self.lines is not None
        lines = self.lines
        try:
            while True:
                got = lines.read()
                if got is None:
                    break
                message, fd = got
                if fd is not None:
                    os.close(fd)  # none is expected from the child
                op = message.get("op")
                if op == "ready":
                    self.url = str(message["url"])
                    self.scheduling = str(message.get("scheduling"))
                    self._ready.set()
                elif op == "failed":
                    self._error = str(message.get("error"))
                    self._ready.set()
                elif op == "relay":
                    threading.Thread(
                        target=self._relay,
                        args=(str(message.get("id")), str(message.get("reason"))),
                        name="estop-relay",
                        daemon=True,
                    ).start()
                elif op == "press":
                    self.presses += 1
                    try:
                        self.pressed(
                            message["entry"],
                            message.get("error"),
                            str(message.get("via")),
                            message.get("journal") == "written",
                        )
                    except Exception:  # the server's bookkeeping must not end the reader
                        log.exception("recording an E-STOP press")
        except OSError:
            pass
        finally:
            self._ready.set()

    def _relay(self, press_id: str, reason: str) -> None:
        error = self.relay(reason)
        if self.lines is not None:
            with contextlib.suppress(OSError):
                self.lines.send({"op": "relayed", "id": press_id, "error": error})

    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def close(self, timeout_s: float = 3.0) -> None:
        if self.lines is not None:
            with contextlib.suppress(OSError):
                self.lines.send({"op": "close"})
        if self.process is not None:
            from server.supervisor import wait_or_kill

            wait_or_kill(self.process, timeout_s)
        if self.lines is not None:
            self.lines.close()
        if self._reader is not None:
            self._reader.join(timeout=timeout_s)


# -- the listener process -------------------------------------------------------------------------
class WorkerLine:
    """The listener's end of one worker's E-STOP line: sends presses, collects acknowledgements."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self._acks: dict[str, threading.Event] = {}
        self._lock = threading.Lock()
        self.closed = False
        threading.Thread(target=self._read, name="estop-worker-acks", daemon=True).start()

    def _read(self) -> None:
        while True:
            try:
                data = self.sock.recv(4096)
            except OSError:
                break
            if not data:
                break
            try:
                event = m.decode_event(data)
            except m.ProtocolError:
                continue
            if isinstance(event, m.EStopAck):
                with self._lock:
                    waiter = self._acks.get(event.press_id)
                if waiter is not None:
                    waiter.set()
        self.closed = True

    def stop(self, press_id: str, reason: str, wait_s: float) -> bool:
        """Send the press; True once the worker acknowledged it within ``wait_s``."""
        waiter = threading.Event()
        with self._lock:
            self._acks[press_id] = waiter
        try:
            self.sock.send(m.encode(m.EStop(reason=reason, press_id=press_id)))
            return waiter.wait(wait_s)
        except OSError:
            return False
        finally:
            with self._lock:
                self._acks.pop(press_id, None)

    def close(self) -> None:
        self.closed = True
        with contextlib.suppress(OSError):
            self.sock.close()


class ListenerProcess:
    """What runs in the child: the HTTP listener, the worker's line, the journal."""

    def __init__(self, lines: Lines, config: dict[str, Any]) -> None:
        from server.core.estop import EstopGate
        from server.core.estop_journal import EstopJournal
        from server.core.security import Signer, bearer_token_valid
        from server.estop_listener import EstopListener

        self.lines = lines
        self.journal = EstopJournal(Path(config["journal"]), str(config["site"]))
        self.worker: WorkerLine | None = None
        self.scheduling: dict[str, Any] = {}
        self._relays: dict[str, tuple[threading.Event, list[str | None]]] = {}
        self._lock = threading.Lock()
        # The press each request's thread sent (``send_stop``), for its journal entry (``record``).
        self._press = threading.local()
        signer = Signer(bytes.fromhex(str(config["secret_hex"])))
        self.listener = EstopListener(
            str(config["host"]),
            int(config["port"]),
            gate=EstopGate(
                list(config["networks"]),
                list(config["trusted_proxies"]),
                str(config["rate"]),
                str(config["rate_total"]),
            ),
            send=self.send_stop,
            record=self.record,
            signed_in=lambda headers: bearer_token_valid(signer, headers),
            console_ports=[int(p) for p in config["console_ports"]],
        )

    def send_stop(self, reason: str) -> tuple[str | None, str]:
        """The robot told to stop: ``(error, via)``; the worker's own line first."""
        press_id = uuid.uuid4().hex
        self._press.id = press_id
        worker = self.worker
        if worker is not None and not worker.closed and worker.stop(press_id, reason, ACK_WAIT_S):
            return None, "control process"
        waiter = threading.Event()
        answer: list[str | None] = []
        with self._lock:
            self._relays[press_id] = (waiter, answer)
        try:
            self.lines.send({"op": "relay", "id": press_id, "reason": reason})
        except OSError:
            return "neither the control process nor the server could be reached", "none"
        try:
            if not waiter.wait(RELAY_WAIT_S):
                return (
                    f"neither the control process nor the server answered within {ACK_WAIT_S + RELAY_WAIT_S:.2f} s",
                    "none",
                )
        finally:
            with self._lock:
                self._relays.pop(press_id, None)
        why = (
            "no control process line"
            if worker is None or worker.closed
            else f"the control process did not answer within {ACK_WAIT_S:.2f} s"
        )
        return (answer[0] if answer else None), f"server ({why})"

    def record(self, actor: str, reason: str, error: str | None, via: str) -> dict[str, Any]:
        """Latch on disk, tell the server, answer. The entry names the press the worker got on its
        line (``press_id``): the server releases it there when an operator resets the latch."""
        press_id = getattr(self._press, "id", None)
        try:
            entry = self.journal.append("estop", actor, reason, error=error, press_id=press_id)
            journal = "written"
        except OSError as exc:
            entry = {
                "id": uuid.uuid4().hex,
                "action": "estop",
                "at": None,
                "by": actor,
                "reason": reason,
                "site": self.journal.site,
                "error": error,
                "press_id": press_id,
            }
            journal = f"not written: {exc.strerror or exc}"
        told = True
        try:
            self.lines.send({"op": "press", "entry": entry, "error": error, "via": via, "journal": journal})
        except OSError:
            told = False
        latch = {"latched": True, "at": entry.get("at"), "by": actor, "reason": reason}
        return {
            "sent": error is None,
            "error": error,
            "via": via,
            "estop": latch,
            "journal": journal,
            "audit": "queued" if told else "from the journal at the server's next start",
        }

    def serve(self) -> int:
        from control.runtime.realtime import RealtimeConfig, request

        # Where the OS permits it, the listener runs before every ordinary process of the machine
        # (the server, its database, a browser): SCHED_FIFO below the control loop's own priority
        # (a flood of presses must not starve the loop that holds the arms), else the lowest nice
        # value it may have. Its memory is not locked: locking it all at start is a burst of page
        # faults at real-time priority that starves every ordinary process for a moment.
        self.scheduling = request(RealtimeConfig(scheduler="fifo", priority=LISTENER_PRIORITY, lock_memory=False))
        threading.stack_size(HANDLER_STACK_BYTES)  # each connection's thread (the handler's calls are shallow)
        self.listener.health = {"scheduling": self.scheduling["scheduler"]}
        url = self.listener.start()
        self.lines.send({"op": "ready", "url": url, "pid": os.getpid(), "scheduling": self.scheduling["scheduler"]})
        try:
            while True:
                got = self.lines.read()
                if got is None:
                    break  # the server is gone
                message, fd = got
                op = message.get("op")
                if op == "worker" and fd is not None:
                    old, self.worker = self.worker, WorkerLine(socket.socket(fileno=fd))
                    if old is not None:
                        old.close()
                elif fd is not None:
                    os.close(fd)
                if op == "relayed":
                    with self._lock:
                        pending = self._relays.get(str(message.get("id")))
                    if pending is not None:
                        pending[1].append(message.get("error"))
                        pending[0].set()
                elif op == "close":
                    break
        except OSError:
            pass
        finally:
            self.listener.close()
            if self.worker is not None:
                self.worker.close()
        return 0


def main(fd: int) -> int:
    """The child's entry point (``comanip estop-listener --fd N``)."""
    with contextlib.suppress(ValueError):  # the server's Ctrl-C is the server's: this one ends with its socket
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    lines = Lines(socket.socket(fileno=fd))
    got = lines.read()
    if got is None or got[0].get("op") != "config":
        return 2
    try:
        process = ListenerProcess(lines, got[0])
    except (OSError, ValueError, KeyError) as exc:
        with contextlib.suppress(OSError):
            lines.send({"op": "failed", "error": f"the E-STOP listener cannot listen: {exc}"})
        return 2
    return process.serve()
