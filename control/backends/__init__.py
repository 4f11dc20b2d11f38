"""Backends: one contract (:class:`control.backends.base.Backend`), several implementations, made
by name from :data:`BACKENDS` (each imported only when asked for: a simulated lab needs pybullet,
the hardware its device drivers).

* ``sim``: Baxter in the pybullet lab with a simulated leader (``config``, ``seed``,
  ``start_pose``);
* ``dyad``: two simulated people in the pybullet lab, no robot (the same arguments);
* ``hardware``: the lab's devices (``config``: a ``HardwareConfig``; ``dry_run``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from control.backends.base import Backend


def _sim(*args: Any, **kwargs: Any) -> Backend:
    from control.backends.sim.backend import SimBackend

    return SimBackend(*args, **kwargs)


def _dyad(*args: Any, **kwargs: Any) -> Backend:
    from control.backends.sim.dyad import DyadBackend

    return DyadBackend(*args, **kwargs)


def _hardware(*args: Any, **kwargs: Any) -> Backend:
    from control.backends.hardware.backend import HardwareBackend

    return HardwareBackend(*args, **kwargs)


BACKENDS: dict[str, Callable[..., Backend]] = {"sim": _sim, "dyad": _dyad, "hardware": _hardware}


def make_backend(kind: str, *args: Any, **kwargs: Any) -> Backend:
    """The backend ``kind`` (a key of :data:`BACKENDS`)."""
    try:
        factory = BACKENDS[kind]
    except KeyError:
        raise ValueError(f"no backend {kind!r}; known: {', '.join(sorted(BACKENDS))}") from None
    return factory(*args, **kwargs)
