"""Silence pybullet's C-level prints (URDF merge traces, banners) so ``--json`` stays clean."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def quiet_native_output() -> Iterator[None]:
    """Redirect file descriptors 1 and 2 to /dev/null for the duration of the block."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


def import_pybullet():  # type: ignore[no-untyped-def]
    """Import pybullet without its build-time banner."""
    with quiet_native_output():
        import pybullet

    return pybullet
