"""What the UDP drivers (Net F/T, NatNet) share: the receive thread and the measured rate."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable


def rate_hz(count: int, first_t: float | None, last_t: float | None) -> float:
    """Samples per second between the first and the last of ``count`` samples."""
    if first_t is None or last_t is None or last_t <= first_t or count < 2:
        return 0.0
    return (count - 1) / (last_t - first_t)


class Receiver:
    """Reads datagrams from ``sock`` on its own thread and hands each to ``feed(data, t)``,
    stamped with ``clock()`` on arrival. Socket errors (an ICMP "port unreachable" while a
    device is down) are survived: the device may come back."""

    def __init__(self, sock: socket.socket, feed: Callable[[bytes, float], None], clock: Callable[[], float], name: str) -> None:
        self.sock = sock
        self.feed = feed
        self.clock = clock
        self.running = True
        self.thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while self.running:
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                if not self.running:
                    return
                time.sleep(0.01)
                continue
            self.feed(data, self.clock())

    def stop(self) -> None:
        self.running = False
        self.thread.join(timeout=1.0)
        self.sock.close()
