"""Motion Analysis Cortex's SDK streaming: the board as a markerset, in millimetres, Z-up
(``comanip sitl --mocap cortex``)."""

from __future__ import annotations

import contextlib
import json
import threading
from typing import Any

import numpy as np

from control.backends.hardware import cortex
from control.geometry import quat_to_matrix
from control.sitl.devices.base import capture_sockets

# The SITL board's Cortex markers: four on its top face, one corner set in so that the layout has
# no symmetry (the board frame, m).
CORTEX_BOARD_MARKERS = {
    "board_fl": (0.55, 0.25, 0.015),
    "board_rl": (-0.55, 0.25, 0.015),
    "board_rr": (-0.55, -0.25, 0.015),
    "board_fr": (0.35, -0.25, 0.015),
}
CORTEX_BOARD_BODY = "board"


class CortexServer:
    """Motion Analysis Cortex's SDK streaming: HELLO answered with HERE_I_AM, REQUEST_BODYDEFS
    with the body definitions (a two-marker wand with a segment and two degrees of freedom, then
    the board's markerset), REQUEST_FRAME with the latest frame, and every frame multicast on the
    loopback interface. Markers in millimetres, Z-up, as Cortex streams by default; 4 ms from
    camera to send."""

    def __init__(self, *, multicast_group: str = cortex.MULTICAST_GROUP, frame_rate_hz: float = 200.0) -> None:
        self.multicast_group = multicast_group
        self.frame_rate_hz = frame_rate_hz
        self.sock, self.port, self.mcast, self.multicast_port = (
            capture_sockets()
        )  # (Cortex's own port, 1001, needs root)
        self.places = np.array(list(CORTEX_BOARD_MARKERS.values()))
        defs = cortex.BodyDefs(
            (
                cortex.BodyDef("wand", ("tip", "end"), (("shaft", -1),), ("pitch", "yaw")),
                cortex.BodyDef(CORTEX_BOARD_BODY, tuple(CORTEX_BOARD_MARKERS)),
            )
        )
        self.defs_packet = cortex.body_defs_packet(defs)
        self.lock = threading.Lock()
        self.latest = cortex.frame_packet(0, [])
        self.frame = 0
        self._frame0 = 0  # frames counted before the last reset
        self.untracked = False
        self.sent = 0
        self.hellos = 0
        self.requests = 0
        self.running = True
        self.thread = threading.Thread(target=self._commands, name="sitl-cortex", daemon=True)
        self.thread.start()

    def _commands(self) -> None:
        here = cortex.me_packet(cortex.HERE_I_AM, "comanip SITL Cortex", (1, 8, 0, 0))
        while self.running:
            try:
                data, addr = self.sock.recvfrom(4096)
            except (TimeoutError, OSError):
                continue
            if len(data) < cortex.HEADER.size:
                continue
            command = cortex.HEADER.unpack_from(data)[0]
            reply = None
            with self.lock:
                if command == cortex.HELLO:
                    self.hellos += 1
                    reply = here
                elif command == cortex.REQUEST_BODYDEFS:
                    self.requests += 1
                    reply = self.defs_packet
                elif command == cortex.REQUEST_FRAME:
                    self.requests += 1
                    reply = self.latest
            if reply is not None:
                with contextlib.suppress(OSError):
                    self.sock.sendto(reply, addr)

    def publish(self, position: np.ndarray, quat: np.ndarray, timestamp_s: float) -> None:
        """One frame of the board (Z-up world pose) taken at ``timestamp_s`` on Cortex's clock,
        multicast. Cortex's frames carry only their number, counted by its cameras' hardware-timed
        frames: the number is ``timestamp_s`` in frames (a frame the lab skipped is a dropped one)."""
        rot = quat_to_matrix(np.asarray(quat, dtype=float))
        board = (self.places @ rot.T + np.asarray(position, dtype=float)) * 1000.0
        if self.untracked:
            board[:] = np.nan
        wand = np.array([[100.0, 200.0, 300.0], [np.nan, np.nan, np.nan]])
        with self.lock:
            counted = round(timestamp_s * self.frame_rate_hz) - self._frame0
            self.frame = max(self.frame + 1, counted)
            self.latest = cortex.frame_packet(
                self.frame,
                [("wand", wand, 1, (12.5, -3.0)), (CORTEX_BOARD_BODY, board, 0, ())],
                delay_s=0.004,
                unidentified=1,
            )
            data = self.latest
        with contextlib.suppress(OSError):
            self.mcast.sendto(data, (self.multicast_group, self.multicast_port))
        self.sent += 1

    def reset_frames(self) -> None:
        with self.lock:
            self._frame0 += self.frame
            self.frame = 0

    def stats(self) -> dict[str, Any]:
        with self.lock:
            return {
                "system": "cortex",
                "port": self.port,
                "multicast_port": self.multicast_port,
                "frame": self.frame,
                "sent": self.sent,
                "hellos": self.hellos,
                "requests": self.requests,
            }

    def config_lines(self) -> list[str]:
        """``[hardware.mocap]`` for this server."""
        markers = ", ".join(f"{name} = {json.dumps(list(p))}" for name, p in CORTEX_BOARD_MARKERS.items())
        return [
            "[hardware.mocap]",
            'system = "cortex"',
            'host = "127.0.0.1"',
            f"request_port = {self.port}",
            f'multicast_group = "{self.multicast_group}"',
            f"multicast_port = {self.multicast_port}",
            'interface = "127.0.0.1"',
            f'body = "{CORTEX_BOARD_BODY}"',
            f"markers = {{ {markers} }}",
            'units = "mm"',
            'up_axis = "z"',
            f"frame_rate_hz = {self.frame_rate_hz}",
        ]

    def close(self) -> None:
        self.running = False
        self.thread.join(timeout=1.0)
        self.sock.close()
        self.mcast.close()
