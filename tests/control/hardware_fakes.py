"""Fakes of the lab's real protocols on loopback: an ATI Net F/T box (RDT over UDP and its
netftapi2.xml over HTTP), an OptiTrack NatNet server, and a rosbridge websocket server that
checks every message's type and fields."""

from __future__ import annotations

import contextlib
import json
import math
import os
import socket
import struct
import threading
import time
from http.server import BaseHTTPRequestHandler, HTTPServer
from typing import Any

from control.backends.hardware.mocap import HEADER, NAT_CONNECT, NAT_FRAMEOFDATA, NAT_KEEPALIVE, NAT_SERVERINFO
from control.backends.hardware.netft import CMD_START_REALTIME, CMD_STOP, RDT_HEADER, RECORD, REQUEST

NETFT_XML = """<?xml version="1.0" encoding="utf-8"?>
<netft><prodname>Fake Net F/T</prodname>{sel}<cfgcpf>{cpf}</cfgcpf><cfgcpt>{cpt}</cfgcpt><scfgfu>{fu}</scfgfu><scfgtu>{tu}</scfgtu><comrdtrate>{rate}</comrdtrate></netft>"""


# The fakes stand for devices on machines of their own, which the control process cannot starve:
# where the OS permits it their streaming threads run at SCHED_FIFO above the control loop's 40
# (a 2-core box running the suite would otherwise let the loop's real-time threads silence them).
STREAM_PRIORITY = 45


class _Device:
    """What the fakes' streams share: their real-time scheduling, and the longest time a stream
    went without sending (``largest_send_gap_s``, reported with a failure)."""

    largest_send_gap_s = 0.0
    _last_send: float | None = None

    @staticmethod
    def _stream_scheduling() -> None:
        if hasattr(os, "sched_setscheduler"):
            with contextlib.suppress(PermissionError, OSError):
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(STREAM_PRIORITY))

    def _sent_now(self) -> None:
        now = time.perf_counter()
        if self._last_send is not None:
            self.largest_send_gap_s = max(self.largest_send_gap_s, now - self._last_send)
        self._last_send = now


class FakeNetFT(_Device):
    """Streams RDT records of a constant wrench (in counts) to whoever sends the start command.

    Faults to inject (by RDT sequence number): ``drop`` (never sent), ``swap`` (sent after the
    next one), ``bad_status`` (non-zero status word), ``garbage_after`` (a malformed datagram
    follows that record); ``silent`` stops all sending."""

    def __init__(
        self,
        *,
        wrench: tuple[float, ...] = (1.0, -2.0, 30.0, 0.1, -0.2, 0.05),
        cpf: float = 1_000_000,
        cpt: float = 1_000_000,
        force_unit: str = "N",
        torque_unit: str = "N-m",
        rate_hz: float = 1000.0,
        xml: str | None = None,
        configurations: list[tuple[float, float, str, str]] | None = None,
        active: int = 0,
    ) -> None:
        """``configurations``: the box's calibration configurations (cpf, cpt, force unit,
        torque unit) with ``active`` selected (``setcfgsel``); the unindexed netftapi2.xml
        describes configuration 0, as a box can; the stream is in the active one's counts."""
        self.wrench = wrench
        self.cpf, self.cpt = cpf, cpt
        self.rate_hz = rate_hz
        self.drop: set[int] = set()
        self.swap: set[int] = set()
        self.bad_status: set[int] = set()
        self.garbage_after: set[int] = set()
        self.silent = False
        self.commands: list[int] = []
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.client: tuple[str, int] | None = None
        self.streaming = False
        self.running = True
        self.seq = 0
        if configurations is None:
            body = (xml or NETFT_XML.format(sel="", cpf=cpf, cpt=cpt, fu=force_unit, tu=torque_unit, rate=int(rate_hz))).encode()
            pages = {"/netftapi2.xml": body}
        else:
            self.cpf, self.cpt = configurations[active][:2]
            sel = f"<setcfgsel>{active}</setcfgsel>"
            pages = {"/netftapi2.xml": NETFT_XML.format(sel=sel, cpf=configurations[0][0], cpt=configurations[0][1], fu=configurations[0][2], tu=configurations[0][3], rate=int(rate_hz)).encode()}
            for k, (c_f, c_t, fu, tu) in enumerate(configurations):
                pages[f"/netftapi2.xml?index={k}"] = NETFT_XML.format(sel=sel, cpf=c_f, cpt=c_t, fu=fu, tu=tu, rate=int(rate_hz)).encode()
        self.pages_read: list[str] = []
        box = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                page = pages.get(self.path)
                box.pages_read.append(self.path)
                if page is not None:
                    self.send_response(200)
                    self.send_header("Content-Type", "text/xml")
                    self.end_headers()
                    self.wfile.write(page)
                else:
                    self.send_response(404)
                    self.end_headers()

            def log_message(self, *args: Any) -> None:
                return None

        self.http = HTTPServer(("127.0.0.1", 0), Handler)
        self.http_port = self.http.server_address[1]
        self.threads = [threading.Thread(target=self._commands, daemon=True), threading.Thread(target=self._stream, daemon=True), threading.Thread(target=self.http.serve_forever, daemon=True)]
        for t in self.threads:
            t.start()

    def counts(self) -> list[int]:
        f, t = self.wrench[:3], self.wrench[3:]
        return [round(v * self.cpf) for v in f] + [round(v * self.cpt) for v in t]

    def record(self, seq: int) -> bytes:
        return RECORD.pack(seq, seq, 0x80000000 if seq in self.bad_status else 0, *self.counts())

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
            self.commands.append(command)
            if command == CMD_START_REALTIME:
                self.client, self.streaming = addr, True
            elif command == CMD_STOP:
                self.streaming = False

    def _stream(self) -> None:
        self._stream_scheduling()
        period = 1.0 / self.rate_hz
        held: bytes | None = None
        next_t = time.perf_counter()
        while self.running:
            next_t += period
            time.sleep(max(0.0, next_t - time.perf_counter()))
            if not self.streaming or self.silent or self.client is None:
                continue
            self.seq += 1
            seq = self.seq
            if seq in self.drop:
                continue
            packet = self.record(seq)
            try:
                if seq in self.swap:
                    held = packet
                    continue
                self.sock.sendto(packet, self.client)
                self._sent_now()
                if held is not None:
                    self.sock.sendto(held, self.client)
                    held = None
                if seq in self.garbage_after:
                    self.sock.sendto(b"\x12\x34garbage!", self.client)
            except OSError:
                continue

    def close(self) -> None:
        self.running = False
        self.http.shutdown()
        self.http.server_close()
        for t in self.threads[:2]:
            t.join(timeout=1.0)
        self.sock.close()


def natnet_frame(
    frame: int,
    bodies: list[tuple[int, tuple[float, float, float], tuple[float, float, float, float], bool]],
    *,
    marker_sets: int = 1,
    sized: bool = False,
    timestamp: float | None = None,
    major: int = 3,
    extras: bool = False,
) -> bytes:
    """A NAT_FRAMEOFDATA packet: NatNet 3.x, or 4.1+ (``sized``: a byte count after each count).
    With ``timestamp``, the whole frame as Motive sends it: skeletons, assets (4.1+), labeled
    markers, force plates, devices (``extras``: one skeleton of two bones, two labeled markers, a
    force plate and a device with channels) and the suffix carrying ``timestamp``; without it the
    packet ends after the skeletons' count."""

    def count(n: int, payload: bytes) -> bytes:
        return struct.pack("<i", n) + (struct.pack("<i", len(payload)) if sized else b"") + payload

    def rigid(body_id: int, pos: tuple[float, float, float], quat: tuple[float, float, float, float], tracked: bool) -> bytes:
        return struct.pack("<i7ffh", body_id, *pos, *quat, 0.0004, 1 if tracked else 0)

    sets = b"".join(f"set{k}".encode() + b"\0" + struct.pack("<i", 2) + struct.pack("<6f", 0.1, 0.2, 0.3, 0.4, 0.5, 0.6) for k in range(marker_sets))
    body = struct.pack("<i", frame) + count(marker_sets, sets) + count(1, struct.pack("<3f", 9.0, 9.0, 9.0))
    body += count(len(bodies), b"".join(rigid(*b) for b in bodies))
    if timestamp is None:
        body += count(0, b"")  # skeletons, then nothing
        return HEADER.pack(NAT_FRAMEOFDATA, len(body)) + body
    bone = rigid(99, (0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0), True)
    skeletons = struct.pack("<ii", 5, 2) + bone + bone if extras else b""
    body += count(1 if extras else 0, skeletons)
    if sized:
        body += count(0, b"")  # assets
    labeled = b"".join(struct.pack("<iffffhf", k, 0.1, 0.2, 0.3, 0.014, 0, 0.0001) for k in range(2)) if extras else b""
    body += count(2 if extras else 0, labeled)
    channels = struct.pack("<iii", 3, 2, 2) + struct.pack("<2f", 1.0, 2.0) + struct.pack("<i", 1) + struct.pack("<f", 3.0)  # id 3: 2 channels of 2 and 1 frames
    body += count(1 if extras else 0, channels if extras else b"")  # force plates
    body += count(1 if extras else 0, channels if extras else b"")  # devices
    body += struct.pack("<IId", 0x01020304, 0, timestamp) + struct.pack("<QQQ", 1, 2, 3)
    if major >= 4:
        body += struct.pack("<II", int(timestamp), 0)
    body += struct.pack("<hi", 0, 0)
    return HEADER.pack(NAT_FRAMEOFDATA, len(body)) + body


def natnet_server_info(major: int, minor: int) -> bytes:
    """NAT_SERVERINFO as Motive sends it: name[256], app version[4], NatNet version[4], ..."""
    payload = b"Motive".ljust(256, b"\0") + bytes((3, 1, 0, 0)) + bytes((major, minor, 0, 0)) + struct.pack("<QHB4s", 10_000_000, 1511, 1, bytes((239, 255, 42, 99)))
    return HEADER.pack(NAT_SERVERINFO, len(payload)) + payload


class FakeNatNet(_Device):
    """Motive's command port: a NAT_CONNECT starts a stream of frames to the client (Y-up), with
    the board (rigid body 1) turning slowly about the vertical; ``skip`` frame numbers are never
    sent, ``untracked`` ones report the body untracked, ``garbage`` ones are sent malformed. Each
    frame carries its timestamp (frame number / rate); ``burst`` > 1 holds frames back and sends
    them ``burst`` at a time, as a congested network or a busy sender delivers them."""

    def __init__(self, rate_hz: float = 240.0, version: tuple[int, int] = (3, 1), burst: int = 1) -> None:
        self.rate_hz = rate_hz
        self.version = version
        self.burst = burst
        self.keepalives = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.client: tuple[str, int] | None = None
        self.skip: set[int] = set()
        self.untracked: set[int] = set()
        self.garbage: set[int] = set()
        self.frame = 0
        self.running = True
        self.threads = [threading.Thread(target=self._commands, daemon=True), threading.Thread(target=self._stream, daemon=True)]
        for t in self.threads:
            t.start()

    def pose(self, frame: int) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
        yaw = 0.001 * frame  # about Motive's +Y (up)
        return (0.5, 0.85, -0.2), (0.0, math.sin(yaw / 2), 0.0, math.cos(yaw / 2))

    def _commands(self) -> None:
        while self.running:
            try:
                data, addr = self.sock.recvfrom(4096)
            except (TimeoutError, OSError):
                continue
            if len(data) >= HEADER.size and HEADER.unpack_from(data)[0] == NAT_CONNECT:
                self.client = addr
                self.sock.sendto(natnet_server_info(*self.version), addr)
            elif len(data) >= HEADER.size and HEADER.unpack_from(data)[0] == NAT_KEEPALIVE:
                self.keepalives += 1

    def _stream(self) -> None:
        self._stream_scheduling()
        period = 1.0 / self.rate_hz
        next_t = time.perf_counter()
        held: list[bytes] = []
        while self.running:
            next_t += period
            time.sleep(max(0.0, next_t - time.perf_counter()))
            if self.client is None:
                continue
            self.frame += 1
            f = self.frame
            if f in self.skip:
                continue
            pos, quat = self.pose(f)
            bodies = [(7, (1.0, 1.0, 1.0), (0.0, 0.0, 0.0, 1.0), True), (1, pos, quat, f not in self.untracked)]
            packet = natnet_frame(f, bodies, sized=self.version >= (4, 1), timestamp=f / self.rate_hz, major=self.version[0], extras=f % 2 == 0)
            if f in self.garbage:
                packet = packet[:-9]
            held.append(packet)
            if len(held) < self.burst:
                continue
            for one in held:
                try:
                    self.sock.sendto(one, self.client)
                except OSError:
                    continue
            self._sent_now()
            held.clear()

    def close(self) -> None:
        self.running = False
        for t in self.threads:
            t.join(timeout=1.0)
        self.sock.close()


JOINTS = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
TYPES = {"baxter_core_msgs/JointCommand", "std_msgs/Float64", "geometry_msgs/Twist", "sensor_msgs/JointState", "baxter_core_msgs/AssemblyState"}


class FakeRosbridge:
    """A rosbridge v2 server: publishes ``/robot/joint_states`` (sensor_msgs/JointState, 14 arm
    joints plus the head) at 100 Hz to subscribers and checks what clients send: every publish
    on an advertised topic of a known type, with that type's fields (``errors`` lists any
    violation). ``received[topic]`` holds (time, msg) of every publish."""

    def __init__(self, joint_rate_hz: float = 100.0) -> None:
        from websockets.sync.server import serve

        self.joint_rate_hz = joint_rate_hz
        self.errors: list[str] = []
        self.received: dict[str, list[tuple[float, dict[str, Any]]]] = {}
        self.advertised: dict[str, str] = {}
        self.advertise_ops: dict[str, dict[str, Any]] = {}
        self.subscribed: set[str] = set()
        self.connections: list[Any] = []
        self.lock = threading.Lock()
        self.server = serve(self._handle, "127.0.0.1", 0)
        self.port = self.server.socket.getsockname()[1]
        self.url = f"ws://127.0.0.1:{self.port}"
        self.running = True
        self.echo = True  # False: a publish never reaches the topic's subscribers
        # Baxter's /robot/state (baxter_core_msgs/AssemblyState) at 20 Hz; None: not published.
        self.robot_state: dict[str, Any] | None = {"enabled": True, "stopped": False, "error": False, "estop_button": 0, "estop_source": 0}
        self.threads = [threading.Thread(target=self.server.serve_forever, daemon=True), threading.Thread(target=self._publish_joints, daemon=True)]
        for t in self.threads:
            t.start()

    def _check(self, topic: str, msg: dict[str, Any]) -> None:
        kind = self.advertised.get(topic)
        if kind is None:
            self.errors.append(f"publish on {topic} before advertising it")
            return
        if kind == "baxter_core_msgs/JointCommand":
            side = topic.split("/")[3]
            if msg.get("mode") not in (1, 3):
                self.errors.append(f"{topic}: mode {msg.get('mode')!r}, expected TORQUE_MODE (3) or POSITION_MODE (1)")
            command, names = msg.get("command"), msg.get("names")
            if not (isinstance(command, list) and len(command) == 7 and all(isinstance(v, float) and math.isfinite(v) for v in command)):
                self.errors.append(f"{topic}: command must be 7 finite floats, got {command!r}")
            if names != [f"{side}_{j}" for j in JOINTS]:
                self.errors.append(f"{topic}: names {names!r}")
        elif kind == "geometry_msgs/Twist":
            for part in ("linear", "angular"):
                vec = msg.get(part)
                if not (isinstance(vec, dict) and set(vec) == {"x", "y", "z"} and all(isinstance(v, float) for v in vec.values())):
                    self.errors.append(f"{topic}: {part} must be {{x, y, z}} floats, got {vec!r}")
        elif kind == "std_msgs/Float64" and (set(msg) != {"data"} or not isinstance(msg["data"], float)):
            self.errors.append(f"{topic}: Float64 needs {{data: float}}, got {msg!r}")

    def _handle(self, ws: Any) -> None:
        with self.lock:
            self.connections.append(ws)
        try:
            for raw in ws:
                try:
                    m = json.loads(raw)
                except ValueError:
                    self.errors.append(f"not JSON: {raw!r}")
                    continue
                op, topic = m.get("op"), m.get("topic")
                if op == "advertise":
                    self.advertise_ops[topic] = m
                    if m.get("type") not in TYPES:
                        self.errors.append(f"advertise {topic} with unknown type {m.get('type')!r}")
                    self.advertised[topic] = m.get("type")
                elif op == "subscribe":
                    if topic == "/robot/joint_states" and m.get("type") != "sensor_msgs/JointState":
                        self.errors.append(f"subscribe {topic} with type {m.get('type')!r}")
                    self.subscribed.add(topic)
                elif op == "publish":
                    self._check(topic, m.get("msg") or {})
                    self.received.setdefault(topic, []).append((time.monotonic(), m.get("msg") or {}))
                    if topic in self.subscribed and self.echo:  # as on a ROS topic: subscribers get it
                        with self.lock:
                            conns = list(self.connections)
                        for conn in conns:
                            with contextlib.suppress(Exception):
                                conn.send(json.dumps({"op": "publish", "topic": topic, "msg": m.get("msg") or {}}))
                else:
                    self.errors.append(f"unexpected op {op!r}")
        except Exception:
            return
        finally:
            with self.lock:
                if ws in self.connections:
                    self.connections.remove(ws)

    def _publish_joints(self) -> None:
        names = [f"{side}_{j}" for side in ("left", "right") for j in JOINTS] + ["head_pan"]
        n = 0
        while self.running:
            time.sleep(1.0 / self.joint_rate_hz)
            if "/robot/joint_states" not in self.subscribed:
                continue
            n += 1
            msg = {"name": names, "position": [0.01 * math.sin(0.01 * n)] * len(names), "velocity": [0.0] * len(names), "effort": [0.5] * len(names)}
            texts = [json.dumps({"op": "publish", "topic": "/robot/joint_states", "msg": msg})]
            state = self.robot_state
            if state is not None and n % max(1, round(self.joint_rate_hz / 20.0)) == 0:
                texts.append(json.dumps({"op": "publish", "topic": "/robot/state", "msg": state}))
            with self.lock:
                conns = list(self.connections)
            for ws in conns:
                for text in texts:
                    try:
                        ws.send(text)
                    except Exception:
                        break

    def drop_connections(self) -> None:
        """The robot's network goes away: close every client connection."""
        with self.lock:
            conns = list(self.connections)
        for ws in conns:
            try:
                ws.close()
            except Exception:
                continue

    def rate(self, topic: str) -> float:
        times = [t for t, _ in self.received.get(topic, [])]
        return (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 and times[-1] > times[0] else 0.0

    def close(self) -> None:
        self.running = False
        self.drop_connections()
        self.server.shutdown()
        for t in self.threads:
            t.join(timeout=2.0)
