"""A loaded machine on demand: processes that spin, for ``comanip bench ... --load N`` and the
SITL lab's ``starve-cpu:N`` fault (they compete as other work does: no priority is asked for)."""

from __future__ import annotations

import contextlib
import subprocess
import sys
from collections.abc import Iterator


def spin(count: int) -> list[subprocess.Popen[bytes]]:
    """``count`` processes that spin until :func:`stop` ends them."""
    return [
        subprocess.Popen(
            [sys.executable, "-c", "while True: pass"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for _ in range(count)
    ]


def stop(procs: list[subprocess.Popen[bytes]]) -> None:
    """Kill them all first, then reap them."""
    for proc in procs:
        proc.kill()
    for proc in procs:
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=5)


@contextlib.contextmanager
def busy(count: int) -> Iterator[None]:
    """``count`` spinning processes for the length of a ``with`` block."""
    procs = spin(count)
    try:
        yield
    finally:
        stop(procs)
