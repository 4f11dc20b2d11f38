"""Backends: one contract (:class:`control.backends.base.Backend`), several implementations."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from control.backends.base import Backend


def _sim(**kwargs: object) -> Backend:
    from control.backends.sim.backend import SimBackend

    return SimBackend(**kwargs)  # type: ignore[arg-type]


BACKENDS: dict[str, Callable[..., Backend]] = {"sim": _sim}
