"""Real-time scheduling for the control process: what it asks the OS for, and what it got.

On hardware the control process asks for ``SCHED_FIFO`` at ``priority`` (threads it starts
afterwards, the devices' receivers and rosbridge's sender, inherit it), or where that is not
permitted the highest priority (lowest nice value) it may; it locks its memory
(``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page fault waits on the disk mid-trial) where
permitted, and may be pinned to one core. It reports what it got (``hardware run``'s
``devices.realtime``, ``bench hardware``). Without privileges (no ``CAP_SYS_NICE``, no
``rtprio`` in ``/etc/security/limits.conf``) it runs at normal priority and says so.

Only the control process itself asks (``comanip control-worker``, ``comanip hardware run``):
never a process that merely calls the loop, such as a test.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
from dataclasses import dataclass
from typing import Any

from control.errors import ConfigError

SCHEDULERS = ("fifo", "nice", "none")
MCL_CURRENT, MCL_FUTURE = 1, 2
NICE_STEPS = (-20, -15, -10, -5, -1)


@dataclass(frozen=True)
class RealtimeConfig:
    """``[hardware.realtime]``."""

    scheduler: str = "fifo"
    priority: int = 40
    lock_memory: bool = True
    cpu: int = -1  # -1: not pinned

    def __post_init__(self) -> None:
        if self.scheduler not in SCHEDULERS:
            raise ConfigError(
                f"hardware.realtime.scheduler: unknown {self.scheduler!r}; known: {', '.join(SCHEDULERS)}"
            )
        if not 1 <= self.priority <= 98:
            raise ConfigError(f"hardware.realtime.priority must be within 1-98, got {self.priority}")
        if self.cpu < -1:
            raise ConfigError(f"hardware.realtime.cpu must be a core number or -1, got {self.cpu}")


def _libc() -> Any:
    return ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)


def request(config: RealtimeConfig) -> dict[str, Any]:
    """Ask for what ``config`` says; returns what this process got (never raises for a refusal)."""
    got: dict[str, Any] = {
        "asked": {
            "scheduler": config.scheduler,
            "priority": config.priority,
            "lock_memory": config.lock_memory,
            "cpu": config.cpu,
        }
    }
    got["scheduler"] = "normal"
    if config.scheduler == "fifo" and hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(config.priority))
            got["scheduler"] = f"SCHED_FIFO {config.priority}"
        except (PermissionError, OSError) as exc:
            got["fifo_refused"] = exc.strerror or str(exc)
    if got["scheduler"] == "normal" and config.scheduler in ("fifo", "nice"):
        for nice in NICE_STEPS:
            try:
                os.setpriority(os.PRIO_PROCESS, 0, nice)
            except (PermissionError, OSError):
                continue
            got["scheduler"] = f"nice {nice}"
            break
    got["memory_locked"] = False
    if config.lock_memory:
        try:
            libc = _libc()
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
                got["memory_locked"] = True
            else:
                got["lock_refused"] = os.strerror(ctypes.get_errno())
        except (OSError, AttributeError) as exc:
            got["lock_refused"] = str(exc)
    got["cpu"] = None
    if config.cpu >= 0 and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {config.cpu})
            got["cpu"] = config.cpu
        except (PermissionError, OSError) as exc:
            got["cpu_refused"] = exc.strerror or str(exc)
    return got


def release() -> None:
    """Back to normal scheduling, memory unlocked, all cores (``bench hardware``'s comparison; a
    lowered nice value cannot always be raised back without privileges)."""
    if hasattr(os, "sched_setscheduler"):
        with contextlib.suppress(PermissionError, OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    with contextlib.suppress(PermissionError, OSError):
        os.setpriority(os.PRIO_PROCESS, 0, 0)
    with contextlib.suppress(OSError, AttributeError):
        _libc().munlockall()
    if hasattr(os, "sched_setaffinity"):
        with contextlib.suppress(PermissionError, OSError):
            os.sched_setaffinity(0, range(os.cpu_count() or 1))
