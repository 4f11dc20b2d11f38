"""The one protocol of a device driver's stream: the Net F/T boxes and every motion-capture
system implement it, so the backend reads them all alike.

A driver receives on a thread of its own and stamps each sample with the backend's clock on
arrival (or with the device's own clock mapped onto it, where the device has one):

* ``start()``: connect and begin streaming; returns once data has arrived, or raises
  :class:`~control.errors.DeviceError`.
* ``stop()``: end the stream (safe to call twice).
* ``latest()``: the newest sample, or None before the first; a silent device leaves it to grow
  old (its time stays that of its arrival), and the safety layer judges its age.
* ``drain()``: every sample since the last call, oldest first (what the recorder keeps).
* ``stats_json()``: counts of what was received, lost, reordered and malformed, and the rate.
"""

from __future__ import annotations

from typing import Any, Protocol, TypeVar

S = TypeVar("S")


class DeviceStream(Protocol[S]):
    def start(self) -> None: ...

    def stop(self) -> None: ...

    def latest(self) -> S | None: ...

    def drain(self) -> list[S]: ...

    def stats_json(self) -> dict[str, Any]: ...
