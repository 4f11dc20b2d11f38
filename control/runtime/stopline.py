"""The E-STOP's own line into the control worker: datagrams on a Unix socket pair.

The server's E-STOP listener, a process of its own (``server/estop_process.py``), holds one end,
the worker the other (``comanip control-worker --stop-fd N``). A press is one datagram, an
:class:`~control.runtime.messages.EStop` with a ``press_id``; the worker's reader thread puts it
in the worker's :class:`PressLatch`, which the loop reads before every tick and between trials,
and the worker answers with an :class:`~control.runtime.messages.EStopAck` on the same line:

- on hardware once the loop has acted on it (at its next tick, within 2 ms: the arms held, the
  base at zero; between trials the hardware is held at once);
- with a simulated lab (or none yet) as soon as the press is latched: the simulated robot moves
  only in the loop's physics steps, and no step starts before the loop has taken the press, so
  the answer waits neither for a loop that builds or closes a trial nor for one the machine
  schedules late. (It still needs the interpreter: a lab run flat out, ``--fast``, which no
  person stands beside, can hold it in pybullet's calls for tens of milliseconds.)

A latched press also bars every trial start until an operator's reset releases it
(:class:`~control.runtime.messages.ReleaseEStop`, sent by the server for the presses it latched):
a start already on its way when the press came is refused, not run. The line shares no queue, lock or
socket with the server's command line, so nothing the server process does (its event loop, its
database, its streams) stands between a press and the robot. A datagram that is not an E-STOP
with an id is dropped. Only the two processes hold the pair's ends (no path, no port). The
reader thread alone runs at SCHED_FIFO where the OS permits it (READER_PRIORITY): a press wakes
it before any ordinary process of the machine, though the loop that acts on it keeps its own
scheduling (real-time on hardware, ordinary for a simulated lab).
"""

from __future__ import annotations

import contextlib
import os
import socket
import threading
from collections.abc import Callable

from control.runtime import messages as m

MAX_DATAGRAM = 4096
# The reader thread alone (not the loop: a simulated lab runs flat out) asks for SCHED_FIFO at
# this priority where the OS permits it, so that a press wakes it before any ordinary process.
READER_PRIORITY = 35


def _raise_this_thread() -> str:
    """SCHED_FIFO for the calling thread (Linux: a thread is scheduled on its own), where permitted."""
    if not hasattr(os, "sched_setscheduler"):
        return "normal"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(READER_PRIORITY))
    except (PermissionError, OSError):
        return "normal"
    return f"SCHED_FIFO {READER_PRIORITY}"


class PressLatch:
    """The presses from the worker's own line, between its reader thread and its loop.

    ``press`` (reader thread) adds one; ``take`` (the loop) returns those not yet acted on;
    ``unreleased`` are the presses no reset has released yet, oldest first: while there is one,
    the worker starts no trial."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._new: list[m.EStop] = []
        self._unreleased: dict[str, None] = {}

    def press(self, message: m.EStop) -> None:
        with self._lock:
            self._new.append(message)
            if message.press_id is not None:
                self._unreleased[message.press_id] = None

    @property
    def waiting(self) -> bool:
        """A press not yet taken (one read of a list's length: no lock on the loop's path)."""
        return bool(self._new)

    def take(self) -> list[m.EStop]:
        if not self._new:
            return []
        with self._lock:
            new, self._new = self._new, []
        return new

    def release(self, press_ids: list[str]) -> int:
        """Forget the presses ``press_ids`` (an operator reset them); returns how many were held."""
        with self._lock:
            held = [p for p in press_ids if p in self._unreleased]
            for p in held:
                del self._unreleased[p]
        return len(held)

    @property
    def unreleased(self) -> list[str]:
        with self._lock:
            return list(self._unreleased)


class StopLine:
    """The worker's end: delivers each E-STOP datagram to ``deliver`` from a reader thread (the
    worker latches it: ``ControlWorker.on_press``), and sends the acknowledgements."""

    def __init__(self, sock: socket.socket, deliver: Callable[[m.EStop], None]) -> None:
        self.sock = sock
        self.deliver = deliver
        self.received = 0
        self.dropped = 0
        self.scheduling = "normal"  # what the OS gave the reader thread
        self._thread = threading.Thread(target=self._read, name="worker-stop-line", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        self.scheduling = _raise_this_thread()
        while True:
            try:
                data = self.sock.recv(MAX_DATAGRAM)
            except OSError:
                return
            if not data:
                return  # the listener's end is closed
            try:
                message = m.decode_command(data)
            except m.ProtocolError:
                self.dropped += 1
                continue
            if not isinstance(message, m.EStop) or not message.press_id:
                self.dropped += 1
                continue
            self.received += 1
            self.deliver(message)

    def ack(self, press_id: str, state: m.WorkerState) -> None:
        """The robot was told to stop (the press ``press_id``); ``state``: the worker's state."""
        with contextlib.suppress(OSError):
            self.sock.send(m.encode(m.EStopAck(press_id=press_id, state=state)))

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()
