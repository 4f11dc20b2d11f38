"""Stop signals: SIGTERM and SIGHUP end a run as Ctrl-C (SIGINT) does, with the robot held.

``systemctl stop``, ``kill``, a closed terminal and a supervisor's ``terminate()`` send SIGTERM or
SIGHUP; without a handler Python dies at once, as on SIGKILL, and the base keeps its last twist
until its own watchdog stops it. With these, the control process ends its trial the way it ends
one on an operator's stop: arms in position hold, the base at zero, the trial file closed.
(SIGKILL and a stalled process cannot be handled here: the safety monitor,
:mod:`control.backends.hardware.safety_monitor`, stops the robot then.)
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from types import FrameType

STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP, signal.SIGINT)


class StopSignal(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised where SIGINT raises KeyboardInterrupt."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.name = name


def stop_reason(exc: BaseException) -> str:
    """How a run that ended on ``exc`` (a KeyboardInterrupt) was stopped."""
    if isinstance(exc, StopSignal):
        return f"the control process was told to stop ({exc.name})"
    return "operator stop (Ctrl-C)"


def on_stop_signals(callback: Callable[[str], None]) -> bool:
    """Call ``callback(signal name)`` on SIGTERM, SIGHUP and SIGINT (a loop that checks a flag
    every tick). Only in the main thread; returns whether the handlers were installed."""
    if threading.current_thread() is not threading.main_thread():
        return False

    def handler(signum: int, _frame: FrameType | None) -> None:
        callback(signal.Signals(signum).name)

    for sig in STOP_SIGNALS:
        signal.signal(sig, handler)
    return True


@contextlib.contextmanager
def stop_signals_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM and SIGHUP raise :class:`StopSignal` (a KeyboardInterrupt) as
    SIGINT raises KeyboardInterrupt; the previous handlers come back afterwards. A no-op off the
    main thread (signals are delivered to it only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: FrameType | None) -> None:
        raise StopSignal(signal.Signals(signum).name)

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
