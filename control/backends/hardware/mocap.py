"""Motion capture: OptiTrack NatNet (pure Python) for the board's rigid body, and the adapter
point for other systems.

NatNet (NaturalPoint's ``NatNetClient.py`` and ``PacketClient.cpp``): the client sends NAT_CONNECT
(message 0) to Motive's command port (1510); Motive answers NAT_SERVERINFO (message 1: its name,
its version and the NatNet version it streams), which is where the frame layout comes from.
Frames (NAT_FRAMEOFDATA, message 7) arrive on that same socket in unicast, or on the multicast
group (239.255.42.99, data port 1511) joined on the lab's network interface (``interface``, the
address of this computer on that network; ``0.0.0.0`` lets the system choose). In unicast the
client sends NAT_KEEPALIVE (message 10) every ``keepalive_s`` so that Motive keeps streaming to it.

The parser reads the frame prefix, marker sets, legacy unlabeled markers and rigid bodies (id,
position, quaternion x y z w, mean error, params with bit 0 = tracked). NatNet 4.1 and later
(Motive 3.1+) add a byte-count word after each section's count; 3.x and 4.0 do not. Frame numbers
that skip count as dropped frames; a frame a few numbers behind the last is a reordered datagram
(dropped); one far behind is a reset of Motive's frame counter (a new take, a restart: counted in
``resets`` and followed). A rigid body reported untracked is not passed on (its last pose simply
grows old: the safety layer's stale rule). Motive is Y-up by default: ``up_axis = "y"`` maps it to
the lab's Z-up world.

Each pose is stamped by Motive's own timestamp of its frame (the frame suffix, past skeletons,
assets, labeled markers, force plates and devices), carried onto this computer's clock by
:class:`~control.backends.hardware.udp.DeviceClock`: frames Motive took 5 ms apart are 5 ms
apart here however unevenly they arrived, and a frame held up in delivery is as old as it is.
A frame whose suffix cannot be read (a sender that stops after the rigid bodies) is stamped on
arrival and counted in ``unstamped``; ``hardware check`` reports ``stamped_by``.

Motion Analysis Cortex (the paper's motion capture) is :mod:`control.backends.hardware.cortex`.
Other systems (Vicon, VRPN): implement the device stream protocol
(:class:`~control.backends.hardware.stream.DeviceStream`: ``start``, ``stop``, ``latest``,
``drain``, ``stats_json``) for poses and register it in ``MOTION_CAPTURE``
(:mod:`control.backends.hardware.backend`), with its configuration's fields. The ``motioncapture``
package (Vicon, Qualisys, OptiTrack, VRPN) fits behind that protocol where it is installed: poll its
``waitForNextFrame()`` on a thread and stamp each rigid body's pose.
"""

from __future__ import annotations

import contextlib
import math
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from control.backends.hardware.netft import DeviceError
from control.backends.hardware.stream import DeviceStream
from control.backends.hardware.udp import DeviceClock, Receiver, rate_hz
from control.geometry import quat_conj, quat_mul
from control.types import PoseSample

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_FRAMEOFDATA = 7
NAT_KEEPALIVE = 10
COMMAND_PORT = 1510
DATA_PORT = 1511
MULTICAST_GROUP = "239.255.42.99"
HEADER = struct.Struct("<HH")
RIGID_BODY = struct.Struct("<i7ffh")
LABELED_MARKER_BYTES = 26  # id, x y z, size (floats), params (short), residual (float): NatNet 3.0+
SUFFIX_TIMESTAMP = struct.Struct("<d")
# The NatNet versions whose frame layouts this parser reads (major, minor).
NATNET_VERSIONS = ((3, 0), (3, 1), (4, 0), (4, 1), (4, 2), (4, 3), (4, 4))
# A frame number this many behind the last is a counter reset, not a reordered datagram.
FRAME_RESET_BACK = 10
# Y-up (Motive's default) to Z-up: x' = x, y' = -z, z' = y.
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
_Q_Y_UP_TO_Z_UP = np.array([np.sin(np.pi / 4), 0.0, 0.0, np.cos(np.pi / 4)])  # +90 deg about x, (x, y, z, w)


def parse_version(text: str) -> tuple[int, int]:
    """``"4.1"`` -> ``(4, 1)``; raises ``ValueError`` for a version this parser does not read."""
    try:
        major, minor = (int(part) for part in str(text).split(".")[:2])
    except ValueError:
        raise ValueError(f"not a NatNet version: {text!r} (expected e.g. 3.1 or 4.1)") from None
    if (major, minor) not in NATNET_VERSIONS:
        raise ValueError(
            f"NatNet {major}.{minor} is not supported; known: {', '.join(f'{a}.{b}' for a, b in NATNET_VERSIONS)}"
        )
    return major, minor


def has_size_words(version: tuple[int, int]) -> bool:
    """NatNet 4.1+ (Motive 3.1+) puts a byte count after each data section's count."""
    return version >= (4, 1)


# A motion-capture system's driver: a device stream of board poses.
MotionCapture = DeviceStream[PoseSample]


@dataclass
class MocapStats:
    frames: int = 0
    dropped: int = 0
    malformed: int = 0
    reordered: int = 0
    resets: int = 0
    untracked: int = 0
    missing_body: int = 0
    keepalives: int = 0
    unstamped: int = 0
    first_t: float | None = None
    last_t: float | None = None

    def rate_hz(self) -> float:
        return rate_hz(self.frames, self.first_t, self.last_t)


def next_frame(stats: MocapStats, last: int | None, frame: int) -> bool:
    """Whether ``frame`` (after ``last``) is passed on: frames that skip count as dropped, one a
    few behind the last is a reordered or repeated datagram (not passed on), one far behind is a
    reset of the system's frame counter (a new take, a restart: counted and followed)."""
    if last is not None:
        if frame <= last:
            if last - frame < FRAME_RESET_BACK:
                stats.reordered += 1
                return False
            stats.resets += 1
        else:
            stats.dropped += frame - last - 1
    return True


def parse_server_info(data: bytes) -> tuple[str, tuple[int, int, int, int], tuple[int, int, int, int]]:
    """NAT_SERVERINFO: ``(server name, app version, NatNet version)``. Raises ``ValueError``."""
    if len(data) < HEADER.size + 264:
        raise ValueError("shorter than a NatNet server-info packet")
    message, _size = HEADER.unpack_from(data, 0)
    if message != NAT_SERVERINFO:
        raise ValueError(f"message {message} is not server info")
    offset = HEADER.size
    name = data[offset : offset + 256].split(b"\0", 1)[0].decode(errors="replace")
    app = tuple(data[offset + 256 : offset + 260])
    natnet = tuple(data[offset + 260 : offset + 264])
    return name, (app[0], app[1], app[2], app[3]), (natnet[0], natnet[1], natnet[2], natnet[3])


def parse_frame(
    data: bytes, version: tuple[int, int] = (3, 1)
) -> tuple[int, dict[int, tuple[np.ndarray, np.ndarray, bool]], float | None]:
    """A NAT_FRAMEOFDATA packet in the layout of NatNet ``version``: frame number, rigid bodies by
    id ``(position, quaternion_xyzw, tracked)``, and Motive's timestamp of the frame (seconds on
    its own clock, from the frame suffix; ``None`` for a packet that ends before it or whose
    later sections do not read: its rigid bodies still count). Raises ``ValueError`` on a
    malformed packet."""
    if len(data) < HEADER.size:
        raise ValueError("shorter than a NatNet header")
    message, size = HEADER.unpack_from(data, 0)
    if message != NAT_FRAMEOFDATA:
        raise ValueError(f"message {message} is not a frame of data")
    if size != len(data) - HEADER.size:
        raise ValueError(f"header says {size} bytes, the packet has {len(data) - HEADER.size}")
    sized = has_size_words(version)
    offset = HEADER.size

    def count() -> int:
        nonlocal offset
        (n,) = struct.unpack_from("<i", data, offset)
        offset += 8 if sized else 4  # 4.1+: the section's byte count follows
        if n < 0:
            raise ValueError("negative count")
        return int(n)

    try:
        (frame,) = struct.unpack_from("<i", data, offset)
        offset += 4
        for _ in range(count()):
            end = data.index(b"\0", offset)
            offset = end + 1
            (markers,) = struct.unpack_from("<i", data, offset)
            offset += 4 + 12 * markers
        unlabeled = count()
        offset += 12 * unlabeled
        bodies: dict[int, tuple[np.ndarray, np.ndarray, bool]] = {}
        for _ in range(count()):
            body_id, x, y, z, qx, qy, qz, qw, _error, params = RIGID_BODY.unpack_from(data, offset)
            offset += RIGID_BODY.size
            bodies[body_id] = (np.array([x, y, z]), np.array([qx, qy, qz, qw]), bool(params & 0x01))
    except (struct.error, ValueError) as exc:
        raise ValueError(f"malformed frame: {exc}") from None
    if offset > len(data):
        raise ValueError("malformed frame: sections run past the packet")
    try:
        stamp: float | None = _frame_timestamp(data, offset, version)
    except (struct.error, ValueError):
        stamp = None  # a sender that stops after the rigid bodies, or a suffix that does not read
    return frame, bodies, stamp


def _frame_timestamp(data: bytes, offset: int, version: tuple[int, int]) -> float:
    """Motive's timestamp from the frame suffix, past the sections that follow the rigid bodies
    (NatNetClient.py's order): skeletons, assets (4.1+), labeled markers, force plates, devices,
    then timecode, timecode sub-frame and the timestamp (a double). 4.1+ sections are skipped by
    their byte counts; 3.x and 4.0 ones are walked."""
    sized = has_size_words(version)
    pos = offset

    def read_int() -> int:
        nonlocal pos
        (value,) = struct.unpack_from("<i", data, pos)
        pos += 4
        if value < 0:
            raise ValueError("negative count")
        return int(value)

    for name in ("skeletons", *(("assets",) if sized else ()), "labeled_markers", "force_plates", "devices"):
        n = read_int()
        if sized:
            nbytes = read_int()  # the section's byte count (read first: it moves ``pos``)
            pos += nbytes
            continue
        for _ in range(n):
            if name == "skeletons":  # id, then its bones as rigid bodies
                pos += 4
                bones = read_int()
                pos += bones * RIGID_BODY.size
            elif name == "labeled_markers":  # id, position, size, params, residual
                pos += LABELED_MARKER_BYTES
            else:  # force plates and devices: id, channels, each with its frames of floats
                pos += 4
                for _channel in range(read_int()):
                    frames = read_int()
                    pos += 4 * frames
    (stamp,) = SUFFIX_TIMESTAMP.unpack_from(data, pos + 8)  # after timecode and its sub-frame
    if not np.isfinite(stamp):
        raise ValueError("the frame's timestamp is not finite")
    return float(stamp)


def connect_packet() -> bytes:
    """NAT_CONNECT as NatNetClient.py sends it (4.x: the client's NatNet version at byte 264)."""
    payload = b"Ping".ljust(264, b"\0") + bytes((4, 1, 0, 0)) + b"\0\0"
    return HEADER.pack(NAT_CONNECT, len(payload)) + payload


class PoseHistory:
    """The newest pose of the board and every pose since the last :meth:`drain` (the newest
    100,000 at most): written by a driver's receive thread, read by the loop."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._latest: PoseSample | None = None
        self._history: deque[PoseSample] = deque(maxlen=100_000)

    def add(self, sample: PoseSample) -> None:
        with self._lock:
            self._latest = sample
            self._history.append(sample)

    def latest(self) -> PoseSample | None:
        with self._lock:
            return self._latest

    def drain(self) -> list[PoseSample]:
        with self._lock:
            out = list(self._history)
            self._history.clear()
        return out


@dataclass
class NatNetClient:
    """The board's rigid body from Motive over NatNet (unicast by default).

    Args:
        host: Motive's address; command_port: its command port.
        rigid_body_id: the board's rigid body (streaming id in Motive).
        multicast_group: join this group on ``data_port`` instead of streaming by unicast.
        interface: this computer's address on the lab's network (the multicast join, and the
            address commands are sent from); ``0.0.0.0`` lets the system choose.
        natnet_version: ``auto`` (from Motive's server info) or the version Motive must stream.
        up_axis: ``"y"`` (Motive's default) or ``"z"``.
        keepalive_s: unicast keep-alive period.
        connect_attempts: NAT_CONNECT requests (``connect_wait_s`` apart) before giving up.
    """

    host: str
    rigid_body_id: int
    command_port: int = COMMAND_PORT
    data_port: int = DATA_PORT
    multicast_group: str | None = None
    interface: str = "0.0.0.0"
    natnet_version: str = "auto"
    up_axis: str = "y"
    keepalive_s: float = 1.0
    connect_attempts: int = 10
    connect_wait_s: float = 0.2
    clock: Callable[[], float] = time.monotonic
    stats: MocapStats = field(default_factory=MocapStats)

    def __post_init__(self) -> None:
        if self.up_axis not in ("y", "z"):
            raise DeviceError(f"up_axis must be 'y' or 'z', not {self.up_axis!r}")
        self.required: tuple[int, int] | None = None
        if self.natnet_version != "auto":
            try:
                self.required = parse_version(self.natnet_version)
            except ValueError as exc:
                raise DeviceError(f"natnet_version: {exc}") from None
        self.version: tuple[int, int] = self.required or (3, 1)
        self.server: dict[str, Any] = {}
        self.unsupported: str | None = None  # Motive answered in a NatNet version this parser does not read
        self._receivers: list[Receiver] = []
        self.poses = PoseHistory()
        self._last_frame: int | None = None
        self._info = threading.Event()
        self._stop = threading.Event()
        self._command: socket.socket | None = None
        self.device_clock = DeviceClock()

    def start(self) -> None:
        """Connect, learn the NatNet version from Motive's server info, then stream.

        Raises:
            DeviceError: Motive does not answer, or streams a NatNet version other than required.
        """
        command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        command.settimeout(0.1)
        try:
            command.bind((self.interface, 0))
        except OSError as exc:
            command.close()
            raise DeviceError(f"motion capture: cannot use interface {self.interface!r}: {exc.strerror}") from None
        self._command = command
        self._receivers.append(Receiver(command, self.feed, self.clock, "natnet-command"))
        if self.multicast_group:
            data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            data.settimeout(0.1)
            data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            data.bind(("", self.data_port))
            membership = socket.inet_aton(self.multicast_group) + socket.inet_aton(self.interface)
            try:
                data.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
            except OSError as exc:
                data.close()
                self.stop()
                raise DeviceError(
                    f"motion capture: cannot join {self.multicast_group} on interface {self.interface}: {exc.strerror}"
                ) from None
            self._receivers.append(Receiver(data, self.feed, self.clock, "natnet-data"))
        for _ in range(max(1, self.connect_attempts)):
            self._send(connect_packet())
            if self._info.wait(self.connect_wait_s):
                break
        else:
            self.stop()
            raise DeviceError(
                f"Motive at {self.host}:{self.command_port} did not answer {self.connect_attempts} NatNet connect "
                "requests"
            )
        if self.unsupported is not None:
            self.stop()
            raise DeviceError(f"motion capture: {self.unsupported}")
        if self.required is not None and self.version != self.required:
            got = self.version
            self.stop()
            raise DeviceError(
                f"Motive streams NatNet {got[0]}.{got[1]}, the configuration requires "
                f"{self.required[0]}.{self.required[1]}"
            )
        if not self.multicast_group:
            threading.Thread(target=self._keepalive, name="natnet-keepalive", daemon=True).start()

    def _send(self, packet: bytes) -> None:
        if self._command is None:
            return
        try:
            self._command.sendto(packet, (self.host, self.command_port))
        except OSError as exc:
            raise DeviceError(f"motion capture: cannot reach {self.host}:{self.command_port}: {exc.strerror}") from None

    def _keepalive(self) -> None:
        while not self._stop.wait(self.keepalive_s):
            with contextlib.suppress(DeviceError):
                self._send(HEADER.pack(NAT_KEEPALIVE, 0))
                self.stats.keepalives += 1

    def stop(self) -> None:
        self._stop.set()
        for receiver in self._receivers:
            receiver.stop()
        self._receivers.clear()
        self._command = None

    def latest(self) -> PoseSample | None:
        return self.poses.latest()

    def drain(self) -> list[PoseSample]:
        """Every pose passed on since the last call (the newest 100,000 at most)."""
        return self.poses.drain()

    def stats_json(self) -> dict[str, Any]:
        clock = self.device_clock
        return {
            **asdict(self.stats),
            "rate_hz": self.stats.rate_hz(),
            "natnet_version": f"{self.version[0]}.{self.version[1]}",
            "server": self.server,
            "stamped_by": "motive"
            if self.stats.frames > self.stats.unstamped
            else "arrival"
            if self.stats.frames
            else None,
            "delivery_delay_ms": clock.delay_ms(),
            "clock_restarts": clock.restarts,
        }

    def feed(self, data: bytes, t: float) -> None:
        stats = self.stats
        if len(data) >= HEADER.size and HEADER.unpack_from(data)[0] == NAT_SERVERINFO:
            try:
                name, app, natnet = parse_server_info(data)
            except ValueError:
                stats.malformed += 1
                return
            self.server = {
                "name": name,
                "app_version": ".".join(map(str, app)),
                "natnet_version": ".".join(map(str, natnet)),
            }
            try:
                self.version = parse_version(f"{natnet[0]}.{natnet[1]}")
            except ValueError as exc:
                # Motive answered, in a version whose frames this parser cannot read (NatNet 2.x:
                # Motive 1.x): said so at start(), not taken for silence.
                self.unsupported = (
                    f"{exc} (Motive {self.server['app_version']} at {self.host}:{self.command_port}; "
                    "stream NatNet 3.0 or later: Motive 2.0+)"
                )
            self._info.set()
            return
        try:
            frame, bodies, stamp = parse_frame(data, self.version)
        except ValueError:
            stats.malformed += 1
            return
        if not next_frame(stats, self._last_frame, frame):
            return
        self._last_frame = frame
        received = t
        if stamp is None:
            stats.unstamped += 1  # a sender without the frame suffix: its arrival time it is
        else:
            t = self.device_clock.stamp(stamp, t)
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
            quat = np.array(quat_mul(quat_mul(_Q_Y_UP_TO_Z_UP, quat), quat_conj(_Q_Y_UP_TO_Z_UP)))
        self.poses.add(
            PoseSample(
                t=t, position_m=position, quaternion_xyzw=quat / np.linalg.norm(quat), seq=frame, received_t=received
            )
        )


# The board as motion capture must see it in a co-manipulation lab: carried or on its rest at
# hip height, about level. Outside these, the stream's up axis or units are wrong (a Y-up stream
# read as Z-up puts the board on its side; millimetres read as metres put it 800 m up).
BOARD_HEIGHT_RANGE_M = (0.2, 1.6)
BOARD_MAX_TILT_RAD = 0.35


def board_pose_problem(pose: PoseSample | None) -> str | None:
    """Why ``pose`` cannot be the board in this lab (its height and tilt), else None."""
    if pose is None:
        return "motion capture reports no pose of the board"
    z = float(pose.position_m[2])
    qx, qy = float(pose.quaternion_xyzw[0]), float(pose.quaternion_xyzw[1])
    # The board's own z axis in the world: the z of R(q)'s third column.
    up_z = 1.0 - 2.0 * (qx * qx + qy * qy)
    tilt = math.acos(max(-1.0, min(1.0, up_z)))
    low, high = BOARD_HEIGHT_RANGE_M
    if not low <= z <= high:
        return (
            f"motion capture puts the board at {z:.3f} m height (expected {low}-{high} m): check the stream's "
            "units and up axis ([hardware.mocap] up_axis)"
        )
    if tilt > BOARD_MAX_TILT_RAD:
        limit = math.degrees(BOARD_MAX_TILT_RAD)
        return (
            f"motion capture sees the board tilted {math.degrees(tilt):.0f} degrees from level (expected under "
            f"{limit:.0f}): check [hardware.mocap] up_axis and the rigid body in Motive"
        )
    return None
