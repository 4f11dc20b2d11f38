"""Baxter's arms and the mecanum base through rosbridge (the rosbridge v2 JSON protocol over a
websocket).

A small client of our own on ``websockets`` rather than ``roslibpy``: the protocol is a handful
of JSON operations (``advertise``, ``publish``, ``subscribe``, ``status``), and roslibpy's Twisted
reactor cannot be restarted within one process, which a supervised control process and its tests
need.

Baxter (the Baxter SDK's topics): joint states in from ``/robot/joint_states``
(``sensor_msgs/JointState``; the grippers and the head publish their own messages on it, so an
arm counts as fresh only when a message carried all seven of its joints); Baxter's enable state
from ``/robot/state`` (``baxter_core_msgs/AssemblyState``: ``enabled``, ``stopped``); joint torques
out on ``/robot/limb/<side>/joint_command`` (``baxter_core_msgs/JointCommand``, ``mode = 3``,
TORQUE_MODE) at the loop's rate, with ``/robot/limb/<side>/joint_command_timeout``
(``std_msgs/Float64``) set so that the arm drops to position hold when commands stop; an explicit
hold is a POSITION_MODE (``mode = 1``) command at the angles measured when the stop began.
Gravity: in torque mode the SDK adds its gravity compensation to the commanded torques; comanip
leaves that on and sends only the impedance torques (publishing
``/robot/limb/<side>/suppress_gravity_compensation`` above 5 Hz would turn it off, which comanip
never does). The base: ``geometry_msgs/Twist`` on a configurable topic (``/cmd_vel`` by default).

Faults (each raised as :class:`DeviceError` by :meth:`BaxterBase.check`, which the backend calls
every tick): the connection lost; a rosbridge ``status`` reply of level ``error`` (an unknown
message type, a refused publish: rosbridge answers these and drops the message); a ``null`` or
non-finite value in an arm's joint state (rosbridge sends NaN as ``null``); Baxter disabled,
stopped or reporting an error; ``/robot/state`` never received or older than
``robot_state_max_age_s`` (0.2 s: without it, disabled and e-stopped cannot be told). A joint state
that stops arriving is the backend's stale-joints rule.
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from control.backends.hardware.netft import DeviceError
from control.errors import ConfigError

TORQUE_MODE = 3
POSITION_MODE = 1
# Baxter's own joint_command_timeout when no client has set it (baxter_interface's exit_control_mode).
BAXTER_DEFAULT_COMMAND_TIMEOUT_S = 0.2
JOINTS = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
SIDES = ("left", "right")


def _number(value: Any) -> float:
    """A JSON number, or NaN for rosbridge's ``null`` (its encoding of NaN) and anything else."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    return math.nan


GAP_SAMPLES = 200_000  # the newest gaps kept per topic (7 min at 500 Hz)
# The widest send_wait_max_s allowed: a link this far behind delays every command by as much, a
# stop included (the safety monitor has its own link); 0.5 s, the widest stale-data limit.
MAX_SEND_WAIT_S = 0.5
MAX_BACKLOG = 100  # messages queued and not yet on the wire: more is a link that cannot keep up
MAX_WAIT_S = 0.1  # by default a message not on the wire after this long is a fault ([hardware.ros] send_wait_max_s)


class RosbridgeClient:
    """One websocket to rosbridge; callbacks run on its receive thread, and messages go out on a
    sender thread, so the 500 Hz loop never waits on the network: :meth:`send_text` queues a
    serialized message. A command that only its newest value matters for (a joint command, a
    base twist: ``latest_of`` its topic) replaces its own unsent predecessor instead of queueing
    behind it: Baxter acts on the newest command, and a late burst of stale torques is worse than
    none. A backlog of ``MAX_BACKLOG``, or a message waiting over ``max_wait_s``, is a fault,
    raised to the caller."""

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
        self.errors: list[str] = []
        self.warnings = 0
        self._outbox: deque[list[Any] | None] = deque()  # [latest_of, text, queued at, text's time, expires]
        # An expiring message (a torque) older than this when its turn comes is dropped, counted.
        self.max_age_s: float | None = None
        self.max_wait_s = MAX_WAIT_S
        self.stale_dropped = 0
        self._pending: dict[str, list[Any]] = {}
        self.replaced = 0
        # Per latest_of topic: when its last message went on the wire, and the longest time
        # between two of them (what Baxter sees of its command timeout, less the network).
        self._last_on_wire: dict[str, float] = {}
        self.largest_send_gap_s: dict[str, float] = {}
        self.send_gaps: dict[str, deque[float]] = {}  # every gap since the reset (bench hardware's p99)
        self._wake = threading.Condition()
        self._sender: threading.Thread | None = None

    def connect(self) -> None:
        from websockets.sync.client import connect

        try:
            # No permessage-deflate: at 1,000+ small messages a second on a lab LAN it only costs time
            # (and the receive thread holds the connection lock while it inflates).
            self._ws = connect(
                self.url, open_timeout=self.timeout_s, close_timeout=1.0, max_size=2**22, compression=None
            )
        except (OSError, TimeoutError) as exc:
            raise DeviceError(f"cannot reach rosbridge at {self.url}: {exc}") from None
        except Exception as exc:  # websockets' handshake errors
            raise DeviceError(f"rosbridge at {self.url} refused the connection: {exc}") from None
        self.connected = True
        self.lost_reason = None
        self._thread = threading.Thread(target=self._receive, name="rosbridge", daemon=True)
        self._thread.start()
        self._outbox.clear()
        self._pending.clear()
        self.reset_send_gaps()
        self._sender = threading.Thread(target=self._send_loop, name="rosbridge-send", daemon=True)
        self._sender.start()

    def _send_loop(self) -> None:
        ws = self._ws
        while True:
            with self._wake:
                while not self._outbox:
                    self._wake.wait()
                item = self._outbox.popleft()
                if item is not None and item[0] is not None:
                    self._pending.pop(item[0], None)
            if item is None:
                return
            if item[4] and self.max_age_s is not None and time.monotonic() - item[3] > self.max_age_s:
                self.stale_dropped += 1  # a torque older than a tick is not sent (the next one is due)
                continue
            try:
                ws.send(item[1])
                self.sent += 1
                if item[0] is not None:
                    self._note_on_wire(item[0], time.monotonic())
            except Exception as exc:
                if self.connected:
                    self.lost_reason = f"rosbridge connection lost: {exc}"
                self.connected = False
                return

    def reset_send_gaps(self) -> None:
        """Start measuring the send gaps afresh (at a trial's start: between trials the arms are
        in position hold and no command is due)."""
        self._last_on_wire.clear()
        self.largest_send_gap_s.clear()
        self.send_gaps.clear()

    def send_gap(self, topic: str) -> float:
        """The longest time between two of ``topic``'s messages on the wire since the gaps were
        reset, counting the one going on now since the last (0 before the first)."""
        last = self._last_on_wire.get(topic)
        if last is None:
            return 0.0
        return max(self.largest_send_gap_s.get(topic, 0.0), time.monotonic() - last)

    def _note_on_wire(self, topic: str, now: float) -> None:
        last = self._last_on_wire.get(topic)
        self._last_on_wire[topic] = now
        if last is not None:
            gaps = self.send_gaps.get(topic)
            if gaps is None:
                gaps = self.send_gaps[topic] = deque(maxlen=GAP_SAMPLES)
            gaps.append(now - last)
        if last is not None and now - last > self.largest_send_gap_s.get(topic, 0.0):
            self.largest_send_gap_s[topic] = now - last

    def _receive(self) -> None:
        ws = self._ws
        try:
            for raw in ws:
                try:
                    message = json.loads(raw)
                except (TypeError, ValueError):
                    continue
                if not isinstance(message, dict):
                    continue
                self.received += 1
                op = message.get("op")
                if op == "publish":
                    for handler in self._handlers.get(str(message.get("topic")), []):
                        handler(message.get("msg") or {})
                elif op == "status":
                    level = str(message.get("level", ""))
                    if level == "error":
                        self.errors.append(
                            f"rosbridge error{' (' + str(message['id']) + ')' if message.get('id') else ''}: "
                            f"{message.get('msg', '')}"[:300]
                        )
                    elif level == "warning":
                        self.warnings += 1
        except Exception as exc:  # the connection dropped
            self.lost_reason = f"rosbridge connection lost: {exc}"
        finally:
            if self.connected:
                self.lost_reason = self.lost_reason or "rosbridge closed the connection"
            self.connected = False

    def send_text(self, text: str, *, latest_of: str | None = None, expires: bool = False) -> None:
        """Queue one serialized message for the sender thread; with ``latest_of`` (a topic), an
        unsent message of that topic is replaced by this one; ``expires``: it is not sent once
        older than ``max_age_s`` (a torque command: the next tick's is due; a stop never expires).

        Raises:
            DeviceError: the connection is lost, or the link has fallen ``MAX_BACKLOG`` messages
                or ``max_wait_s`` behind.
        """
        if not self.connected or self._ws is None:
            raise DeviceError(self.lost_reason or "rosbridge is not connected")
        now = time.monotonic()
        with self._wake:
            if self._outbox:
                oldest = self._outbox[0]
                if oldest is not None and now - oldest[2] > self.max_wait_s:
                    raise DeviceError(
                        f"rosbridge cannot keep up: a message has waited {1000 * (now - oldest[2]):.0f} ms to be sent"
                    )
            queued = self._pending.get(latest_of) if latest_of is not None else None
            if queued is not None:
                queued[1], queued[3], queued[4] = text, now, expires  # it keeps its place and its age in the queue
                self.replaced += 1
                return
            if len(self._outbox) >= MAX_BACKLOG:
                raise DeviceError(f"rosbridge cannot keep up: {len(self._outbox)} messages not yet sent")
            item = [latest_of, text, now, now, expires]  # topic, text, queued at, this text's time, expires
            if latest_of is not None:
                self._pending[latest_of] = item
            self._outbox.append(item)
            self._wake.notify()

    def _send(self, message: dict[str, Any]) -> None:
        self.send_text(json.dumps(message, separators=(",", ":")))

    def flush(self, timeout_s: float = 0.5) -> None:
        """Wait until every queued message is on the wire (or the link is gone)."""
        deadline = time.monotonic() + timeout_s
        while self._outbox and self.connected and time.monotonic() < deadline:
            time.sleep(0.001)

    def _id(self, op: str) -> str:
        self._ids += 1
        return f"{op}:{self._ids}"

    def advertise(self, topic: str, msg_type: str, *, latch: bool = False, queue_size: int | None = None) -> None:
        """``latch``: rosbridge's publisher keeps the last message for subscribers that come
        later; ``queue_size``: how many messages its ROS publisher may queue (1 for a command
        whose newest value is the only one that matters: no replay of stale ones after a stall)."""
        message: dict[str, Any] = {"op": "advertise", "id": self._id("advertise"), "topic": topic, "type": msg_type}
        if latch:
            message["latch"] = True
        if queue_size is not None:
            message["queue_size"] = int(queue_size)
        self._send(message)

    def publish(self, topic: str, msg: dict[str, Any]) -> None:
        self._send({"op": "publish", "topic": topic, "msg": msg})

    def subscribe(self, topic: str, msg_type: str, handler: Callable[[dict[str, Any]], None]) -> None:
        self._handlers.setdefault(topic, []).append(handler)
        self._send({"op": "subscribe", "id": self._id("subscribe"), "topic": topic, "type": msg_type})

    def close(self) -> None:
        self.flush()
        self.connected = False
        with self._wake:
            self._outbox.append(None)
            self._wake.notify()
        if self._sender is not None:
            self._sender.join(timeout=1.0)
        if self._ws is not None:
            with contextlib.suppress(Exception):
                self._ws.close()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._ws = None


@dataclass
class ArmState:
    """One arm's newest joint state from messages that carried all seven of its joints."""

    t: float | None = None
    q: list[float] = field(default_factory=lambda: [math.nan] * 7)
    qd: list[float] = field(default_factory=lambda: [math.nan] * 7)
    effort: list[float] = field(default_factory=lambda: [math.nan] * 7)
    messages: int = 0
    non_finite: int = 0


@dataclass
class BaxterBase:
    """Baxter's two arms and the holonomic base on one rosbridge connection."""

    url: str
    base_topic: str = "/cmd_vel"
    joint_command_timeout_s: float = 0.05
    settle_s: float = 0.3
    # Baxter's enable and e-stop state (/robot/state) must be this fresh before and during every
    # commanded tick: a state that never came or stopped coming leaves both unknown.
    robot_state_max_age_s: float = 0.2
    # A torque command is never sent once older than this (one tick of the 500 Hz loop).
    command_max_age_s: float = 0.002
    # Two joint commands on the wire further apart than Baxter's timeout less this margin are a
    # fault: the arm may have dropped to position hold and come back (a jerk the person feels).
    gap_margin_s: float = 0.01
    # A message not yet on the wire after this long: the link cannot keep up, a fault.
    send_wait_max_s: float = MAX_WAIT_S
    clock: Callable[[], float] = time.monotonic

    def __post_init__(self) -> None:
        if not 0.0 < self.gap_margin_s < self.joint_command_timeout_s:
            raise ConfigError(
                "hardware.ros.gap_margin_s must be within 0 and joint_command_timeout_s "
                f"({self.joint_command_timeout_s}), got {self.gap_margin_s}"
            )
        if not 0.0 < self.send_wait_max_s <= MAX_SEND_WAIT_S:
            raise ConfigError(
                f"hardware.ros.send_wait_max_s must be within 0 and {MAX_SEND_WAIT_S} s, got {self.send_wait_max_s}"
            )
        self.client = RosbridgeClient(self.url)
        self.client.max_age_s = self.command_max_age_s
        self.client.max_wait_s = self.send_wait_max_s
        self._lock = threading.Lock()
        self.arms = {side: ArmState() for side in SIDES}
        self.other_joint_messages = 0
        self.robot_state: dict[str, Any] | None = None
        self.robot_state_t: float | None = None
        self.commands_sent = 0
        self.holds_sent = 0
        self.non_finite_detail: str | None = None
        self.index = {side: [f"{side}_{j}" for j in JOINTS] for side in SIDES}
        # The fixed parts of each arm's JointCommand, serialized once: the loop only formats numbers.
        self._command_head = {
            (side, mode): json.dumps(
                {
                    "op": "publish",
                    "topic": f"/robot/limb/{side}/joint_command",
                    "msg": {"mode": mode, "names": self.index[side]},
                },
                separators=(",", ":"),
            )[:-2]
            + ',"command":['
            for side in SIDES
            for mode in (TORQUE_MODE, POSITION_MODE)
        }
        self._command_topic = {side: f"/robot/limb/{side}/joint_command" for side in SIDES}
        self._timeout_topic = {side: f"/robot/limb/{side}/joint_command_timeout" for side in SIDES}
        # Each arm's joint_command_timeout as read back from its topic (value, when), and whether
        # this link set it (then it is put back to Baxter's default on the way out).
        self.timeout_seen: dict[str, tuple[float, float]] = {}
        self._timeout_set = False
        self.active_timeout_s = self.joint_command_timeout_s  # the timeout set for this trial (the floor until one is)
        self._twist_head = f'{{"op":"publish","topic":{json.dumps(self.base_topic)},"msg":'

    def start(self, *, read_only: bool = False, set_timeout: bool = True) -> None:
        """Connect, advertise and subscribe, then wait ``settle_s`` for rosbridge to refuse
        anything (an unknown type answers with a status error); ``read_only`` (dry run)
        subscribes only; ``set_timeout``: publish the arms' ``joint_command_timeout`` (the
        safety monitor, a second publisher, leaves it to the control process).

        Raises:
            DeviceError: no connection, or rosbridge refused a type or topic.
        """
        c = self.client
        c.connect()
        if not read_only:
            for side in SIDES:
                c.advertise(f"/robot/limb/{side}/joint_command", "baxter_core_msgs/JointCommand", queue_size=1)
                if set_timeout:
                    c.advertise(self._timeout_topic[side], "std_msgs/Float64", latch=True)
            c.advertise(self.base_topic, "geometry_msgs/Twist", queue_size=1)
        c.subscribe("/robot/joint_states", "sensor_msgs/JointState", self._on_joint_states)
        c.subscribe("/robot/state", "baxter_core_msgs/AssemblyState", self._on_robot_state)
        if not read_only and set_timeout:
            for side in SIDES:
                c.subscribe(self._timeout_topic[side], "std_msgs/Float64", functools.partial(self._on_timeout, side))
            self._timeout_set = not read_only
            for side in SIDES:
                c.publish(self._timeout_topic[side], {"data": float(self.joint_command_timeout_s)})
        deadline = time.monotonic() + self.settle_s
        while time.monotonic() < deadline and not c.errors:
            time.sleep(0.01)
        if c.errors:
            errors = list(c.errors)
            c.close()
            raise DeviceError(f"rosbridge refused the set-up: {errors[0]}")

    def _on_joint_states(self, msg: dict[str, Any]) -> None:
        names = msg.get("name") or []
        position, velocity, effort = msg.get("position") or [], msg.get("velocity") or [], msg.get("effort") or []
        t = self.clock()
        where = {str(n): i for i, n in enumerate(names)}
        touched = False
        with self._lock:
            for side in SIDES:
                idx = [where.get(n) for n in self.index[side]]
                if any(i is None for i in idx):
                    continue  # a gripper-, head- or other-arm-only message says nothing of this arm
                touched = True
                arm = self.arms[side]
                q = [_number(position[i]) if i < len(position) else math.nan for i in idx if i is not None]
                qd = [_number(velocity[i]) if i < len(velocity) else 0.0 for i in idx if i is not None]
                tau = [_number(effort[i]) if i < len(effort) else 0.0 for i in idx if i is not None]
                arm.messages += 1
                if not all(math.isfinite(v) for v in (*q, *qd, *tau)):
                    arm.non_finite += 1
                    self.non_finite_detail = (
                        self.non_finite_detail or f"{side} arm joint state has a null or non-finite value"
                    )
                arm.t, arm.q, arm.qd, arm.effort = t, q, qd, tau
            if not touched:
                self.other_joint_messages += 1

    def _on_timeout(self, side: str, msg: dict[str, Any]) -> None:
        with self._lock:
            self.timeout_seen[side] = (_number(msg.get("data")), self.clock())

    def set_command_timeout(self, timeout_s: float | None = None, *, verify_s: float = 1.0) -> None:
        """Publish each arm's ``joint_command_timeout`` (latched) and read it back from its topic
        (what Baxter's own subscriber gets) before torque goes out: at every trial's start.

        Raises:
            DeviceError: it did not come back within ``verify_s``.
        """
        value = float(self.joint_command_timeout_s if timeout_s is None else timeout_s)
        self.active_timeout_s = value
        sent = self.clock()
        for side in SIDES:
            self.client.publish(self._timeout_topic[side], {"data": value})
        deadline = time.monotonic() + verify_s
        while True:
            with self._lock:
                seen = {side: self.timeout_seen.get(side) for side in SIDES}
            if all(v is not None and v[1] >= sent and abs(v[0] - value) < 1e-9 for v in seen.values()):
                return
            if time.monotonic() > deadline or not self.client.connected:
                raise DeviceError(
                    f"Baxter's joint_command_timeout ({value} s) was not read back from its topics within {verify_s} s "
                    f"(read: {seen}): without it an arm keeps its last torque 0.2 s"
                )
            time.sleep(0.005)

    def _on_robot_state(self, msg: dict[str, Any]) -> None:
        with self._lock:
            self.robot_state = {k: msg.get(k) for k in ("enabled", "stopped", "error", "estop_button", "estop_source")}
            self.robot_state_t = self.clock()

    @property
    def healthy(self) -> bool:
        return self.client.connected

    @property
    def joint_states(self) -> dict[str, tuple[float, float, float]]:
        """The newest state of each arm joint by name (for status reports)."""
        with self._lock:
            return {
                n: (a.q[k], a.qd[k], a.effort[k])
                for side, a in self.arms.items()
                if a.t is not None
                for k, n in enumerate(self.index[side])
            }

    def check(self) -> None:
        """Raise the first fault rosbridge or Baxter reported (see the module docstring).

        Raises:
            DeviceError: lost connection, a status error, a non-finite joint state, Baxter
                disabled or stopped.
        """
        c = self.client
        if not c.connected:
            raise DeviceError(c.lost_reason or "rosbridge is not connected")
        if c.errors:
            raise DeviceError(c.errors[0])
        limit = self.active_timeout_s - self.gap_margin_s
        for side, topic in self._command_topic.items():
            gap = c.send_gap(topic)
            if gap > limit:
                raise DeviceError(
                    f"{side} arm's joint commands went out {1000 * gap:.0f} ms apart (Baxter's joint_command_timeout "
                    f"{1000 * self.active_timeout_s:.0f} ms, "
                    f"less {1000 * self.gap_margin_s:.0f} ms margin): the arm may have dropped to position hold"
                )
        if self.non_finite_detail is not None:
            raise DeviceError(self.non_finite_detail)
        state, since = self.robot_state, self.robot_state_t
        if state is None or since is None:
            raise DeviceError("no /robot/state from Baxter: whether it is enabled or e-stopped is unknown")
        age = self.clock() - since
        if age > self.robot_state_max_age_s:
            raise DeviceError(
                f"/robot/state is {1000 * age:.0f} ms old (limit {1000 * self.robot_state_max_age_s:.0f} ms): whether "
                "Baxter is enabled or e-stopped is unknown"
            )
        if state.get("stopped"):
            raise DeviceError(
                f"Baxter is stopped (e-stop button {state.get('estop_button')}, source {state.get('estop_source')})"
            )
        if state.get("enabled") is False:
            raise DeviceError("Baxter is disabled (enable the robot before a trial)")
        if state.get("error"):
            raise DeviceError("Baxter reports an error (/robot/state error: true)")

    def wait_for_state(self, timeout_s: float = 1.0) -> None:
        """Until Baxter's first /robot/state arrives (then :meth:`check` judges it).

        Raises:
            DeviceError: none within ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        while self.robot_state_t is None and time.monotonic() < deadline and self.client.connected:
            time.sleep(0.005)
        if self.robot_state_t is None:
            raise DeviceError(
                f"no /robot/state from Baxter within {timeout_s:.1f} s: whether it is enabled or e-stopped is unknown"
            )

    def arm_state(self) -> tuple[float | None, list[tuple[float, float, float]] | None, dict[str, float | None]]:
        """``(t, [(q, qd, effort)] x 14, {side: t})``: the older arm's time, the joints in the order
        left s0..w2, right s0..w2, and each arm's own time; ``(None, None, ...)`` until both arms
        have been reported."""
        with self._lock:
            times = {side: a.t for side, a in self.arms.items()}
            if any(v is None for v in times.values()):
                return None, None, times
            rows = [(a.q[k], a.qd[k], a.effort[k]) for a in self.arms.values() for k in range(7)]
            return min(v for v in times.values() if v is not None), rows, times

    def _joint_command(self, mode: int, values: list[float]) -> None:
        if len(values) != 14:
            raise DeviceError(f"expected 14 joint values, got {len(values)}")
        if not all(math.isfinite(v) for v in values):
            raise DeviceError(f"refusing to send a non-finite joint command: {values}")
        for k, side in enumerate(SIDES):
            text = (
                self._command_head[(side, mode)] + ",".join(repr(float(v)) for v in values[7 * k : 7 * k + 7]) + "]}}"
            )
            self.client.send_text(text, latest_of=self._command_topic[side], expires=mode == TORQUE_MODE)

    def command_torques(self, torques: list[float]) -> None:
        """14 joint torques (N·m, left then right) in TORQUE_MODE."""
        self._joint_command(TORQUE_MODE, torques)
        self.commands_sent += 1

    def hold_position(self, q: list[float]) -> None:
        """Both arms to POSITION_MODE at ``q`` (14 angles, left then right)."""
        self._joint_command(POSITION_MODE, q)
        self.holds_sent += 1

    def command_twist(self, vx: float, vy: float, wz: float) -> None:
        v = [float(vx), float(vy), float(wz)]
        if not all(math.isfinite(x) for x in v):
            raise DeviceError(f"refusing to send a non-finite twist: {v}")
        self.client.send_text(
            self._twist_head
            + f'{{"linear":{{"x":{v[0]!r},"y":{v[1]!r},"z":0.0}},"angular":{{"x":0.0,"y":0.0,"z":{v[2]!r}}}}}}}',
            latest_of=self.base_topic,
        )

    def stop(self) -> None:
        """A zero twist, Baxter's joint_command_timeout back to its default (as baxter_interface's
        ``exit_control_mode`` does), then the link closed."""
        if self.client.connected:
            with contextlib.suppress(DeviceError):
                self.command_twist(0.0, 0.0, 0.0)
            if self._timeout_set:
                with contextlib.suppress(DeviceError):
                    for side in SIDES:
                        self.client.publish(self._timeout_topic[side], {"data": BAXTER_DEFAULT_COMMAND_TIMEOUT_S})
        self.client.close()
