"""Motion Analysis Cortex: the paper's motion capture (200 Hz), read from the Cortex SDK's
streaming protocol in pure Python.

The protocol (as Motion Analysis' SDK and its published reference client speak it; written here
from that description, not from their code): UDP datagrams of a little-endian ``uint16``
command and ``uint16`` payload length, then the payload. A client introduces itself to Cortex's
request port (1510) with HELLO (command 0, a 128-byte name and 4 version bytes) and Cortex answers
HERE_I_AM (2) in the same layout. REQUEST_BODYDEFS (10) is answered with BODYDEFS (11): the
bodies (markersets) Cortex tracks, each a name, its marker names, its segments (name, parent)
and its degrees of freedom, then the analog channels and the number of force plates. Frames
(FRAME_OF_DATA, 13) are multicast to 225.1.1.1:1001, joined on the lab's interface, and sent to a
client that asks with REQUEST_FRAME (12). A frame holds Cortex's frame number, then per body its
name, its markers (``float32`` x y z each, in millimetres; 9999999 marks a marker not seen), its
segments (seven ``float64`` each), its degrees of freedom, then the unidentified markers, the
analog and force-plate samples, a 4-byte tag and the camera-to-send delay (``float32`` seconds).

The board is a markerset (``body``) whose markers' places on the board are configured
(``markers``, the board frame, metres): each frame's pose of the board is the least-squares rigid
fit (Kabsch) of the markers seen (three at least, not in a line) to those places. A fit whose RMS
residual exceeds ``max_fit_residual_m`` (a marker swapped or knocked) is not passed on, nor a
frame with fewer than three markers: the board's last pose grows old and the safety layer's
stale rule stops the trial. Cortex is Z-up in millimetres by default (``up_axis``, ``units``).

Cortex's frames carry no clock of their own: each pose is stamped by its frame number at the
configured ``frame_rate_hz`` (Cortex's capture rate) and by its arrival less the camera-to-send
delay Cortex reports, carried onto this computer's clock by
:class:`~control.backends.hardware.udp.DeviceClock`. A ``frame_rate_hz`` that is not Cortex's
shows in ``hardware check`` as a measured ``rate_hz`` apart from it. The degrees of freedom are
``float64`` in the SDK's header; a sender that packs them as ``float32`` (the reference client's
test server does) is recognised from the first frame whose layout reads only so.
"""

from __future__ import annotations

import math
import socket
import struct
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from control.backends.hardware.mocap import Y_UP_TO_Z_UP, MocapStats, PoseHistory, next_frame
from control.backends.hardware.netft import DeviceError
from control.backends.hardware.udp import DeviceClock, Receiver
from control.geometry import matrix_to_quat
from control.types import PoseSample

HELLO = 0
HERE_I_AM = 2
COMMENT = 3
REQUEST_BODYDEFS = 10
BODYDEFS = 11
REQUEST_FRAME = 12
FRAME_OF_DATA = 13
REQUEST_PORT = 1510
MULTICAST_GROUP = "225.1.1.1"
MULTICAST_PORT = 1001
HEADER = struct.Struct("<HH")
ME = struct.Struct("<128s4B")  # HELLO and HERE_I_AM: a name and a version (module, major, minor, bugfix)
EMPTY = 9999999.0  # a marker Cortex did not see
MAX_BODIES = 100
MAX_ITEMS = 100_000  # markers, segments, channels, samples: more is a malformed packet
SEGMENT_BYTES = 7 * 8  # x y z, three angles, length (float64)
FORCE_BYTES = 7 * 4  # x y z, fx fy fz, mz (float32)
UNITS_M = {"mm": 0.001, "m": 1.0}
CLIENT_VERSION = (1, 0, 0, 0)


@dataclass(frozen=True)
class BodyDef:
    name: str
    markers: tuple[str, ...]
    segments: tuple[tuple[str, int], ...] = ()
    dofs: tuple[str, ...] = ()


@dataclass(frozen=True)
class BodyDefs:
    bodies: tuple[BodyDef, ...]
    analog_channels: tuple[str, ...] = ()
    force_plates: int = 0


@dataclass(frozen=True)
class Frame:
    number: int
    markers: dict[str, np.ndarray]  # body name -> (n, 3) in the stream's units, NaN where not seen
    delay_s: float | None  # camera to send, as Cortex reports it
    dofs: int = 0  # degrees of freedom over all bodies


class _Reader:
    """A cursor over one payload; every read past its end is a ``ValueError``."""

    def __init__(self, data: bytes, offset: int = 0) -> None:
        self.data = data
        self.pos = offset

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise ValueError("the packet ends inside a section")
        out = self.data[self.pos : self.pos + n]
        self.pos += n
        return out

    def count(self, limit: int = MAX_ITEMS) -> int:
        (n,) = struct.unpack("<i", self.take(4))
        if not 0 <= n <= limit:
            raise ValueError(f"a count of {n}")
        return int(n)

    def text(self) -> str:
        end = self.data.find(b"\0", self.pos)
        if end < 0:
            raise ValueError("a name without its terminating zero")
        out = self.data[self.pos : end].decode(errors="replace")
        self.pos = end + 1
        return out

    def remaining(self) -> int:
        return len(self.data) - self.pos


def _payload(data: bytes, command: int) -> bytes:
    if len(data) < HEADER.size:
        raise ValueError("shorter than a Cortex header")
    got, size = HEADER.unpack_from(data, 0)
    if got != command:
        raise ValueError(f"command {got}, not {command}")
    if size != len(data) - HEADER.size:
        raise ValueError(f"header says {size} bytes, the packet has {len(data) - HEADER.size}")
    return data[HEADER.size :]


def packet(command: int, payload: bytes = b"") -> bytes:
    if len(payload) > 0xFFFF:
        raise ValueError("a Cortex payload holds 65,535 bytes at most")
    return HEADER.pack(command, len(payload)) + payload


def me_packet(command: int, name: str, version: Sequence[int] = CLIENT_VERSION) -> bytes:
    """HELLO or HERE_I_AM: ``name`` and a 4-byte version."""
    return packet(command, ME.pack(name.encode()[:127], *version))


def parse_me(data: bytes) -> tuple[str, tuple[int, int, int, int]]:
    payload = _payload(data, HERE_I_AM)
    if len(payload) < ME.size:
        raise ValueError("shorter than HERE_I_AM")
    name, *version = ME.unpack_from(payload)
    return name.split(b"\0", 1)[0].decode(errors="replace"), (version[0], version[1], version[2], version[3])


def parse_body_defs(data: bytes) -> BodyDefs:
    """BODYDEFS: the bodies, analog channel names and force plates. Raises ``ValueError``."""
    r = _Reader(_payload(data, BODYDEFS))
    bodies = []
    for _ in range(r.count(MAX_BODIES)):
        name = r.text()
        markers = tuple(r.text() for _ in range(r.count()))
        segments = []
        for _ in range(r.count()):
            segment = r.text()
            (parent,) = struct.unpack("<i", r.take(4))
            segments.append((segment, int(parent)))
        dofs = tuple(r.text() for _ in range(r.count()))
        bodies.append(BodyDef(name, markers, tuple(segments), dofs))
    channels = tuple(r.text() for _ in range(r.count()))
    plates = r.count()
    return BodyDefs(tuple(bodies), channels, plates)


def parse_frame(data: bytes, dof_bytes: int = 8) -> Frame:
    """FRAME_OF_DATA with degrees of freedom ``dof_bytes`` wide (8: the SDK's ``double``; 4: a
    sender that packs ``float``). Raises ``ValueError`` on a packet that does not read so."""
    r = _Reader(_payload(data, FRAME_OF_DATA))
    (number,) = struct.unpack("<i", r.take(4))
    markers: dict[str, np.ndarray] = {}
    dofs = 0
    for _ in range(r.count(MAX_BODIES)):
        name = r.text()
        n = r.count()
        xyz = np.frombuffer(r.take(12 * n), dtype="<f4").reshape(n, 3).astype(float)
        xyz[xyz[:, 0] == EMPTY] = np.nan
        r.take(SEGMENT_BYTES * r.count())
        n_dofs = r.count()
        r.take(dof_bytes * n_dofs)
        dofs += n_dofs
        markers[name] = xyz
    r.take(12 * r.count())  # unidentified markers
    channels, samples = r.count(), r.count()
    r.take(2 * channels * samples)  # analog samples (int16)
    plates, force_samples = r.count(), r.count()
    r.take(FORCE_BYTES * plates * force_samples)
    delay: float | None = None
    if r.remaining() >= 8:
        r.take(4)  # the tag
        (value,) = struct.unpack("<f", r.take(4))
        delay = float(value) if math.isfinite(value) and 0.0 <= value < 1.0 else None
    return Frame(int(number), markers, delay, dofs)


def body_defs_packet(defs: BodyDefs) -> bytes:
    """BODYDEFS for ``defs`` (the SITL lab's Cortex and the tests)."""
    out = [struct.pack("<i", len(defs.bodies))]

    def text(value: str) -> bytes:
        return value.encode() + b"\0"

    for body in defs.bodies:
        out += [text(body.name), struct.pack("<i", len(body.markers)), *map(text, body.markers)]
        out += [struct.pack("<i", len(body.segments))] + [
            text(s) + struct.pack("<i", parent) for s, parent in body.segments
        ]
        out += [struct.pack("<i", len(body.dofs)), *map(text, body.dofs)]
    out += [
        struct.pack("<i", len(defs.analog_channels)),
        *map(text, defs.analog_channels),
        struct.pack("<i", defs.force_plates),
    ]
    return packet(BODYDEFS, b"".join(out))


def frame_packet(
    number: int,
    bodies: Sequence[tuple[str, np.ndarray, int, Sequence[float]]],
    *,
    delay_s: float = 0.0,
    unidentified: int = 0,
    dof_bytes: int = 8,
) -> bytes:
    """FRAME_OF_DATA: ``bodies`` as ``(name, markers (n, 3) with NaN for unseen, segments, dofs)``,
    ``unidentified`` stray markers, no analog or force-plate samples, then the tag and
    ``delay_s`` (the SITL lab's Cortex and the tests)."""
    out = [struct.pack("<ii", number, len(bodies))]
    for name, xyz, segments, dofs in bodies:
        pts = np.where(np.isnan(xyz), EMPTY, xyz).astype("<f4")
        out += [name.encode() + b"\0", struct.pack("<i", len(pts)), pts.tobytes()]
        out += [struct.pack("<i", segments), bytes(SEGMENT_BYTES * segments)]
        out += [struct.pack("<i", len(dofs)), np.asarray(dofs, dtype="<f8" if dof_bytes == 8 else "<f4").tobytes()]
    out += [struct.pack("<i", unidentified), np.full(3 * unidentified, 123.0, dtype="<f4").tobytes()]
    out += [struct.pack("<iiii", 0, 0, 0, 0), struct.pack("<if", 0, delay_s)]
    return packet(FRAME_OF_DATA, b"".join(out))


def fit_pose(model: np.ndarray, measured: np.ndarray) -> tuple[np.ndarray, np.ndarray, float] | None:
    """The rigid motion ``(R, t)`` that best carries ``model`` points onto ``measured`` ones
    (least squares, Kabsch), and the RMS residual; None for fewer than three points or points
    in a line."""
    if len(model) < 3:
        return None
    cm, cx = model.mean(axis=0), measured.mean(axis=0)
    a, b = model - cm, measured - cx
    u, s, vt = np.linalg.svd(a.T @ b)
    if s[1] < 1e-9 * max(s[0], 1e-12):
        return None  # collinear: the rotation about their line is not seen
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    t = cx - rot @ cm
    rms = float(np.sqrt(np.mean(np.sum((model @ rot.T + t - measured) ** 2, axis=1))))
    return rot, t, rms


@dataclass
class CortexStats(MocapStats):
    poor_fit: int = 0  # frames whose marker fit's residual was beyond the limit
    bodydefs: int = 0


def board_markers(markers: Mapping[str, Sequence[float]]) -> dict[str, tuple[float, float, float]]:
    """``markers`` (name -> [x, y, z] on the board, m) checked: three at least, not in a line.

    Raises:
        ValueError: naming what is wrong.
    """
    out: dict[str, tuple[float, float, float]] = {}
    for name, point in markers.items():
        values = list(point) if isinstance(point, list | tuple) else []
        if len(values) != 3 or not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
            raise ValueError(f"marker {name!r} must be [x, y, z] in metres on the board, got {point!r}")
        out[str(name)] = (float(values[0]), float(values[1]), float(values[2]))
    pts = np.array(list(out.values())) if out else np.zeros((0, 3))
    if len(pts) < 3 or fit_pose(pts, pts) is None:
        raise ValueError("the board needs three markers at least, not in a line, for its pose")
    return out


@dataclass
class CortexClient:
    """The board's pose from Cortex: a markerset ``body`` fitted to its ``markers``' places.

    Args:
        host: Cortex's computer; request_port: its SDK request port.
        body: the board's markerset, by its name in Cortex.
        markers: marker name -> its place on the board (board frame, m).
        multicast_group, multicast_port: where Cortex multicasts frames.
        interface: this computer's address on the lab's network (the multicast join, and the
            address requests are sent from); ``0.0.0.0`` lets the system choose.
        units: ``mm`` (Cortex's) or ``m``; up_axis: ``z`` (Cortex's) or ``y``.
        frame_rate_hz: Cortex's capture rate (each frame's time is its number over it).
        max_fit_residual_m: a marker fit worse than this (RMS) is not a pose of the board.
    """

    host: str
    body: str
    markers: Mapping[str, Sequence[float]]
    request_port: int = REQUEST_PORT
    multicast_group: str = MULTICAST_GROUP
    multicast_port: int = MULTICAST_PORT
    interface: str = "0.0.0.0"
    units: str = "mm"
    up_axis: str = "z"
    frame_rate_hz: float = 200.0
    max_fit_residual_m: float = 0.005
    connect_attempts: int = 10
    connect_wait_s: float = 0.2
    clock: Callable[[], float] = time.monotonic
    stats: CortexStats = field(default_factory=CortexStats)

    def __post_init__(self) -> None:
        if self.units not in UNITS_M:
            raise DeviceError(f"units must be one of {', '.join(UNITS_M)}, not {self.units!r}")
        if self.up_axis not in ("y", "z"):
            raise DeviceError(f"up_axis must be 'y' or 'z', not {self.up_axis!r}")
        if not self.frame_rate_hz > 0:
            raise DeviceError(f"frame_rate_hz must be > 0, got {self.frame_rate_hz}")
        try:
            self.model = board_markers(self.markers)
        except ValueError as exc:
            raise DeviceError(f"motion capture: {exc}") from None
        self.server: dict[str, Any] = {}
        self.defs: BodyDefs | None = None
        self.dof_bytes: int | None = None
        self._index: np.ndarray | None = None  # the configured markers' places in the body's marker list
        self._places = np.array(list(self.model.values()))
        self._scale = UNITS_M[self.units]
        self._receivers: list[Receiver] = []
        self.poses = PoseHistory()
        self._last_frame: int | None = None
        self._found = threading.Event()
        self._defined = threading.Event()
        self._request: socket.socket | None = None
        self.device_clock = DeviceClock()

    def start(self) -> None:
        """Find Cortex, read its body definitions, check the board's markerset, then stream.

        Raises:
            DeviceError: Cortex does not answer, or tracks no such body or markers.
        """
        request = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        request.settimeout(0.1)
        try:
            request.bind((self.interface, 0))
        except OSError as exc:
            request.close()
            raise DeviceError(f"motion capture: cannot use interface {self.interface!r}: {exc.strerror}") from None
        self._request = request
        self._receivers.append(Receiver(request, self.feed, self.clock, "cortex-request"))
        data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        data.settimeout(0.1)
        data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            data.bind(("", self.multicast_port))
            data.setsockopt(
                socket.IPPROTO_IP,
                socket.IP_ADD_MEMBERSHIP,
                socket.inet_aton(self.multicast_group) + socket.inet_aton(self.interface),
            )
        except OSError as exc:
            data.close()
            self.stop()
            raise DeviceError(
                f"motion capture: cannot join {self.multicast_group}:{self.multicast_port} on interface "
                f"{self.interface}: {exc.strerror}"
            ) from None
        self._receivers.append(Receiver(data, self.feed, self.clock, "cortex-data"))
        where = f"Cortex at {self.host}:{self.request_port}"
        if not self._ask(me_packet(HELLO, "comanip"), self._found):
            self.stop()
            raise DeviceError(f"{where} did not answer {self.connect_attempts} hello requests")
        if not self._ask(packet(REQUEST_BODYDEFS), self._defined):
            self.stop()
            raise DeviceError(f"{where} did not send its body definitions ({self.connect_attempts} requests)")
        problem = self._check_defs()
        if problem is not None:
            self.stop()
            raise DeviceError(f"motion capture: {where} {problem}")

    def _ask(self, request: bytes, answered: threading.Event) -> bool:
        for _ in range(max(1, self.connect_attempts)):
            self._send(request)
            if answered.wait(self.connect_wait_s):
                return True
        return False

    def _check_defs(self) -> str | None:
        defs = self.defs
        assert defs is not None
        names = [b.name for b in defs.bodies]
        if self.body not in names:
            return f"tracks no body {self.body!r} (it tracks: {', '.join(names) or 'none'})"
        body = defs.bodies[names.index(self.body)]
        missing = [m for m in self.model if m not in body.markers]
        if missing:
            return (
                f"has no marker {', '.join(map(repr, missing))} in body {self.body!r} (its markers: "
                f"{', '.join(body.markers)})"
            )
        self._index = np.array([body.markers.index(m) for m in self.model])
        return None

    def _send(self, data: bytes) -> None:
        if self._request is None:
            return
        try:
            self._request.sendto(data, (self.host, self.request_port))
        except OSError as exc:
            raise DeviceError(f"motion capture: cannot reach {self.host}:{self.request_port}: {exc.strerror}") from None

    def stop(self) -> None:
        for receiver in self._receivers:
            receiver.stop()
        self._receivers.clear()
        self._request = None

    def latest(self) -> PoseSample | None:
        return self.poses.latest()

    def drain(self) -> list[PoseSample]:
        """Every pose passed on since the last call (the newest 100,000 at most)."""
        return self.poses.drain()

    def stats_json(self) -> dict[str, Any]:
        return {
            **asdict(self.stats),
            "rate_hz": self.stats.rate_hz(),
            "system": "cortex",
            "frame_rate_hz": self.frame_rate_hz,
            "server": self.server,
            "dof_bytes": self.dof_bytes,
            "stamped_by": "cortex-frames" if self.stats.frames else None,
            "delivery_delay_ms": self.device_clock.delay_ms(),
            "clock_restarts": self.device_clock.restarts,
        }

    def feed(self, data: bytes, t: float) -> None:
        if len(data) < HEADER.size:
            self.stats.malformed += 1
            return
        command = HEADER.unpack_from(data)[0]
        try:
            if command == HERE_I_AM:
                name, version = parse_me(data)
                self.server = {"name": name, "version": ".".join(map(str, version))}
                self._found.set()
            elif command == BODYDEFS:
                self.defs = parse_body_defs(data)
                self.stats.bodydefs += 1
                self._defined.set()
            elif command == FRAME_OF_DATA:
                self._frame(data, t)
        except ValueError:
            self.stats.malformed += 1

    def _read_frame(self, data: bytes) -> Frame:
        if self.dof_bytes is not None:
            return parse_frame(data, self.dof_bytes)
        try:
            frame, width = parse_frame(data, 8), 8
        except ValueError:
            frame, width = parse_frame(data, 4), 4
        if frame.dofs:  # learned from the first frame with degrees of freedom to tell by
            self.dof_bytes = width
        return frame

    def _frame(self, data: bytes, t: float) -> None:
        stats = self.stats
        frame = self._read_frame(data)
        if not next_frame(stats, self._last_frame, frame.number):
            return
        self._last_frame = frame.number
        received = t
        captured = t - (frame.delay_s or 0.0)
        t = self.device_clock.stamp(frame.number / self.frame_rate_hz, captured)
        stats.frames += 1
        stats.first_t = t if stats.first_t is None else stats.first_t
        stats.last_t = t
        xyz = frame.markers.get(self.body)
        index = self._index
        if xyz is None or index is None or len(xyz) <= int(index.max()):
            stats.missing_body += 1
            return
        points = xyz[index] * self._scale
        if self.up_axis == "y":
            points = points @ Y_UP_TO_Z_UP.T
        seen = np.all(np.isfinite(points), axis=1)
        fit = fit_pose(self._places[seen], points[seen])
        if fit is None:
            stats.untracked += 1
            return
        rot, position, rms = fit
        if rms > self.max_fit_residual_m:
            stats.poor_fit += 1
            return
        self.poses.add(
            PoseSample(
                t=t, position_m=position, quaternion_xyzw=matrix_to_quat(rot), seq=frame.number, received_t=received
            )
        )
