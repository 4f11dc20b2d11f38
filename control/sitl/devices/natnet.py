"""OptiTrack Motive's NatNet streaming.

NAT_CONNECT is answered with NAT_SERVERINFO (its NatNet version), NAT_KEEPALIVE keeps a unicast
client alive (dropped after ``client_timeout_s`` without one), frames come in the 3.x layout or
the 4.1 one (a byte count after each section's count), by unicast and by multicast on the loopback
interface, Y-up as Motive streams by default.
"""

from __future__ import annotations

import contextlib
import math
import socket
import struct
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from control.backends.hardware.mocap import (
    HEADER,
    NAT_CONNECT,
    NAT_FRAMEOFDATA,
    NAT_KEEPALIVE,
    NAT_SERVERINFO,
    RIGID_BODY,
    has_size_words,
)
from control.geometry import quat_mul
from control.sitl.devices.base import OnItsOwnClock, Streamer, capture_sockets

# Motive's high-resolution clock (ticks per second), as its server info announces it.
HIGH_RES_CLOCK_HZ = 10_000_000

# A rigid body in a frame: its id, position, quaternion (x, y, z, w) and whether it is tracked.
Body = tuple[int, Sequence[float] | np.ndarray, Sequence[float] | np.ndarray, bool]


def natnet_frame(
    frame: int,
    bodies: Sequence[Body],
    *,
    version: tuple[int, int] = (3, 1),
    timestamp_s: float | None = None,
    marker_sets: int = 1,
    extras: bool = False,
) -> bytes:
    """A NAT_FRAMEOFDATA packet in the layout of NatNet ``version``.

    With ``timestamp_s``, the whole frame as Motive sends it: marker sets, one legacy marker, the
    rigid bodies, skeletons, assets (4.1+), a labeled marker per rigid body, force plates, devices,
    then the suffix: timecode, ``timestamp_s`` on Motive's clock, its high-resolution stamps, (4.x)
    the precision timestamp, the parameters and the end-of-data tag. ``extras`` adds a skeleton of
    two bones, a force plate and a device with channels (sections a client must walk or skip).
    Without ``timestamp_s`` the packet ends after the skeletons' count."""
    sized = has_size_words(version)

    def section(count: int, payload: bytes) -> bytes:
        return struct.pack("<i", count) + (struct.pack("<i", len(payload)) if sized else b"") + payload

    def rigid(
        body_id: int, pos: Sequence[float] | np.ndarray, quat: Sequence[float] | np.ndarray, tracked: bool
    ) -> bytes:
        return RIGID_BODY.pack(body_id, *pos, *quat, 0.0004, 1 if tracked else 0)

    sets = b"".join(
        (b"board" if k == 0 else f"set{k}".encode())
        + b"\0"
        + struct.pack("<i", 2)
        + struct.pack("<6f", 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
        for k in range(marker_sets)
    )
    body = struct.pack("<i", frame) + section(marker_sets, sets) + section(1, struct.pack("<3f", 9.0, 9.0, 9.0))
    body += section(len(bodies), b"".join(rigid(*b) for b in bodies))
    if timestamp_s is None:
        body += section(0, b"")  # skeletons, then nothing
        return HEADER.pack(NAT_FRAMEOFDATA, len(body)) + body
    bone = rigid(99, (0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0), True)
    body += section(1, struct.pack("<ii", 5, 2) + bone + bone) if extras else section(0, b"")  # skeletons
    if sized:
        body += section(0, b"")  # assets (NatNet 4.1+)
    labeled = b"".join(
        struct.pack("<i3ffhf", (bid << 16) | 1, *pos, 0.014, 0, 0.0002) for bid, pos, _quat, _tracked in bodies
    )
    body += section(len(bodies), labeled)
    channels = (
        struct.pack("<iii", 3, 2, 2) + struct.pack("<2f", 1.0, 2.0) + struct.pack("<i", 1) + struct.pack("<f", 3.0)
    )  # id 3: 2 channels of 2 and 1 frames
    body += section(1, channels) if extras else section(0, b"")  # force plates
    body += section(1, channels) if extras else section(0, b"")  # devices
    ticks = int(timestamp_s * HIGH_RES_CLOCK_HZ)
    body += struct.pack("<IId", 0, 0, timestamp_s) + struct.pack("<QQQ", ticks, ticks + 20_000, ticks + 30_000)
    if version[0] >= 4:
        body += struct.pack("<II", int(timestamp_s), int((timestamp_s % 1.0) * 1e9))
    body += struct.pack("<hi", 0, 0)
    return HEADER.pack(NAT_FRAMEOFDATA, len(body)) + body


def server_info(version: tuple[int, int]) -> bytes:
    """NAT_SERVERINFO as Motive sends it: name[256], app version[4], NatNet version[4], its
    high-resolution clock's rate, the data port, whether it multicasts, and the group."""
    payload = b"comanip SITL Motive".ljust(256, b"\0") + bytes((3, 1, 0, 0)) + bytes((version[0], version[1], 0, 0))
    payload += struct.pack("<QHB4s", HIGH_RES_CLOCK_HZ, 1511, 1, socket.inet_aton("239.255.42.99"))
    return HEADER.pack(NAT_SERVERINFO, len(payload)) + payload


def _zup_to_yup(position: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The lab's Z-up world as Motive's Y-up: the inverse of the client's conversion."""
    x, y, z = position
    c = math.sqrt(0.5)
    q_c = np.array([c, 0.0, 0.0, c])  # +90 deg about x
    q_ci = np.array([-c, 0.0, 0.0, c])
    return np.array([x, z, -y]), np.array(quat_mul(quat_mul(q_ci, quat), q_c))


class NatNetServer:
    """Motive's NatNet streaming, unicast and multicast.

    Faults: ``untracked`` reports the board untracked, ``silent`` sends nothing; by frame number,
    ``skip`` (never sent), ``untracked_frames`` (the board untracked) and ``garbage`` (sent cut
    short); ``burst`` > 1 holds frames back and sends them that many at a time, as a congested
    network or a busy sender delivers them."""

    def __init__(
        self,
        *,
        version: tuple[int, int],
        rigid_body_id: int = 1,
        multicast_group: str = "239.255.42.99",
        client_timeout_s: float = 3.0,
        burst: int = 1,
    ) -> None:
        self.version = version
        self.rigid_body_id = rigid_body_id
        self.multicast_group = multicast_group
        self.client_timeout_s = client_timeout_s
        self.burst = burst
        self.sock, self.port, self.mcast, self.data_port = capture_sockets()
        self.clients: dict[tuple[str, int], float] = {}
        self.lock = threading.Lock()
        self.frame = 0
        self.untracked = False
        self.silent = False
        self.skip: set[int] = set()
        self.untracked_frames: set[int] = set()
        self.garbage: set[int] = set()
        self._held: list[bytes] = []
        self.sent = 0
        self.keepalives = 0
        self.connects = 0
        self.running = True
        self.thread = threading.Thread(target=self._commands, name="sitl-natnet", daemon=True)
        self.thread.start()

    def _commands(self) -> None:
        info = server_info(self.version)
        while self.running:
            try:
                data, addr = self.sock.recvfrom(4096)
            except (TimeoutError, OSError):
                continue
            if len(data) < HEADER.size:
                continue
            message = HEADER.unpack_from(data)[0]
            now = time.monotonic()
            if message == NAT_CONNECT:
                with self.lock:
                    self.clients[addr] = now
                    self.connects += 1
                with contextlib.suppress(OSError):
                    self.sock.sendto(info, addr)
            elif message == NAT_KEEPALIVE:
                with self.lock:
                    if addr in self.clients:
                        self.clients[addr] = now
                    self.keepalives += 1

    def publish(self, position: np.ndarray, quat: np.ndarray, timestamp_s: float, *, extras: bool = False) -> int:
        """One motion-capture frame of the board (Z-up world pose), taken at ``timestamp_s`` on
        Motive's clock, to every live client; returns its frame number (0: none sent)."""
        if self.silent:
            return 0
        with self.lock:
            self.frame += 1
            frame = self.frame
            now = time.monotonic()
            for addr in [a for a, seen in self.clients.items() if now - seen > self.client_timeout_s]:
                del self.clients[addr]  # no keep-alive: Motive stops streaming to it
            clients = list(self.clients)
        if frame in self.skip:
            return frame
        pos, q = _zup_to_yup(np.asarray(position, dtype=float), np.asarray(quat, dtype=float))
        tracked = not (self.untracked or frame in self.untracked_frames)
        bodies: list[Body] = [(7, (1.0, 1.0, 1.0), (0.0, 0.0, 0.0, 1.0), True), (self.rigid_body_id, pos, q, tracked)]
        packet = natnet_frame(frame, bodies, version=self.version, timestamp_s=timestamp_s, extras=extras)
        if frame in self.garbage:
            packet = packet[:-9]
        self._held.append(packet)
        if len(self._held) < self.burst:
            return frame
        for one in self._held:
            for addr in clients:
                with contextlib.suppress(OSError):
                    self.sock.sendto(one, addr)
            with contextlib.suppress(OSError):
                self.mcast.sendto(one, (self.multicast_group, self.data_port))
        self.sent += len(self._held)
        self._held.clear()
        return frame

    def reset_frames(self) -> None:
        with self.lock:
            self.frame = 0

    def stats(self) -> dict[str, Any]:
        with self.lock:
            return {
                "port": self.port,
                "data_port": self.data_port,
                "version": f"{self.version[0]}.{self.version[1]}",
                "frame": self.frame,
                "clients": len(self.clients),
                "sent": self.sent,
                "keepalives": self.keepalives,
                "connects": self.connects,
            }

    def config_lines(self) -> list[str]:
        """``[hardware.mocap]`` for this server."""
        major, minor = self.version
        return [
            "[hardware.mocap]",
            'system = "natnet"',
            'host = "127.0.0.1"',
            f"command_port = {self.port}",
            f"data_port = {self.data_port}",
            f"rigid_body_id = {self.rigid_body_id}",
            'up_axis = "y"',
            f'natnet_version = "{major}.{minor}"',
        ]

    def close(self) -> None:
        self.running = False
        self.thread.join(timeout=1.0)
        self.sock.close()
        self.mcast.close()


class FreeRunningNatNet(OnItsOwnClock, NatNetServer):
    """Motive on its own clock: once a client has connected, the board at (0.5, 0.2, 0.85) m
    (Z-up) turning slowly about the vertical (yaw 0.001 rad a frame), ``rate_hz`` frames a second,
    each stamped with its frame number / rate; every other frame has the extra sections."""

    def __init__(self, rate_hz: float = 240.0, version: tuple[int, int] = (3, 1), burst: int = 1) -> None:
        super().__init__(version=version, burst=burst)
        self.rate_hz = rate_hz
        self.streamer = Streamer(self._step, rate_hz, name="natnet-stream")

    @staticmethod
    def pose(frame: int) -> tuple[np.ndarray, np.ndarray]:
        yaw = 0.001 * frame
        return np.array([0.5, 0.2, 0.85]), np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])

    def _step(self) -> None:
        if not self.connects:
            return
        frame = self.frame + 1  # the number publish gives this frame (only this thread publishes)
        position, quat = self.pose(frame)
        self.publish(position, quat, frame / self.rate_hz, extras=frame % 2 == 0)
