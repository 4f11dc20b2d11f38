"""What the UDP drivers (Net F/T, NatNet) share: the receive thread, the measured rate, and the
device clock that stamps samples by the device's own times."""

from __future__ import annotations

import math
import socket
import threading
import time
from collections import deque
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

    def __init__(
        self, sock: socket.socket, feed: Callable[[bytes, float], None], clock: Callable[[], float], name: str
    ) -> None:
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


class DeviceClock:
    """A device's own sample times on the local clock.

    A datagram's arrival time is its capture time plus a delivery delay that varies: the
    network, the sender's scheduling, and this process's receive thread waiting for the GIL. Stamped
    on arrival, samples bunch and spread (on a busy machine some arrive within 0.1 ms of each
    other), and every velocity taken from them is inflated: the hardware path's mean lateral
    speed of one trial read 0.24-0.33 m/s by arrival against 0.23 m/s by its frames' own times.
    So a sample is stamped ``device_t + offset``, where ``offset`` is the smallest ``arrival -
    device_t`` of the last ``window_s`` of device time: the device's evenly spaced times, shifted
    onto the local clock by the quickest delivery seen. A stamp is never later than its arrival,
    so a sample held up in delivery is as old as it is (the stale-data rule sees it); a lasting
    change of delay (a clock step, a sender that fell behind) is followed within ``window_s``.
    The device's clock going back, or forward by more than ``gap_s`` (a restart, a new take), starts
    afresh. Stamps never go back.
    """

    def __init__(self, window_s: float = 2.0, gap_s: float = 1.0) -> None:
        self.window_s = window_s
        self.gap_s = gap_s
        self._window: deque[tuple[float, float]] = deque()  # (device_t, arrival - device_t), increasing offsets
        self._last_device: float | None = None
        self._last_local = -math.inf
        self.restarts = 0
        self.delays_s: deque[float] = deque(maxlen=2000)  # arrival - stamp of the latest samples

    def stamp(self, device_t: float, arrival_t: float) -> float:
        last = self._last_device
        if last is not None and (device_t < last or device_t - last > self.gap_s):
            self._window.clear()
            self._last_local = -math.inf
            self.restarts += 1
        self._last_device = device_t
        offset = arrival_t - device_t
        window = self._window
        while window and window[-1][1] >= offset:
            window.pop()
        window.append((device_t, offset))
        while window[0][0] < device_t - self.window_s:
            window.popleft()
        local = max(device_t + window[0][1], self._last_local)
        self._last_local = local
        self.delays_s.append(arrival_t - local)
        return local

    def delay_ms(self) -> dict[str, float] | None:
        """Delivery delay beyond the quickest (ms) of the latest samples: p50, p99, max."""
        if not self.delays_s:
            return None
        values = sorted(self.delays_s)
        n = len(values)
        return {
            "p50": round(1e3 * values[n // 2], 3),
            "p99": round(1e3 * values[min(n - 1, int(0.99 * n))], 3),
            "max": round(1e3 * values[-1], 3),
        }
