"""rosbridge v2 over a websocket, and a Baxter on a base behind it.

``advertise``, ``unadvertise``, ``subscribe``, ``unsubscribe``, ``publish``; a type it cannot
load, a publish on a topic not advertised or a malformed message answer ``{"op": "status",
"level": "error", ...}`` and the message is dropped, as rosbridge does. NaN is sent as ``null``.
:func:`check_robot_message` is what the robot's side accepts on its command topics.
"""

from __future__ import annotations

import contextlib
import json
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from control.backends.hardware.arms import JOINTS
from control.sitl.devices.base import LOOPBACK, OnItsOwnClock, Streamer

KNOWN_TYPES = {
    "baxter_core_msgs/JointCommand",
    "baxter_core_msgs/AssemblyState",
    "std_msgs/Float64",
    "std_msgs/Empty",
    "geometry_msgs/Twist",
    "nav_msgs/Odometry",
    "sensor_msgs/JointState",
}


# Baxter's JointCommand modes (baxter_core_msgs/JointCommand): position, velocity, torque, raw position.
JOINT_COMMAND_MODES = (1, 2, 3, 4)
SIDES = ("left", "right")


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def check_robot_message(topic: str, kind: str, msg: Mapping[str, Any]) -> str | None:
    """What the robot's side refuses on its command topics (None: accepted): a JointCommand on
    ``/robot/limb/<side>/joint_command`` needs the side's seven joint names in order, seven finite
    numbers and one of Baxter's modes; a ``.../joint_command_timeout`` a positive number; a Twist
    linear and angular ``{x, y, z}`` of finite numbers. rosbridge turns NaN into ``null``, so a
    NaN arrives as a value that is not a number."""
    parts = topic.split("/")
    limb = len(parts) == 5 and parts[1:3] == ["robot", "limb"] and parts[3] in SIDES
    if kind == "baxter_core_msgs/JointCommand":
        if not (limb and parts[4] == "joint_command"):
            return f"a JointCommand on {topic}, not on /robot/limb/<left|right>/joint_command"
        side = parts[3]
        names = msg.get("names")
        if names != [f"{side}_{j}" for j in JOINTS]:
            return f"names must be the {side} arm's seven joints in order, got {names!r}"
        values = msg.get("command")
        if not (isinstance(values, list) and len(values) == len(JOINTS) and all(_number(v) for v in values)):
            return f"command must be 7 finite numbers, got {values!r}"
        mode = msg.get("mode")
        if not (isinstance(mode, int) and not isinstance(mode, bool) and mode in JOINT_COMMAND_MODES):
            return f"mode must be one of Baxter's {JOINT_COMMAND_MODES}, got {mode!r}"
        return None
    if kind == "std_msgs/Float64":
        data: Any = msg.get("data")
        if set(msg) != {"data"} or not _number(data):
            return f"a Float64 needs {{data: number}}, got {dict(msg)!r}"
        if topic.endswith("/joint_command_timeout") and not data > 0:
            return f"the timeout must be a positive number, got {data!r}"
        return None
    if kind == "geometry_msgs/Twist":
        for part in ("linear", "angular"):
            vec = msg.get(part)
            if not (isinstance(vec, dict) and set(vec) == {"x", "y", "z"} and all(_number(v) for v in vec.values())):
                return f"a Twist needs linear and angular {{x, y, z}} of finite numbers, got {part} {vec!r}"
        return None
    return None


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
    dropped first, and what it kept is delivered at once, in order, when the stall ends.

    ``topic_types``: the robot's own topics and their types (a subscriber or publisher naming
    another type is refused, as ROS refuses a topic of two types). ``errors`` lists every status
    error sent; ``advertise_ops`` holds each topic's last advertise; with ``echo`` false a publish
    reaches the robot but never the topic's subscribers (a stale link, a dead rosbridge node)."""

    def __init__(
        self,
        on_publish: Callable[[str, str, dict[str, Any]], str | None],
        *,
        latency_s: float = 0.001,
        topic_types: Mapping[str, str] | None = None,
    ) -> None:
        from websockets.sync.server import serve

        self.on_publish = on_publish
        self.latency_s = latency_s
        self.topic_types = dict(topic_types or {})
        self.refused: set[str] = set()
        self.errors: list[str] = []
        self.advertise_ops: dict[str, dict[str, Any]] = {}
        self.echo = True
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
            if self.echo:
                self._send_out(
                    item.topic, item.msg
                )  # as on a ROS topic: every subscriber, the publisher's own link too

    def stall(self, seconds: float) -> None:
        with self.lock:
            self.stalled_until = time.monotonic() + seconds

    def _status(self, ws: Any, message: str, ident: Any = None) -> None:
        self.status_errors += 1
        self.errors.append(message)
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
                        self._status(
                            ws, f"{op}: Unable to load the manifest for package {package}. Caused by: {package}", ident
                        )
                        continue
                    known = self.topic_types.get(str(topic))
                    if known is not None and kind != known:
                        self._status(ws, f"{op}: {topic} is of type {known}, not {kind}", ident)
                        continue
                    if op == "advertise":
                        self.advertise_ops[str(topic)] = m
                    state["advertised" if op == "advertise" else "subscribed"][topic] = kind
                    if op == "advertise":
                        size = m.get("queue_size")
                        state.setdefault("queue_size", {})[topic] = (
                            size if isinstance(size, int) and not isinstance(size, bool) and size > 0 else None
                        )
                    if op == "advertise" and m.get("latch"):
                        state.setdefault("latched", set()).add(topic)
                    if op == "subscribe" and topic in self.latched:
                        with contextlib.suppress(Exception):
                            ws.send(
                                self.latched[topic]
                            )  # a latched topic's last message, as ROS gives a late subscriber
                elif op == "unadvertise":
                    state["advertised"].pop(topic, None)
                elif op == "unsubscribe":
                    state["subscribed"].pop(topic, None)
                elif op == "publish":
                    kind = state["advertised"].get(topic)
                    if kind is None:
                        self._status(
                            ws, f"publish: Cannot infer topic type for topic {topic} as it is not yet advertised", ident
                        )
                        continue
                    if kind in self.refused:
                        self._status(
                            ws, f"publish: Unable to load the manifest for package {kind.split('/')[0]}", ident
                        )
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


# The robot's own topics, as a Baxter on a mecanum base publishes them.
ROBOT_TOPICS = {
    "/robot/joint_states": "sensor_msgs/JointState",
    "/robot/state": "baxter_core_msgs/AssemblyState",
    "/odom": "nav_msgs/Odometry",
}
ROBOT_STATE_OK = {"enabled": True, "stopped": False, "error": False, "estop_button": 0, "estop_source": 0}


class FreeRunningRobot(OnItsOwnClock, RosbridgeServer):
    """A Baxter on a base behind rosbridge, on its own clock and with nothing to move: it
    publishes ``/robot/joint_states`` (14 arm joints and the head) at ``joint_rate_hz`` and
    ``/robot/state`` at 20 Hz (``robot_state``; None: never published), and accepts what
    :func:`check_robot_message` accepts. ``published[topic]`` holds (time, msg) of every
    publish it accepted."""

    def __init__(self, joint_rate_hz: float = 100.0, *, latency_s: float = 0.0) -> None:
        super().__init__(self._take, latency_s=latency_s, topic_types=ROBOT_TOPICS)
        self.published: dict[str, list[tuple[float, dict[str, Any]]]] = {}
        self.robot_state: dict[str, Any] | None = dict(ROBOT_STATE_OK)
        self._names = [f"{side}_{j}" for side in SIDES for j in JOINTS] + ["head_pan"]
        self._n = 0
        self._state_every = max(1, round(joint_rate_hz / 20.0))
        self.streamer = Streamer(self._step, joint_rate_hz, name="robot-joint-states", realtime=False)

    def _take(self, topic: str, kind: str, msg: dict[str, Any]) -> str | None:
        error = check_robot_message(topic, kind, msg)
        if error is None:
            self.published.setdefault(topic, []).append((time.monotonic(), msg))
        return error

    def _step(self) -> None:
        self._n += 1
        n = len(self._names)
        self.publish(
            "/robot/joint_states",
            {
                "name": self._names,
                "position": [0.01 * math.sin(0.01 * self._n)] * n,
                "velocity": [0.0] * n,
                "effort": [0.5] * n,
            },
        )
        state = self.robot_state
        if state is not None and self._n % self._state_every == 0:
            self.publish("/robot/state", dict(state))

    def rate(self, topic: str) -> float:
        """The rate (Hz) at which ``topic``'s publishes arrived."""
        times = [t for t, _ in self.published.get(topic, [])]
        return (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 and times[-1] > times[0] else 0.0
