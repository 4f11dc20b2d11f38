"""The E-STOP's own line into the control worker: datagrams on a Unix socket pair.

The server's E-STOP listener, a process of its own (``server/estop_process.py``), holds one end,
the worker the other (``comanip control-worker --stop-fd N``). A press is one datagram, an
:class:`~control.runtime.messages.EStop` with a ``press_id``; the worker's reader thread puts it
on the loop's inbox, the loop acts on it at its next tick (within 2 ms: the arms held, the base at
zero; between trials the hardware is held at once) and answers with an
:class:`~control.runtime.messages.EStopAck` on the same line. The line shares no queue, lock or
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


class StopLine:
    """The worker's end: delivers each E-STOP datagram to ``deliver`` (the loop's inbox) from a
    reader thread, and sends the acknowledgements."""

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
