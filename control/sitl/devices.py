"""The SITL lab's devices, speaking the real protocols on loopback.

* :class:`NetFTBox`: an ATI Net F/T box. RDT over UDP (start ``0x0002``, stop ``0x0000``, software
  bias ``0x0042``; 36-byte records ``>IIIiiiiii``: RDT sequence, F/T sequence, status, six counts),
  a new stream starting at sequence 1 on every start request, and ``netftapi2.xml`` over HTTP
  with the calibration and units. The box's unbiased zero offset is a few newtons, as a Mini45's is.
* :class:`NatNetServer`: Motive. NAT_CONNECT answered with NAT_SERVERINFO (its NatNet version),
  NAT_KEEPALIVE keeping a unicast client alive (dropped after ``client_timeout_s`` without one),
  frames in the 3.x layout or the 4.1 one (a byte count after each section's count), by unicast
  and by multicast on the loopback interface. Y-up, as Motive streams by default.
* :class:`CortexServer`: Motion Analysis Cortex (the SDK's streaming protocol): the board as a
  markerset, in millimetres, Z-up (``comanip sitl --mocap cortex``).
* :class:`RosbridgeServer`: rosbridge v2 over a websocket: ``advertise``, ``unadvertise``,
  ``subscribe``, ``unsubscribe``, ``publish``; a type it cannot load, a publish on a topic not
  advertised or a malformed message answer ``{"op": "status", "level": "error", ...}`` and the
  message is dropped, as rosbridge does. NaN is sent as ``null``.

Each has fault switches that :mod:`control.sitl.lab` sets.
"""

from __future__ import annotations

import contextlib
import json
import math
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import numpy as np

from control.backends.hardware import cortex
from control.backends.hardware.mocap import HEADER, NAT_CONNECT, NAT_FRAMEOFDATA, NAT_KEEPALIVE, NAT_SERVERINFO, RIGID_BODY, has_size_words
from control.backends.hardware.netft import CMD_SET_SOFTWARE_BIAS, CMD_START_REALTIME, CMD_STOP, RDT_HEADER, RECORD, REQUEST, SEQ_MODULUS
from control.geometry import quat_mul, quat_to_matrix

LOOPBACK = "127.0.0.1"
NETFT_XML = """<?xml version="1.0" encoding="utf-8"?>
<netft><prodname>SITL Net F/T ({name})</prodname><setcfgsel>0</setcfgsel><cfgcpf>{cpf}</cfgcpf><cfgcpt>{cpt}</cfgcpt><scfgfu>N</scfgfu><scfgtu>N-m</scfgtu><comrdtrate>{rate}</comrdtrate></netft>"""


class NetFTBox:
    """One Net F/T box. ``publish(wrench_sensor)`` sends one record to the streaming client."""

    def __init__(self, name: str, *, rng: np.random.Generator, rate_hz: float, cpf: float = 1_000_000.0, cpt: float = 1_000_000.0) -> None:
        self.name = name
        self.cpf, self.cpt = cpf, cpt
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.client: tuple[str, int] | None = None
        self.seq = 0
        self.ft_seq = 0
        self.zero_offset = np.concatenate([rng.normal(0.0, 4.0, 3), rng.normal(0.0, 0.08, 3)])
        self.bias = np.zeros(6)
        self.last_raw = np.zeros(6)
        self.lock = threading.Lock()
        self.silent = False
        self.ignore_starts = 0
        self.next_stream_seq = 0  # the sequence before a new stream's first record (0: it starts at 1)
        self.sent = 0
        self.requests: dict[str, int] = {"start": 0, "stop": 0, "bias": 0, "ignored": 0}
        self.running = True
        body = NETFT_XML.format(name=name, cpf=int(cpf), cpt=int(cpt), rate=int(rate_hz)).encode()

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                if self.path in ("/netftapi2.xml", "/netftapi2.xml?index=0"):  # one configuration, the active one
                    self.send_response(200)
                    self.send_header("Content-Type", "text/xml")
                    self.send_header("Content-Length", str(len(body)))
                    self.end_headers()
                    self.wfile.write(body)
                else:
                    self.send_response(404)
                    self.end_headers()

            def log_message(self, *args: Any) -> None:
                return None

        self.http = ThreadingHTTPServer((LOOPBACK, 0), Handler)
        self.http_port = self.http.server_address[1]
        self.threads = [threading.Thread(target=self._commands, name=f"sitl-netft-{name}", daemon=True), threading.Thread(target=self.http.serve_forever, name=f"sitl-netft-http-{name}", daemon=True)]
        for t in self.threads:
            t.start()

    def _commands(self) -> None:
        while self.running:
            try:
                data, addr = self.sock.recvfrom(64)
            except (TimeoutError, OSError):
                continue
            if len(data) != REQUEST.size:
                continue
            header, command, _count = REQUEST.unpack(data)
            if header != RDT_HEADER:
                continue
            with self.lock:
                if command == CMD_START_REALTIME:
                    self.requests["start"] += 1
                    if self.ignore_starts > 0:
                        self.ignore_starts -= 1
                        self.requests["ignored"] += 1
                        continue
                    self.client, self.seq = addr, self.next_stream_seq  # a stream starts at sequence 1
                    self.next_stream_seq = 0
                elif command == CMD_STOP:
                    self.requests["stop"] += 1
                    self.client = None
                elif command == CMD_SET_SOFTWARE_BIAS:
                    self.requests["bias"] += 1
                    self.bias = self.last_raw.copy()

    def publish(self, wrench: np.ndarray, status: int = 0) -> None:
        """One measured wrench (sensor frame, N and N·m) as a record to the streaming client."""
        raw = wrench + self.zero_offset
        with self.lock:
            self.last_raw = raw
            client = self.client
            if client is None or self.silent:
                return
            self.seq = (self.seq + 1) % SEQ_MODULUS
            self.ft_seq = (self.ft_seq + 1) % SEQ_MODULUS
            out = raw - self.bias
            seq, ft_seq = self.seq, self.ft_seq
        counts = [round(float(v) * self.cpf) for v in out[:3]] + [round(float(v) * self.cpt) for v in out[3:]]
        with contextlib.suppress(OSError, struct.error):
            self.sock.sendto(RECORD.pack(seq, ft_seq, status, *counts), client)
            self.sent += 1

    def jump_sequence(self, seq: int) -> None:
        """The next record carries ``seq + 1`` (to wrap the uint32, or to restart at 1)."""
        with self.lock:
            self.seq = seq % SEQ_MODULUS

    def stats(self) -> dict[str, Any]:
        with self.lock:
            return {"port": self.port, "streaming": self.client is not None, "seq": self.seq, "sent": self.sent, "silent": self.silent, **self.requests}

    def close(self) -> None:
        self.running = False
        self.http.shutdown()
        self.http.server_close()
        self.threads[0].join(timeout=1.0)
        self.sock.close()


def _zup_to_yup(position: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The lab's Z-up world as Motive's Y-up: the inverse of the client's conversion."""
    x, y, z = position
    c = math.sqrt(0.5)
    q_c = np.array([c, 0.0, 0.0, c])  # +90 deg about x
    q_ci = np.array([-c, 0.0, 0.0, c])

    return np.array([x, z, -y]), np.array(quat_mul(quat_mul(q_ci, quat), q_c))


# Motive's high-resolution clock (ticks per second), as its server info announces it.
HIGH_RES_CLOCK_HZ = 10_000_000


def natnet_frame(frame: int, bodies: list[tuple[int, np.ndarray, np.ndarray, bool]], version: tuple[int, int], timestamp_s: float) -> bytes:
    """A NAT_FRAMEOFDATA packet in the layout of NatNet ``version``, whole as Motive sends it: one
    marker set, one legacy marker, the rigid bodies, no skeletons (nor assets, 4.1+), a labeled
    marker per rigid body, no force plates or devices, then the suffix: timecode, the frame's
    ``timestamp_s`` on Motive's clock, its high-resolution stamps, (4.x) the precision
    timestamp, the parameters and the end-of-data tag."""
    sized = has_size_words(version)

    def section(count: int, payload: bytes) -> bytes:
        return struct.pack("<i", count) + (struct.pack("<i", len(payload)) if sized else b"") + payload

    markers = b"board\0" + struct.pack("<i", 2) + struct.pack("<6f", 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
    body = struct.pack("<i", frame) + section(1, markers) + section(1, struct.pack("<3f", 9.0, 9.0, 9.0))
    rigid = b"".join(RIGID_BODY.pack(bid, *pos, *quat, 0.0004, 1 if tracked else 0) for bid, pos, quat, tracked in bodies)
    body += section(len(bodies), rigid) + section(0, b"")  # skeletons
    if sized:
        body += section(0, b"")  # assets (NatNet 4.1+)
    labeled = b"".join(struct.pack("<i3ffhf", (bid << 16) | 1, *pos, 0.014, 0, 0.0002) for bid, pos, _quat, _tracked in bodies)
    body += section(len(bodies), labeled) + section(0, b"") + section(0, b"")  # labeled markers, force plates, devices
    ticks = int(timestamp_s * HIGH_RES_CLOCK_HZ)
    body += struct.pack("<IId", 0, 0, timestamp_s) + struct.pack("<QQQ", ticks, ticks + 20_000, ticks + 30_000)
    if version[0] >= 4:
        body += struct.pack("<II", int(timestamp_s), int((timestamp_s % 1.0) * 1e9))
    body += struct.pack("<hi", 0, 0)
    return HEADER.pack(NAT_FRAMEOFDATA, len(body)) + body


def server_info(version: tuple[int, int]) -> bytes:
    payload = b"comanip SITL Motive".ljust(256, b"\0") + bytes((3, 1, 0, 0)) + bytes((version[0], version[1], 0, 0))
    payload += struct.pack("<QHB4s", HIGH_RES_CLOCK_HZ, 1511, 1, socket.inet_aton("239.255.42.99"))
    return HEADER.pack(NAT_SERVERINFO, len(payload)) + payload


def _capture_sockets() -> tuple[socket.socket, int, socket.socket, int]:
    """A motion-capture server's sockets on loopback: its command socket and port, a socket that
    multicasts on the loopback interface, and a free port for the multicast data stream."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((LOOPBACK, 0))
    sock.settimeout(0.05)
    mcast = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mcast.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(LOOPBACK))
    mcast.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind((LOOPBACK, 0))
    data_port = probe.getsockname()[1]
    probe.close()
    return sock, sock.getsockname()[1], mcast, data_port


class NatNetServer:
    """Motive's NatNet streaming, unicast and multicast."""

    def __init__(self, *, version: tuple[int, int], rigid_body_id: int = 1, multicast_group: str = "239.255.42.99", client_timeout_s: float = 3.0) -> None:
        self.version = version
        self.rigid_body_id = rigid_body_id
        self.multicast_group = multicast_group
        self.client_timeout_s = client_timeout_s
        self.sock, self.port, self.mcast, self.data_port = _capture_sockets()
        self.clients: dict[tuple[str, int], float] = {}
        self.lock = threading.Lock()
        self.frame = 0
        self.untracked = False
        self.silent = False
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

    def publish(self, position: np.ndarray, quat: np.ndarray, timestamp_s: float) -> None:
        """One motion-capture frame of the board (Z-up world pose), taken at ``timestamp_s`` on
        Motive's clock, to every live client."""
        if self.silent:
            return
        with self.lock:
            self.frame += 1
            frame = self.frame
            now = time.monotonic()
            for addr in [a for a, seen in self.clients.items() if now - seen > self.client_timeout_s]:
                del self.clients[addr]  # no keep-alive: Motive stops streaming to it
            clients = list(self.clients)
        pos, q = _zup_to_yup(position, quat)
        packet = natnet_frame(frame, [(7, np.array([1.0, 1.0, 1.0]), np.array([0.0, 0.0, 0.0, 1.0]), True), (self.rigid_body_id, pos, q, not self.untracked)], self.version, timestamp_s)
        for addr in clients:
            with contextlib.suppress(OSError):
                self.sock.sendto(packet, addr)
        with contextlib.suppress(OSError):
            self.mcast.sendto(packet, (self.multicast_group, self.data_port))
        self.sent += 1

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


# The SITL board's Cortex markers: four on its top face, one corner set in so that the layout has
# no symmetry (the board frame, m).
CORTEX_BOARD_MARKERS = {"board_fl": (0.55, 0.25, 0.015), "board_rl": (-0.55, 0.25, 0.015), "board_rr": (-0.55, -0.25, 0.015), "board_fr": (0.35, -0.25, 0.015)}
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
        self.sock, self.port, self.mcast, self.multicast_port = _capture_sockets()  # (Cortex's own port, 1001, needs root)
        self.places = np.array(list(CORTEX_BOARD_MARKERS.values()))
        defs = cortex.BodyDefs((cortex.BodyDef("wand", ("tip", "end"), (("shaft", -1),), ("pitch", "yaw")), cortex.BodyDef(CORTEX_BOARD_BODY, tuple(CORTEX_BOARD_MARKERS))))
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
            self.latest = cortex.frame_packet(self.frame, [("wand", wand, 1, (12.5, -3.0)), (CORTEX_BOARD_BODY, board, 0, ())], delay_s=0.004, unidentified=1)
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
            return {"system": "cortex", "port": self.port, "multicast_port": self.multicast_port, "frame": self.frame, "sent": self.sent, "hellos": self.hellos, "requests": self.requests}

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


KNOWN_TYPES = {
    "baxter_core_msgs/JointCommand",
    "baxter_core_msgs/AssemblyState",
    "std_msgs/Float64",
    "std_msgs/Empty",
    "geometry_msgs/Twist",
    "nav_msgs/Odometry",
    "sensor_msgs/JointState",
}


def _nan_to_null(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, list):
        return [_nan_to_null(v) for v in value]
    if isinstance(value, dict):
        return {k: _nan_to_null(v) for k, v in value.items()}
    return value


# rosbridge_library's default queue for a publisher advertised without ``queue_size``.
ROSBRIDGE_DEFAULT_QUEUE = 100
STALLED_S = 0.01  # a message delivered this much past its time was held by a stall


@dataclass
class _Delivery:
    due: float
    topic: str
    msg: dict[str, Any]
    ws: Any = None  # a client's publish (None: a message from the robot to its subscribers)
    kind: str = ""
    ident: Any = None
    queued: bool = False  # held in its topic's publisher queue (a stall)
    dropped: bool = False


class RosbridgeServer:
    """A rosbridge v2 websocket. ``on_publish(topic, type, msg)`` receives every accepted publish
    and may return an error text (sent back as a status error); ``publish(topic, msg)`` goes to
    the subscribers of ``topic``.

    Every message, both ways, arrives ``latency_s`` late (``comanip sitl --ros-latency-ms``: an
    assumption, 1 ms, for rosbridge's JSON and a ROS hop on one machine). ``stall(seconds)`` holds
    every delivery that long (the robot's side of the link stalled); meanwhile a client's messages
    queue as rospy's publisher (the one rosbridge makes for each advertised topic) queues them:
    each topic keeps at most its advertised ``queue_size`` (rosbridge's default 100), the oldest
    dropped first, and what it kept is delivered at once, in order, when the stall ends."""

    def __init__(self, on_publish: Callable[[str, str, dict[str, Any]], str | None], *, latency_s: float = 0.001) -> None:
        from websockets.sync.server import serve

        self.on_publish = on_publish
        self.latency_s = latency_s
        self.refused: set[str] = set()
        self.lock = threading.Lock()
        self.connections: dict[Any, dict[str, Any]] = {}
        self.status_errors = 0
        self.received = 0
        self.latched: dict[str, str] = {}
        self.queue: deque[_Delivery] = deque()  # every message in flight, in order (one latency: due in order)
        self.pending: dict[tuple[int, str], deque[_Delivery]] = {}  # a client topic's undelivered publishes
        self.ready = threading.Condition(self.lock)
        self.stalled_until = 0.0
        self.dropped = 0
        self.delivered = 0
        self.burst = 0  # the most publishes of one topic delivered together after a stall
        self.held: dict[tuple[int, str], int] = {}
        self.server = serve(self._handle, LOOPBACK, 0, max_size=2**22)
        self.port = self.server.socket.getsockname()[1]
        self.url = f"ws://{LOOPBACK}:{self.port}"
        self.running = True
        self.thread = threading.Thread(target=self.server.serve_forever, name="sitl-rosbridge", daemon=True)
        self.thread.start()
        self.delivery = threading.Thread(target=self._deliver, name="sitl-rosbridge-delivery", daemon=True)
        self.delivery.start()

    def _enqueue(self, item: _Delivery, queue_size: int | None = None) -> None:
        with self.lock:
            self.queue.append(item)
            if item.ws is not None and time.monotonic() < self.stalled_until:
                # The robot's side is not taking messages: they wait in the publisher's queue.
                pending = self.pending.setdefault((id(item.ws), item.topic), deque())
                pending.append(item)
                item.queued = True
                while len(pending) > max(1, queue_size or ROSBRIDGE_DEFAULT_QUEUE):
                    pending.popleft().dropped = True  # rospy drops the oldest of a full queue
                    self.dropped += 1
            self.ready.notify()

    def _deliver(self) -> None:
        while self.running:
            with self.lock:
                now = time.monotonic()
                wait = max(self.queue[0].due - now, self.stalled_until - now) if self.queue else 0.05
                if wait > 0 or not self.queue:
                    self.ready.wait(min(wait, 0.05) if wait > 0 else 0.05)
                    continue
                item = self.queue.popleft()
                if item.ws is not None and not item.dropped:
                    key = (id(item.ws), item.topic)
                    pending = self.pending.get(key)
                    if item.queued and pending:
                        pending.popleft()  # the oldest live message of its topic's queue: this one
                    # Held past its time by a stall: it comes out with the rest of its topic's queue.
                    self.held[key] = self.held.get(key, 0) + 1 if now - item.due > STALLED_S else 0
                    self.burst = max(self.burst, self.held[key])
            if item.dropped:
                continue
            if item.ws is None:
                self._send_out(item.topic, item.msg)
                continue
            self.delivered += 1
            error = self.on_publish(item.topic, item.kind, item.msg)
            if error:
                self._status(item.ws, f"publish on {item.topic}: {error}", item.ident)
                continue
            state = self.connections.get(item.ws, {})
            if item.topic in state.get("latched", ()):
                self.latched[item.topic] = json.dumps({"op": "publish", "topic": item.topic, "msg": item.msg})
            self._send_out(item.topic, item.msg)  # as on a ROS topic: every subscriber, the publisher's own link too

    def stall(self, seconds: float) -> None:
        with self.lock:
            self.stalled_until = time.monotonic() + seconds

    def _status(self, ws: Any, message: str, ident: Any = None) -> None:
        self.status_errors += 1
        reply: dict[str, Any] = {"op": "status", "level": "error", "msg": message}
        if ident is not None:
            reply["id"] = ident
        with contextlib.suppress(Exception):
            ws.send(json.dumps(reply))

    def _handle(self, ws: Any) -> None:
        state: dict[str, Any] = {"advertised": {}, "subscribed": {}}
        with self.lock:
            self.connections[ws] = state
        try:
            for raw in ws:
                try:
                    m = json.loads(raw)
                except ValueError:
                    self._status(ws, "Unable to load JSON message")
                    continue
                if not isinstance(m, dict):
                    self._status(ws, "Received a message that is not a JSON object")
                    continue
                self.received += 1
                op, topic, ident = m.get("op"), m.get("topic"), m.get("id")
                kind = m.get("type")
                if op in ("advertise", "subscribe"):
                    if kind in self.refused or kind not in KNOWN_TYPES:
                        package = str(kind).split("/")[0]
                        self._status(ws, f"{op}: Unable to load the manifest for package {package}. Caused by: {package}", ident)
                        continue
                    state["advertised" if op == "advertise" else "subscribed"][topic] = kind
                    if op == "advertise":
                        size = m.get("queue_size")
                        state.setdefault("queue_size", {})[topic] = size if isinstance(size, int) and not isinstance(size, bool) and size > 0 else None
                    if op == "advertise" and m.get("latch"):
                        state.setdefault("latched", set()).add(topic)
                    if op == "subscribe" and topic in self.latched:
                        with contextlib.suppress(Exception):
                            ws.send(self.latched[topic])  # a latched topic's last message, as ROS gives a late subscriber
                elif op == "unadvertise":
                    state["advertised"].pop(topic, None)
                elif op == "unsubscribe":
                    state["subscribed"].pop(topic, None)
                elif op == "publish":
                    kind = state["advertised"].get(topic)
                    if kind is None:
                        self._status(ws, f"publish: Cannot infer topic type for topic {topic} as it is not yet advertised", ident)
                        continue
                    if kind in self.refused:
                        self._status(ws, f"publish: Unable to load the manifest for package {kind.split('/')[0]}", ident)
                        continue
                    msg = m.get("msg")
                    if not isinstance(msg, dict):
                        self._status(ws, f"publish on {topic}: msg must be an object", ident)
                        continue
                    item = _Delivery(time.monotonic() + self.latency_s, str(topic), msg, ws, kind, ident)
                    self._enqueue(item, state.get("queue_size", {}).get(topic))
                else:
                    self._status(ws, f"Unknown operation {op!r}", ident)
        except Exception:
            return
        finally:
            with self.lock:
                self.connections.pop(ws, None)
                for key in [k for k in self.pending if k[0] == id(ws)]:
                    del self.pending[key]
                    self.held.pop(key, None)

    def publish(self, topic: str, msg: dict[str, Any]) -> None:
        """A message from the robot to ``topic``'s subscribers (after the link's latency)."""
        self._enqueue(_Delivery(time.monotonic() + self.latency_s, topic, msg))

    def _send_out(self, topic: str, msg: dict[str, Any]) -> None:
        text: str | None = None
        with self.lock:
            targets = [ws for ws, state in self.connections.items() if topic in state["subscribed"]]
        for ws in targets:
            if text is None:
                text = json.dumps({"op": "publish", "topic": topic, "msg": _nan_to_null(msg)})
            with contextlib.suppress(Exception):
                ws.send(text)

    def drop_connections(self) -> int:
        with self.lock:
            conns = list(self.connections)
        for ws in conns:
            with contextlib.suppress(Exception):
                ws.close()
        return len(conns)

    def stats(self) -> dict[str, Any]:
        with self.lock:
            return {
                "port": self.port,
                "connections": len(self.connections),
                "received": self.received,
                "status_errors": self.status_errors,
                "refused_types": sorted(self.refused),
                "latency_ms": 1e3 * self.latency_s,
                "delivered": self.delivered,
                "dropped_from_queues": self.dropped,
                "largest_burst_after_stall": self.burst,
            }

    def close(self) -> None:
        self.running = False
        self.drop_connections()
        self.server.shutdown()
        self.thread.join(timeout=2.0)
