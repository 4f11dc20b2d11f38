"""Motion capture: OptiTrack NatNet (pure Python) for the board's rigid body, and the adapter
point for other systems.

NatNet: the client sends NAT_CONNECT (message 0) to Motive's command port (1510) and receives
NAT_FRAMEOFDATA (message 7) packets on the same socket (unicast), or joins the multicast group
(239.255.42.99, data port 1511). The parser reads the NatNet 3.x frame layout (Motive's
"bitstream version" 3.0/3.1; set it in Motive's streaming pane): frame number, marker sets,
legacy unlabeled markers, then rigid bodies (id, position, quaternion x y z w, mean error,
params with bit 0 = tracked). Frame numbers that skip count as dropped frames; a rigid body
reported untracked is not passed on (its last pose simply grows old: the safety layer's stale
rule). Motive is Y-up by default: ``up_axis = "y"`` maps it to the lab's Z-up world.

Other systems (Motion Analysis Cortex SDK, Vicon, VRPN): implement :class:`MotionCapture`
(``start``, ``stop``, ``latest``, ``stats``) and register it in :data:`MOTION_CAPTURE`. The
``motioncapture`` package (Vicon, Qualisys, OptiTrack, VRPN) fits behind that protocol where it
is installed: poll its ``waitForNextFrame()`` on a thread and stamp each rigid body's pose.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from control.backends.hardware.netft import DeviceError
from control.backends.hardware.udp import Receiver, rate_hz
from control.types import PoseSample

NAT_CONNECT = 0
NAT_FRAMEOFDATA = 7
COMMAND_PORT = 1510
DATA_PORT = 1511
MULTICAST_GROUP = "239.255.42.99"
HEADER = struct.Struct("<HH")
# Y-up (Motive's default) to Z-up: x' = x, y' = -z, z' = y.
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
_Q_Y_UP_TO_Z_UP = np.array([np.sin(np.pi / 4), 0.0, 0.0, np.cos(np.pi / 4)])  # +90 deg about x, (x, y, z, w)


class MotionCapture(Protocol):
    def start(self) -> None: ...

    def stop(self) -> None: ...

    def latest(self) -> PoseSample | None: ...

    def stats_json(self) -> dict[str, Any]: ...


@dataclass
class MocapStats:
    frames: int = 0
    dropped: int = 0
    malformed: int = 0
    untracked: int = 0
    missing_body: int = 0
    first_t: float | None = None
    last_t: float | None = None

    def rate_hz(self) -> float:
        return rate_hz(self.frames, self.first_t, self.last_t)


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def parse_frame(data: bytes) -> tuple[int, dict[int, tuple[np.ndarray, np.ndarray, bool]]]:
    """A NatNet 3.x NAT_FRAMEOFDATA packet: frame number and rigid bodies by id
    ``(position, quaternion_xyzw, tracked)``. Raises ``ValueError`` on a malformed packet."""
    if len(data) < HEADER.size:
        raise ValueError("shorter than a NatNet header")
    message, size = HEADER.unpack_from(data, 0)
    if message != NAT_FRAMEOFDATA:
        raise ValueError(f"message {message} is not a frame of data")
    if size != len(data) - HEADER.size:
        raise ValueError(f"header says {size} bytes, the packet has {len(data) - HEADER.size}")
    offset = HEADER.size
    try:
        (frame,) = struct.unpack_from("<i", data, offset)
        offset += 4
        (sets,) = struct.unpack_from("<i", data, offset)
        offset += 4
        for _ in range(sets):
            end = data.index(b"\0", offset)
            offset = end + 1
            (markers,) = struct.unpack_from("<i", data, offset)
            offset += 4 + 12 * markers
        (unlabeled,) = struct.unpack_from("<i", data, offset)
        offset += 4 + 12 * unlabeled
        (count,) = struct.unpack_from("<i", data, offset)
        offset += 4
        bodies: dict[int, tuple[np.ndarray, np.ndarray, bool]] = {}
        for _ in range(count):
            body_id, x, y, z, qx, qy, qz, qw, _error, params = struct.unpack_from("<i7ffh", data, offset)
            offset += 4 + 28 + 4 + 2
            bodies[body_id] = (np.array([x, y, z]), np.array([qx, qy, qz, qw]), bool(params & 0x01))
    except (struct.error, ValueError) as exc:
        raise ValueError(f"malformed frame: {exc}") from None
    if min(sets, unlabeled, count) < 0:
        raise ValueError("negative counts")
    return frame, bodies


@dataclass
class NatNetClient:
    """The board's rigid body from Motive over NatNet (unicast by default).

    Args:
        host: Motive's address; command_port: its command port (unicast connect).
        rigid_body_id: the board's rigid body (streaming id in Motive).
        multicast_group: join this group on ``data_port`` instead of connecting by unicast.
        up_axis: ``"y"`` (Motive's default) or ``"z"``.
    """

    host: str
    rigid_body_id: int
    command_port: int = COMMAND_PORT
    data_port: int = DATA_PORT
    multicast_group: str | None = None
    up_axis: str = "y"
    clock: Callable[[], float] = time.monotonic
    stats: MocapStats = field(default_factory=MocapStats)

    def __post_init__(self) -> None:
        if self.up_axis not in ("y", "z"):
            raise DeviceError(f"up_axis must be 'y' or 'z', not {self.up_axis!r}")
        self._receiver: Receiver | None = None
        self._lock = threading.Lock()
        self._latest: PoseSample | None = None
        self._last_frame: int | None = None

    def start(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.settimeout(0.1)
        if self.multicast_group:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind(("", self.data_port))
            membership = socket.inet_aton(self.multicast_group) + socket.inet_aton("0.0.0.0")
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
        else:
            sock.bind(("", 0))
            payload = b"comanip\0".ljust(264, b"\0")
            sock.sendto(HEADER.pack(NAT_CONNECT, len(payload)) + payload, (self.host, self.command_port))
        self._receiver = Receiver(sock, self.feed, self.clock, "natnet")

    def stop(self) -> None:
        if self._receiver is not None:
            self._receiver.stop()
            self._receiver = None

    def latest(self) -> PoseSample | None:
        with self._lock:
            return self._latest

    def stats_json(self) -> dict[str, Any]:
        return {**asdict(self.stats), "rate_hz": self.stats.rate_hz()}

    def feed(self, data: bytes, t: float) -> None:
        stats = self.stats
        try:
            frame, bodies = parse_frame(data)
        except ValueError:
            stats.malformed += 1
            return
        if self._last_frame is not None:
            if frame <= self._last_frame:
                stats.malformed += 1  # a replayed or reordered frame is never passed on
                return
            stats.dropped += frame - self._last_frame - 1
        self._last_frame = frame
        stats.frames += 1
        stats.first_t = t if stats.first_t is None else stats.first_t
        stats.last_t = t
        body = bodies.get(self.rigid_body_id)
        if body is None:
            stats.missing_body += 1
            return
        position, quat, tracked = body
        if not tracked or not (np.all(np.isfinite(position)) and np.all(np.isfinite(quat))):
            stats.untracked += 1
            return
        if self.up_axis == "y":
            position = Y_UP_TO_Z_UP @ position
            # R' = C R C^T: the world and the body's own axes both become Z-up.
            quat = _qmul(_qmul(_Q_Y_UP_TO_Z_UP, quat), _Q_Y_UP_TO_Z_UP * np.array([-1.0, -1.0, -1.0, 1.0]))
        with self._lock:
            self._latest = PoseSample(t=t, position_m=position, quaternion_xyzw=quat / np.linalg.norm(quat), seq=frame)


MOTION_CAPTURE: dict[str, Callable[..., MotionCapture]] = {"natnet": NatNetClient}
