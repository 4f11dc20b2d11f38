"""The supervisor: starts the control worker, watches it, restarts it after a crash.

The server talks to the control process only through :mod:`control.runtime.messages` over a
socket pair; it never imports pybullet or torch. A crash during a trial (the process dies, or its
heartbeat stops) is reported as that trial ending ``aborted`` with the reason, the partial data
file is given its checksum, and a fresh worker is started and configured as before.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from control.runtime import messages as m
from control.runtime.recorder import load_trial, write_checksum

log = logging.getLogger(__name__)


class SupervisorError(RuntimeError):
    pass


class Supervisor:
    """One control worker process, supervised.

    Args:
        on_event: called (from one dispatcher thread, in order) with every event the worker
            sends, plus the synthetic ``trial_ended`` of a crash.
        heartbeat_timeout_s: no message for this long while alive (not even the worker's heartbeat,
            sent from a thread of its own) counts as a hang.
        progress_timeout_s: heartbeats whose loop has not moved on for this long count as a hung
            loop; a loop that moves on, however slowly (a starved machine), is never killed.
        restart: start a new worker after a crash.
    """

    def __init__(
        self,
        *,
        on_event: Callable[[Any], None] | None = None,
        heartbeat_timeout_s: float = 5.0,
        progress_timeout_s: float = 60.0,
        restart: bool = True,
        python: str = sys.executable,
        event_queue_size: int = 10_000,
        on_stop_line: Callable[[socket.socket], None] | None = None,
    ) -> None:
        self.on_event = on_event
        # Each worker gets an E-STOP line of its own (control/runtime/stopline.py): the other end
        # goes to ``on_stop_line`` (the E-STOP listener process) at each start.
        self.on_stop_line = on_stop_line
        self.stop_line: socket.socket | None = None
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.progress_timeout_s = progress_timeout_s
        self.clock: Callable[[], float] = time.monotonic  # the watchdog's (a test gives its own)
        # The loop's progress as the heartbeats report it, and when it last moved on.
        self.loop_iterations: int | None = None
        self.last_progress = 0.0
        self.restart = restart
        self.python = python
        # Bounded: a long-running server that never waits on events must not grow without end.
        self.events: queue.Queue[Any] = queue.Queue(maxsize=event_queue_size)
        self.process: subprocess.Popen[bytes] | None = None
        self.sock: socket.socket | None = None
        self.last_seen = 0.0
        self.last_state: m.State | None = None
        self.last_telemetry: m.Telemetry | None = None
        self.current_trial: m.TrialStarted | None = None
        self.configuration: m.Configure | None = None
        self.crashes: list[str] = []
        self._lock = threading.Lock()
        self._stopping = False
        self._restart_pending = False
        self._ready = threading.Event()
        self._watchdog: threading.Thread | None = None
        self._dispatch: queue.Queue[Any] = queue.Queue()
        if on_event is not None:
            threading.Thread(target=self._dispatcher, name="supervisor-dispatch", daemon=True).start()

    # -- process management -------------------------------------------------------------------
    def start(self, timeout_s: float = 60.0) -> None:
        parent, child = socket.socketpair()
        stop_ours, stop_theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock = parent
        self._ready.clear()
        self.process = subprocess.Popen(
            [
                self.python,
                "-m",
                "control.runtime.worker",
                "--fd",
                str(child.fileno()),
                "--stop-fd",
                str(stop_theirs.fileno()),
            ],
            pass_fds=(child.fileno(), stop_theirs.fileno()),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=None,
        )
        child.close()
        stop_theirs.close()
        old_line, self.stop_line = self.stop_line, stop_ours
        if old_line is not None:
            old_line.close()
        if self.on_stop_line is not None:
            try:
                self.on_stop_line(stop_ours)
            except Exception:  # the worker runs all the same; the server's own path still stops it
                log.exception("handing the control worker's E-STOP line to the listener")
        self.last_seen = self.last_progress = self.clock()
        self.loop_iterations = None
        threading.Thread(target=self._read, args=(parent, self.process), name="supervisor-reader", daemon=True).start()
        if self._watchdog is None:
            self._watchdog = threading.Thread(target=self._watch, name="supervisor-watchdog", daemon=True)
            self._watchdog.start()
        if not self._ready.wait(timeout_s):
            raise SupervisorError(f"control worker did not report ready within {timeout_s} s")
        if self.configuration is not None:
            self.send(self.configuration)

    def _read(self, sock: socket.socket, process: subprocess.Popen[bytes]) -> None:
        """Read the worker's events; never blocked by what is done with them (the dispatcher
        runs ``on_event``), so a slow database at a trial's end cannot stale the heartbeat."""
        with contextlib.suppress(OSError), sock.makefile("rb") as stream:
            for line in m.read_lines(stream):
                try:
                    event = line if isinstance(line, m.ProtocolError) else m.decode_event(line)
                except m.ProtocolError as exc:
                    event = exc
                except Exception as exc:  # nothing a line holds may end the reader
                    event = m.ProtocolError(f"{type(exc).__name__}: {exc}")
                if isinstance(event, m.ProtocolError):
                    event = m.Error(message=f"bad event from worker: {event}")
                self.last_seen = self.clock()
                self._on(event)
        if process.poll() is None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                process.wait(timeout=2.0)

    def _on(self, event: Any) -> None:
        if isinstance(event, m.Heartbeat):
            if event.loop_iterations != self.loop_iterations:
                self.loop_iterations, self.last_progress = event.loop_iterations, self.clock()
            return  # the watchdog's, nobody else's
        if isinstance(event, m.State):
            self.last_state = event
            self._ready.set()
        elif isinstance(event, m.TrialStarted):
            self.current_trial = event
        elif isinstance(event, m.TrialEnded):
            self.current_trial = None
        elif isinstance(event, m.Telemetry):
            self.last_telemetry = event
        while True:
            try:
                self.events.put_nowait(event)
                break
            except queue.Full:
                with contextlib.suppress(queue.Empty):
                    self.events.get_nowait()
        if self.on_event is not None:
            self._dispatch.put(event)

    def _dispatcher(self) -> None:
        """Hand every event to ``on_event`` in order; a failing callback is logged, never fatal."""
        while True:
            event = self._dispatch.get()
            if event is None:
                return
            try:
                assert self.on_event is not None
                self.on_event(event)
            except Exception:
                log.exception("handling the control worker's %s failed", getattr(event, "type", type(event).__name__))

    def _watch(self) -> None:
        while not self._stopping:
            time.sleep(0.1)
            proc = self.process
            if self._stopping:
                continue
            if proc is None:
                if self._restart_pending:
                    self._restart()
                continue
            code = proc.poll()
            hung = self.hung(self.clock()) if code is None else None
            if code is None and hung is None:
                continue
            if hung is not None:
                proc.kill()
                proc.wait()
                reason = f"{hung} and was killed"
            else:
                reason = f"control process exited unexpectedly (exit code {code})"
            try:
                self._crashed(reason)
            except Exception:  # the watchdog must outlive whatever a crash brings (a full disk)
                log.exception("recovering from the control process's crash failed; the watchdog tries again")

    def hung(self, now: float) -> str | None:
        """Why a running worker counts as hung at ``now``, or None: nothing at all came from it
        (not even its heartbeat) for ``heartbeat_timeout_s``, or its heartbeats say its loop has
        not moved on for ``progress_timeout_s`` (only a worker that beats is judged so). A loop
        that moves on, however slowly, is not hung: a starved machine is not a reason to kill it."""
        if now - self.last_seen > self.heartbeat_timeout_s:
            return f"control process stopped answering for {self.heartbeat_timeout_s:.0f} s"
        if self.loop_iterations is not None and now - self.last_progress > self.progress_timeout_s:
            return (
                f"control process's loop made no progress for {self.progress_timeout_s:.0f} s (its heartbeat "
                "still came)"
            )
        return None

    def _crashed(self, reason: str) -> None:
        with self._lock:
            self.crashes.append(reason)
            trial = self.current_trial
            self.current_trial = None
            if trial is not None:
                self._on(self._aborted(trial, reason))
            self.process = None
            self._restart_pending = self.restart and not self._stopping
        if self._restart_pending:
            self._restart()

    def _restart(self) -> None:
        """A fresh worker, configured as before; a start that fails is tried again each second."""
        try:
            self.start()
        except Exception:
            log.exception("the control process did not start again; retrying in 1 s")
            time.sleep(1.0)
            return
        self._restart_pending = False

    @staticmethod
    def _aborted(trial: m.TrialStarted, reason: str) -> m.TrialEnded:
        path = Path(trial.path)
        checksum = None
        samples: dict[str, int] = {}
        if path.exists():
            with contextlib.suppress(OSError):  # a full disk: the trial still ends, without its checksum
                checksum = write_checksum(path)
            with contextlib.suppress(Exception):
                samples = load_trial(path).counts()
        return m.TrialEnded(
            trial_id=trial.trial_id,
            outcome="aborted",
            reason=reason,
            path=str(path),
            checksum=checksum,
            samples=samples,
        )

    # -- commands ---------------------------------------------------------------------------------
    def send(self, message: Any) -> None:
        if isinstance(message, m.Configure):
            self.configuration = message
        sock = self.sock
        if sock is None:
            raise SupervisorError("the control worker is not running")
        try:
            sock.sendall(m.encode(message))
        except OSError as exc:
            raise SupervisorError(f"cannot reach the control worker: {exc}") from exc

    def send_raw(self, data: bytes) -> None:
        """Send bytes as they are (tests of the worker's input checks)."""
        assert self.sock is not None
        self.sock.sendall(data)

    def wait_for(self, predicate: Callable[[Any], bool], timeout_s: float) -> Any:
        """The first queued event that satisfies ``predicate`` (others are dropped)."""
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"no matching event within {timeout_s} s")
            try:
                event = self.events.get(timeout=remaining)
            except queue.Empty:
                continue
            if predicate(event):
                return event

    def ping(self, timeout_s: float = 5.0) -> float:
        nonce = int(time.monotonic_ns() % 1_000_000_007)
        t0 = time.perf_counter()
        self.send(m.Ping(nonce=nonce))
        self.wait_for(lambda e: isinstance(e, m.Pong) and e.nonce == nonce, timeout_s)
        return time.perf_counter() - t0

    def configure(self, **fields: Any) -> m.State:
        self.send(m.Configure(**fields))
        return self.wait_for(
            lambda e: isinstance(e, (m.State, m.Error)) and (isinstance(e, m.Error) or e.state == "configured"), 60.0
        )

    def start_trial(self, **fields: Any) -> None:
        self.send(m.StartTrial(**fields))

    def stop_trial(self, reason: str = "operator", *, completed: bool = False) -> None:
        self.send(m.StopTrial(reason=reason, completed=completed))

    def estop(self, reason: str = "operator") -> None:
        self.send(m.EStop(reason=reason))

    def release_estop(self, press_ids: list[str]) -> None:
        """The worker forgets these presses from its own line (an operator reset the E-STOP)."""
        self.send(m.ReleaseEStop(press_ids=press_ids[-m.MAX_RELEASED_PRESSES :]))

    def shutdown(self, timeout_s: float = 10.0) -> None:
        self._stopping = True
        deadline = time.monotonic() + min(timeout_s, 5.0)
        while not self._dispatch.empty() and time.monotonic() < deadline:  # a trial's end still being stored
            time.sleep(0.01)
        proc = self.process
        with contextlib.suppress(SupervisorError):
            self.send(m.Shutdown())
        if proc is not None:
            wait_or_kill(proc, timeout_s)
        if self.sock is not None:
            self.sock.close()
            self.sock = None
        if self.stop_line is not None:
            self.stop_line.close()
            self.stop_line = None

    def kill(self) -> None:
        """SIGKILL the worker (tests of crash handling)."""
        if self.process is not None:
            self.process.kill()

    def __enter__(self) -> Supervisor:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()


def wait_or_kill(proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    """Wait up to ``timeout_s`` for a child told to exit, then kill it."""
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
