"""Baxter's arms and the mecanum base through rosbridge (the rosbridge v2 JSON protocol over a
websocket).

A small client of our own on ``websockets`` rather than ``roslibpy``: the protocol is a handful
of JSON operations (``advertise``, ``publish``, ``subscribe``), and roslibpy's Twisted reactor
cannot be restarted within one process, which a supervised control process and its tests need.

Baxter (the Baxter SDK's topics): joint states in from ``/robot/joint_states``
(``sensor_msgs/JointState``); joint torques out on ``/robot/limb/<side>/joint_command``
(``baxter_core_msgs/JointCommand``, ``mode = 3``, TORQUE_MODE) at the loop's rate, with
``/robot/limb/<side>/joint_command_timeout`` (``std_msgs/Float64``) set so that the arms stop
being driven when commands stop. Gravity: in torque mode the SDK adds its gravity compensation
to the commanded torques; comanip leaves that on and sends only the impedance torques (publish to
``/robot/limb/<side>/suppress_gravity_compensation`` to turn it off, which comanip never does).
The base: ``geometry_msgs/Twist`` on a configurable topic (``/cmd_vel`` by default).
Losing the connection stops the loop: the backend reports it and the safety layer stops.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from control.backends.hardware.netft import DeviceError

TORQUE_MODE = 3
JOINTS = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")


class RosbridgeClient:
    """One websocket to rosbridge; callbacks run on its receive thread."""

    def __init__(self, url: str, *, timeout_s: float = 3.0) -> None:
        self.url = url
        self.timeout_s = timeout_s
        self._ws: Any = None
        self._handlers: dict[str, list[Callable[[dict[str, Any]], None]]] = {}
        self._thread: threading.Thread | None = None
        self._send_lock = threading.Lock()
        self.connected = False
        self.lost_reason: str | None = None
        self.sent = 0
        self.received = 0
        self._ids = 0

    def connect(self) -> None:
        from websockets.sync.client import connect

        try:
            self._ws = connect(self.url, open_timeout=self.timeout_s, close_timeout=1.0, max_size=2**22)
        except (OSError, TimeoutError) as exc:
            raise DeviceError(f"cannot reach rosbridge at {self.url}: {exc}") from None
        except Exception as exc:  # websockets' handshake errors
            raise DeviceError(f"rosbridge at {self.url} refused the connection: {exc}") from None
        self.connected = True
        self.lost_reason = None
        self._thread = threading.Thread(target=self._receive, name="rosbridge", daemon=True)
        self._thread.start()

    def _receive(self) -> None:
        ws = self._ws
        try:
            for raw in ws:
                try:
                    message = json.loads(raw)
                except (TypeError, ValueError):
                    continue
                self.received += 1
                if message.get("op") == "publish":
                    for handler in self._handlers.get(str(message.get("topic")), []):
                        handler(message.get("msg") or {})
        except Exception as exc:  # the connection dropped
            self.lost_reason = f"rosbridge connection lost: {exc}"
        finally:
            if self.connected:
                self.lost_reason = self.lost_reason or "rosbridge closed the connection"
            self.connected = False

    def _send(self, message: dict[str, Any]) -> None:
        if not self.connected or self._ws is None:
            raise DeviceError(self.lost_reason or "rosbridge is not connected")
        try:
            with self._send_lock:
                self._ws.send(json.dumps(message, separators=(",", ":")))
            self.sent += 1
        except Exception as exc:
            self.connected = False
            self.lost_reason = f"rosbridge connection lost: {exc}"
            raise DeviceError(self.lost_reason) from None

    def _id(self, op: str) -> str:
        self._ids += 1
        return f"{op}:{self._ids}"

    def advertise(self, topic: str, msg_type: str) -> None:
        self._send({"op": "advertise", "id": self._id("advertise"), "topic": topic, "type": msg_type})

    def publish(self, topic: str, msg: dict[str, Any]) -> None:
        self._send({"op": "publish", "topic": topic, "msg": msg})

    def subscribe(self, topic: str, msg_type: str, handler: Callable[[dict[str, Any]], None]) -> None:
        self._handlers.setdefault(topic, []).append(handler)
        self._send({"op": "subscribe", "id": self._id("subscribe"), "topic": topic, "type": msg_type})

    def close(self) -> None:
        self.connected = False
        if self._ws is not None:
            with contextlib.suppress(Exception):
                self._ws.close()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._ws = None


@dataclass
class BaxterBase:
    """Baxter's two arms and the holonomic base on one rosbridge connection."""

    url: str
    base_topic: str = "/cmd_vel"
    joint_command_timeout_s: float = 0.05
    clock: Callable[[], float] = time.monotonic
    joint_states: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    joint_t: float | None = None

    def __post_init__(self) -> None:
        self.client = RosbridgeClient(self.url)
        self._lock = threading.Lock()
        self.commands_sent = 0

    def start(self, *, read_only: bool = False) -> None:
        """Connect; ``read_only`` (dry run) subscribes to the joint states and sends nothing."""
        c = self.client
        c.connect()
        if read_only:
            c.subscribe("/robot/joint_states", "sensor_msgs/JointState", self._on_joint_states)
            return
        for side in ("left", "right"):
            c.advertise(f"/robot/limb/{side}/joint_command", "baxter_core_msgs/JointCommand")
            c.advertise(f"/robot/limb/{side}/joint_command_timeout", "std_msgs/Float64")
        c.advertise(self.base_topic, "geometry_msgs/Twist")
        c.subscribe("/robot/joint_states", "sensor_msgs/JointState", self._on_joint_states)
        for side in ("left", "right"):
            c.publish(f"/robot/limb/{side}/joint_command_timeout", {"data": self.joint_command_timeout_s})

    def _on_joint_states(self, msg: dict[str, Any]) -> None:
        names = msg.get("name") or []
        position, velocity, effort = msg.get("position") or [], msg.get("velocity") or [], msg.get("effort") or []
        t = self.clock()
        with self._lock:
            for i, name in enumerate(names):
                if i < len(position):
                    self.joint_states[str(name)] = (float(position[i]), float(velocity[i]) if i < len(velocity) else 0.0, float(effort[i]) if i < len(effort) else 0.0)
            self.joint_t = t

    @property
    def healthy(self) -> bool:
        return self.client.connected

    def arm_state(self) -> tuple[float | None, list[tuple[float, float, float]] | None]:
        """``(t, [(q, qd, effort)] x 14)`` in the order left s0..w2, right s0..w2, or ``(None, None)``
        until every joint has been reported."""
        names = [f"{side}_{j}" for side in ("left", "right") for j in JOINTS]
        with self._lock:
            if self.joint_t is None or any(n not in self.joint_states for n in names):
                return None, None
            return self.joint_t, [self.joint_states[n] for n in names]

    def command_torques(self, torques: list[float]) -> None:
        """14 joint torques (N·m, left then right) in TORQUE_MODE."""
        if len(torques) != 14:
            raise DeviceError(f"expected 14 joint torques, got {len(torques)}")
        for k, side in enumerate(("left", "right")):
            self.client.publish(f"/robot/limb/{side}/joint_command", {"mode": TORQUE_MODE, "command": [float(v) for v in torques[7 * k : 7 * k + 7]], "names": [f"{side}_{j}" for j in JOINTS]})
        self.commands_sent += 1

    def command_twist(self, vx: float, vy: float, wz: float) -> None:
        self.client.publish(self.base_topic, {"linear": {"x": float(vx), "y": float(vy), "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": float(wz)}})

    def stop(self) -> None:
        if self.client.connected:
            with contextlib.suppress(DeviceError):
                self.command_twist(0.0, 0.0, 0.0)
        self.client.close()
