"""What the emulated devices share: their sockets on loopback, and a clock of their own.

In the SITL lab the physics loop hands each device its samples. On their own (the hardware
drivers' tests, ``comanip hardware`` checks against loopback) a device streams on a
:class:`Streamer`: a thread that calls the device's step at its rate.
"""

from __future__ import annotations

import contextlib
import os
import socket
import threading
import time
from collections.abc import Callable

LOOPBACK = "127.0.0.1"

# A device on a machine of its own cannot be starved by the control process. On one machine the
# streaming thread asks for SCHED_FIFO above the control loop's 40, where the OS permits it (a
# 2-core box running the suite would otherwise let the loop's real-time threads silence it).
STREAM_PRIORITY = 45


class Streamer:
    """Calls ``step()`` every ``1 / rate_hz`` seconds on a thread of its own, on a fixed schedule.
    ``largest_gap_s`` is the longest time between two steps (reported beside a failure: was the
    device itself starved?)."""

    def __init__(self, step: Callable[[], None], rate_hz: float, *, name: str, realtime: bool = True) -> None:
        self.step = step
        self.period_s = 1.0 / rate_hz
        self.realtime = realtime
        self.largest_gap_s = 0.0
        self.running = True
        self.thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        if self.realtime and hasattr(os, "sched_setscheduler"):
            with contextlib.suppress(PermissionError, OSError):
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(STREAM_PRIORITY))
        next_t = time.perf_counter()
        last: float | None = None
        while self.running:
            next_t += self.period_s
            time.sleep(max(0.0, next_t - time.perf_counter()))
            now = time.perf_counter()
            if last is not None:
                self.largest_gap_s = max(self.largest_gap_s, now - last)
            last = now
            self.step()

    def close(self) -> None:
        self.running = False
        self.thread.join(timeout=1.0)


class OnItsOwnClock:
    """What a device's free-running form adds to it: its :class:`Streamer` (made by the form),
    the longest gap between its steps, and closing the streamer before the device."""

    streamer: Streamer

    @property
    def largest_send_gap_s(self) -> float:
        return self.streamer.largest_gap_s

    def close(self) -> None:
        self.streamer.close()
        super().close()  # type: ignore[misc]


def udp_socket() -> socket.socket:
    """A device's command socket on loopback (a free port; short timeouts for a clean close)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((LOOPBACK, 0))
    sock.settimeout(0.05)
    return sock


def capture_sockets() -> tuple[socket.socket, int, socket.socket, int]:
    """A motion-capture server's sockets on loopback: its command socket and port, a socket that
    multicasts on the loopback interface, and a free port for the multicast data stream."""
    sock = udp_socket()
    mcast = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mcast.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(LOOPBACK))
    mcast.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind((LOOPBACK, 0))
    data_port = probe.getsockname()[1]
    probe.close()
    return sock, sock.getsockname()[1], mcast, data_port
