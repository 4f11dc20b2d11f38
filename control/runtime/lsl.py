"""An optional Lab Streaming Layer outlet: the board's pose, both wrenches, the controller's mode
and trial markers, for labs that record EMG, EEG or eye tracking beside the board and synchronise
through LSL (LabRecorder records every stream of the lab into one XDF file).

``COMANIP_LSL=1`` on the server (and the extra ``comanip[lsl]``, which installs ``pylsl``) makes
the control process open these outlets once, at its configuration:

- ``comanip_board_pose`` (type ``Mocap``): ``x_m y_m z_m qx qy qz qw``, at motion capture's
  rate (200 Hz nominal);
- ``comanip_wrench_left``, ``comanip_wrench_right`` (``Force``): ``fx_n fy_n fz_n tx_nm ty_nm
  tz_nm`` in the board frame, at the F/T box's rate (100 Hz nominal);
- ``comanip_mode`` (``Markers``): the controller's mode, as it changes;
- ``comanip_trial`` (``Markers``): ``start <trial>`` and ``end <trial> <outcome>``.

Each channel's label and unit are in the stream's description (``channels``), the source id is
``comanip-<name>`` (LabRecorder finds a restarted outlet again by it). Every sample carries its
device timestamp on LSL's clock: a sample's own time (when its device measured it: a motion
capture frame's, not its arrival) plus the offset between the trial's clock and LSL's taken at
the trial's first tick. In real time that is when it happened; a simulated trial run faster than
real time stamps its samples as the simulation's clock runs, from the trial's start.

The loop only puts each sample on a queue; a thread of the outlets' own pushes them, so LSL never
runs on the 500 Hz loop's critical path.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Sequence
from typing import Any

from control.errors import ComanipError
from control.runtime.channels import unit_name, unit_of
from control.types import PoseSample, WrenchSample

NOMINAL_HZ = {"mocap": 200.0, "ft_left": 100.0, "ft_right": 100.0}
_POSE = PoseSample.FIELDS[:7]  # the pose; its arrival's latency stays in the trial file


class LslStreams:
    """The outlets, and the thread that feeds them (:meth:`sample`, :meth:`marker` from the loop)."""

    def __init__(self, source: str = "comanip") -> None:
        try:
            import pylsl
        except ImportError:
            raise ComanipError("COMANIP_LSL=1 needs pylsl: pip install 'comanip[lsl]'") from None
        self._lsl = pylsl

        def outlet(name: str, kind: str, labels: Sequence[str], rate: float, fmt: str) -> Any:
            info = pylsl.StreamInfo(name, kind, len(labels), rate, fmt, f"{source}-{name}")
            channels = info.desc().append_child("channels")
            for label in labels:
                channel = channels.append_child("channel")
                channel.append_child_value("label", label)
                channel.append_child_value("unit", unit_of(label))
            info.desc().append_child_value("manufacturer", "comanip")
            return pylsl.StreamOutlet(info)

        irregular = pylsl.IRREGULAR_RATE
        self.outlets: dict[str, Any] = {
            "mocap": outlet(
                "comanip_board_pose", "Mocap", [unit_name(f) for f in _POSE], NOMINAL_HZ["mocap"], "float32"
            ),
            **{
                channel: outlet(
                    f"comanip_wrench_{side}",
                    "Force",
                    [unit_name(f) for f in WrenchSample.FIELDS],
                    NOMINAL_HZ[channel],
                    "float32",
                )
                for side in ("left", "right")
                for channel in (WrenchSample.channel_of(side),)
            },
            "mode": outlet("comanip_mode", "Markers", ["mode"], irregular, "string"),
            "trial": outlet("comanip_trial", "Markers", ["event"], irregular, "string"),
        }
        self.offset = 0.0  # LSL's clock minus the trial's (:meth:`anchor`)
        self._queue: queue.SimpleQueue[tuple[str, float, Any] | None] = queue.SimpleQueue()
        self.sent = 0
        self._thread = threading.Thread(target=self._push, name="lsl-outlets", daemon=True)
        self._thread.start()

    def anchor(self, t: float) -> None:
        """The trial's first tick happens now at its own time ``t``: its samples are stamped on
        LSL's clock from here."""
        self.offset = float(self._lsl.local_clock()) - t

    def sample(self, channel: str, t: float, values: Any) -> None:
        """A device's sample (``mocap``, ``ft_left``, ``ft_right``) measured at trial time ``t``
        (stamped here, in the loop's thread: the outlets' thread only pushes)."""
        if channel in NOMINAL_HZ:
            self._queue.put((channel, t + self.offset, values))

    def marker(self, stream: str, t: float | None, text: str) -> None:
        """A marker (``mode``, ``trial``) at trial time ``t`` (None: now, on LSL's clock)."""
        stamp = float(self._lsl.local_clock()) if t is None else t + self.offset
        self._queue.put((stream, stamp, text))

    def _push(self) -> None:
        while (item := self._queue.get()) is not None:
            stream, stamp, payload = item
            if stream == "mocap":
                self.outlets[stream].push_sample([float(v) for v in payload[:7]], stamp)
            elif stream in NOMINAL_HZ:
                self.outlets[stream].push_sample([float(v) for v in payload], stamp)
            else:
                self.outlets[stream].push_sample([str(payload)], stamp)
            self.sent += 1

    def close(self) -> None:
        """Send what is queued, then close the outlets."""
        self._queue.put(None)
        self._thread.join(timeout=5.0)
        self.outlets.clear()
