"""The lab's hardware behind the same backend contract as the pybullet lab.

Two Net F/T boxes (the robot's grips), the board's rigid body from motion capture, Baxter's arms
and the base through rosbridge, and optionally the leader's tablet. ``read()`` gives the newest
sample of every stream stamped on arrival with the backend's clock; ``send()`` commands the arms'
joint impedance (Eq. torque_imp through :class:`~control.backends.hardware.arms.ArmTorques`: soft
start from the measured pose, Baxter's torque and torque-rate limits; the Baxter SDK adds gravity
compensation in torque mode) and the base twist. ``dry_run`` reads every sensor and commands
nothing.

Stops: a command that stops (its typed ``Command.stop``: the safety layer's stop for a rule or
an E-STOP; never its mode's name) puts both arms in position hold at the angles measured when the stop
began (POSITION_MODE) and sends the safety layer's twist, which reaches zero (at once for an
e-stop, on a controlled deceleration for a sensor fault). :meth:`HardwareBackend.hold` does the
same from outside the loop. A device that fails hard raises :class:`DeviceError` from
``read``/``send``: rosbridge lost or refusing (a ``status`` error), an arm's joint state older than
``stale_joints_s`` or not finite, Baxter disabled or stopped; the caller then calls ``hold()``,
which sends the zero twist while the link is up. When the link itself is down nothing can be
sent: the base's own command watchdog (required: every mobile-base driver comanip is used with
must stop the base when its ``Twist`` commands stop, 0.25 s or less) and Baxter's joint command
timeout (``joint_command_timeout_s``: the arm drops to position hold) stop the robot.

Configuration (TOML, ``comanip hardware check --config FILE``)::

    [hardware]
    dry_run = false
    base_offset_b = [1.05, 0.0, 0.0]    # base centre relative to the board centre, board frame (m)
    base_yaw_rel_rad = 3.14159           # Baxter faces the leader
    stale_joints_s = 0.1                 # an arm's joint state older than this is a fault
    stale_ft_s = 0.05                    # the safety layer's stop for an F/T box silent this long
    stale_pose_s = 0.05                  # ... and for motion capture silent this long
    bias_at_start = true                 # software-bias both F/T boxes before each trial
    odom_topic = "/odom"                 # the base driver's odometry (hardware check --watchdog)
    base_watchdog_max_s = 0.6            # a base whose measured watchdog (0.5 s, plus its stop) is longer: no trial

    [hardware.netft.left]                # and [hardware.netft.right]
    host = "192.168.1.10"
    port = 49152
    http_port = 80
    # counts_per_force = 1000000; counts_per_torque = 1000000   (else read from netftapi2.xml)
    position_b = [0.61, 0.184, 0.0]      # the sensor in the board frame (m)
    rotation_b = [[1,0,0],[0,1,0],[0,0,1]]  # sensor axes in the board frame
    sign = 1.0                           # -1 if the sensor reports the board's wrench on the grip

    [hardware.mocap]
    system = "natnet"
    host = "192.168.1.20"
    rigid_body_id = 1
    up_axis = "y"
    natnet_version = "auto"              # or the version Motive must stream: 3.0 ... 4.4
    # multicast_group = "239.255.42.99"; interface = "192.168.1.5"   (this computer on the lab network)
    # or Motion Analysis Cortex (the paper's): system = "cortex"; host = "192.168.1.20"; body = "board"
    #   markers = { b1 = [0.55, 0.25, 0.02], b2 = [-0.55, 0.25, 0.02],
    #               b3 = [-0.55, -0.25, 0.02], b4 = [0.35, -0.25, 0.02] }
    #   (each marker's place on the board, m); units = "mm"; up_axis = "z"; frame_rate_hz = 200
    #   request_port = 1510; multicast_group = "225.1.1.1"; multicast_port = 1001; interface = "192.168.1.5"

    [hardware.ros]
    url = "ws://192.168.1.30:9090"
    base_topic = "/cmd_vel"
    joint_command_timeout_s = 0.05       # the floor: each trial's is sized from the loop's timing ([hardware.timing])
    robot_state_max_age_s = 0.2          # /robot/state older than this (or never) is a fault
    command_max_age_s = 0.002            # a torque command older than this is not sent
    gap_margin_s = 0.01                  # commands further apart than the timeout less this: a fault
    send_wait_max_s = 0.1                # a message not on the wire after this long: a fault (at most 0.5)

    [hardware.timing]                    # see control/backends/hardware/timing.py
    probe_s = 0.5                        # 2 ms ticks paced before each trial: over the miss budget, no trial
    probe_tries = 3                      # ... in each of this many probes (a busy moment passes)
    timeout_missed_cycles = 10           # Baxter's timeout: this many of the loop's p99 cycles, at least the floor
    timeout_max_s = 0.1                  # a machine that would need a longer timeout: no trial

    [hardware.arm_safety]                # see control/backends/hardware/arms.py
    torque_cap_nm = [22, 31, 10, 15, 5, 9, 6]   # s0 s1 e0 e1 w0 w1 w2: chosen for a person
    blocked_after_s = 1.0                # a joint at its cap this long: the arm is blocked, a fault
    grip_force_cap_n = 120.0             # one grip's force on the board beyond this stops the trial
    grip_torque_cap_nm = 25.0            # and its torque
    torque_limit_fraction = 1.0
    torque_rate_per_s = 10.0
    ramp_speed_radps = 0.4
    min_ramp_s = 1.0

    [hardware.tablet]                    # optional: the leader's tablet (task shown, "done")
    url = "http://192.168.1.40:8100"

    [hardware.realtime]                  # see control/runtime/realtime.py
    scheduler = "fifo"                   # or "nice" (the highest priority it may), "none"
    priority = 40
    lock_memory = true
    cpu = -1                             # a core to pin the control process to; -1: none

    [hardware.safety_monitor]            # see control/backends/hardware/safety_monitor.py
    required = true                      # no hardware trial without it
    silence_s = 0.03                     # heartbeat silence that stops the robot
    hold_s = 1.0                         # how long it then commands hold and a zero twist
    rate_hz = 100.0

Safety monitor: unless in dry run, :meth:`HardwareBackend.connect` starts ``comanip
safety-monitor`` (its own process and rosbridge link) and every command of a trial is followed
by a heartbeat to it; when the heartbeat stops (this process died or stalled) it holds the arms
and zeroes the base itself. A monitor that stopped the robot, or died, is a device fault here.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import threading
import time
import tomllib
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from control.backends.base import Backend, Sample
from control.backends.hardware.arms import PERSON_TORQUE_CAP_NM, ArmSafetyConfig, ArmTorques
from control.backends.hardware.cortex import CortexClient, board_markers
from control.backends.hardware.mocap import MotionCapture, NatNetClient, board_pose_problem, parse_version
from control.backends.hardware.netft import DeviceError, NetFTCalibration, NetFTDriver
from control.backends.hardware.ros import POSITION_MODE, TORQUE_MODE, BaxterBase
from control.backends.hardware.safety_monitor import MonitorLink, SafetyMonitorConfig, spawn
from control.backends.hardware.timing import TimingConfig, command_timeout, loop_timing, probe_loop
from control.backends.hardware.watchdog import load_result as load_watchdog
from control.backends.hardware.watchdog import refusal as watchdog_refusal
from control.config import ArmConfig
from control.errors import ConfigError
from control.geometry import yaw_of_quat
from control.runtime.realtime import RealtimeConfig
from control.safety import SafetyConfig
from control.types import (
    BaseTwist,
    Command,
    FloatArray,
    JointCommandSent,
    JointSample,
    Observation,
    PoseSample,
    WrenchSample,
)

# The base's Twist is sent when it changes and renewed at least this often (base drivers take
# cmd_vel at 50-100 Hz; their watchdog is 0.25 s or less). The arms are commanded every tick.
TWIST_RENEW_S = 0.01
REQUIRED = object()


def _typed(section: str, values: Any, spec: dict[str, tuple[type | tuple[type, ...], Any]]) -> dict[str, Any]:
    """``values`` checked against ``spec`` (field -> (types, default or REQUIRED)): unknown,
    missing and wrong-typed fields are named."""
    if not isinstance(values, dict):
        raise ConfigError(f"{section} must be a table, got {type(values).__name__}")
    unknown = sorted(set(values) - set(spec))
    if unknown:
        raise ConfigError(f"{section}: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(spec))}")
    out: dict[str, Any] = {}
    for key, (types, default) in spec.items():
        if key not in values:
            if default is REQUIRED:
                raise ConfigError(f"{section}.{key} is required")
            out[key] = default
            continue
        value = values[key]
        wanted = types if isinstance(types, tuple) else (types,)
        ok = isinstance(value, wanted) and not (isinstance(value, bool) and bool not in wanted)
        if not ok:
            names = " or ".join(t.__name__ for t in wanted)
            raise ConfigError(f"{section}.{key} must be {names}, got {value!r}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{section}.{key} must be finite, got {value!r}")
        out[key] = value
    return out


def _vector(section: str, value: Any, n: int) -> tuple[float, ...]:
    if not (
        isinstance(value, list | tuple)
        and len(value) == n
        and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value)
    ):
        raise ConfigError(f"{section} must be {n} numbers, got {value!r}")
    return tuple(float(v) for v in value)


NUMBER = (int, float)
NETFT_SPEC: dict[str, tuple[type | tuple[type, ...], Any]] = {
    "host": (str, REQUIRED),
    "port": (int, 49152),
    "http_port": (int, 80),
    "counts_per_force": (NUMBER, None),
    "counts_per_torque": (NUMBER, None),
    "force_unit": (str, "N"),
    "torque_unit": (str, "N-m"),
    "position_b": (list, [0.61, 0.184, 0.0]),
    "rotation_b": (list, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
    "sign": (NUMBER, 1.0),
}
NATNET_SPEC: dict[str, tuple[type | tuple[type, ...], Any]] = {
    "system": (str, "natnet"),
    "host": (str, REQUIRED),
    "rigid_body_id": (int, REQUIRED),
    "command_port": (int, 1510),
    "data_port": (int, 1511),
    "multicast_group": (str, None),
    "interface": (str, "0.0.0.0"),
    "natnet_version": (str, "auto"),
    "up_axis": (str, "y"),
    "keepalive_s": (NUMBER, 1.0),
}
CORTEX_SPEC: dict[str, tuple[type | tuple[type, ...], Any]] = {
    "system": (str, "cortex"),
    "host": (str, REQUIRED),
    "body": (str, REQUIRED),
    "markers": (dict, REQUIRED),
    "request_port": (int, 1510),
    "multicast_group": (str, "225.1.1.1"),
    "multicast_port": (int, 1001),
    "interface": (str, "0.0.0.0"),
    "units": (str, "mm"),
    "up_axis": (str, "z"),
    "frame_rate_hz": (NUMBER, 200.0),
    "max_fit_residual_m": (NUMBER, 0.005),
}
ROS_SPEC: dict[str, tuple[type | tuple[type, ...], Any]] = {
    "url": (str, REQUIRED),
    "base_topic": (str, "/cmd_vel"),
    "joint_command_timeout_s": (NUMBER, 0.05),
    "settle_s": (NUMBER, 0.3),
    "robot_state_max_age_s": (NUMBER, 0.2),
    "command_max_age_s": (NUMBER, 0.002),
    "gap_margin_s": (NUMBER, 0.01),
    "send_wait_max_s": (NUMBER, 0.1),
}
ARM_SAFETY_SPEC: dict[str, tuple[type | tuple[type, ...], Any]] = {
    "torque_limit_fraction": (NUMBER, 1.0),
    "torque_rate_per_s": (NUMBER, 10.0),
    "ramp_speed_radps": (NUMBER, 0.4),
    "min_ramp_s": (NUMBER, 1.0),
    "torque_cap_nm": (list, list(PERSON_TORQUE_CAP_NM)),
    "blocked_after_s": (NUMBER, 1.0),
    "grip_force_cap_n": (NUMBER, 120.0),
    "grip_torque_cap_nm": (NUMBER, 25.0),
}
TABLET_SPEC: dict[str, tuple[type | tuple[type, ...], Any]] = {
    "url": (str, REQUIRED),
    "ready_timeout_s": (NUMBER, 10.0),
}
MONITOR_SPEC: dict[str, tuple[type | tuple[type, ...], Any]] = {
    "required": (bool, True),
    "silence_s": (NUMBER, 0.03),
    "hold_s": (NUMBER, 1.0),
    "rate_hz": (NUMBER, 100.0),
    "ready_timeout_s": (NUMBER, 10.0),
}
REALTIME_SPEC: dict[str, tuple[type | tuple[type, ...], Any]] = {
    "scheduler": (str, "fifo"),
    "priority": (int, 40),
    "lock_memory": (bool, True),
    "cpu": (int, -1),
}
TIMING_SPEC: dict[str, tuple[type | tuple[type, ...], Any]] = {
    "probe_s": (NUMBER, 0.5),
    "probe_tries": (int, 3),
    "timeout_missed_cycles": (int, 10),
    "timeout_max_s": (NUMBER, 0.1),
}
# A stale-data limit is at least 5 of the 500 Hz loop's ticks and at most half a second.
STALE_DATA_RANGE_S = (0.01, 0.5)
HARDWARE_SPEC: dict[str, tuple[type | tuple[type, ...], Any]] = {
    "netft": (dict, REQUIRED),
    "mocap": (dict, REQUIRED),
    "ros": (dict, REQUIRED),
    "arm_safety": (dict, {}),
    "tablet": (dict, None),
    "safety_monitor": (dict, {}),
    "realtime": (dict, {}),
    "timing": (dict, {}),
    "dry_run": (bool, False),
    "base_offset_b": (list, [1.05, 0.0, 0.0]),
    "base_yaw_rel_rad": (NUMBER, math.pi),
    "stale_joints_s": (NUMBER, 0.1),
    "stale_ft_s": (NUMBER, 0.05),
    "stale_pose_s": (NUMBER, 0.05),
    "bias_at_start": (bool, True),
    "odom_topic": (str, "/odom"),
    "base_watchdog_max_s": (NUMBER, 0.6),
}


@dataclass(frozen=True)
class NetFTConfig:
    host: str
    port: int = 49152
    http_port: int = 80
    counts_per_force: float | None = None
    counts_per_torque: float | None = None
    force_unit: str = "N"
    torque_unit: str = "N-m"
    position_b: tuple[float, float, float] = (0.61, 0.184, 0.0)
    rotation_b: tuple[tuple[float, ...], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    sign: float = 1.0

    def calibration(self) -> NetFTCalibration | None:
        if self.counts_per_force is None and self.counts_per_torque is None:
            return None
        if self.counts_per_force is None or self.counts_per_torque is None:
            raise ConfigError("netft: give both counts_per_force and counts_per_torque, or neither (read from the box)")
        return NetFTCalibration(self.counts_per_force, self.counts_per_torque, self.force_unit, self.torque_unit)


@dataclass(frozen=True)
class HardwareConfig:
    netft: dict[str, NetFTConfig]
    mocap: dict[str, Any]
    ros: dict[str, Any]
    dry_run: bool = False
    base_offset_b: tuple[float, float, float] = (1.05, 0.0, 0.0)
    base_yaw_rel_rad: float = math.pi
    arm: ArmConfig = field(default_factory=ArmConfig)
    arm_safety: ArmSafetyConfig = field(default_factory=ArmSafetyConfig)
    tablet: dict[str, Any] | None = None
    stale_joints_s: float = 0.1
    # The safety layer's stale-data limits (s): an F/T box or the motion capture silent longer stops the robot.
    stale_ft_s: float = 0.05
    stale_pose_s: float = 0.05
    bias_at_start: bool = True
    safety_monitor: SafetyMonitorConfig = field(default_factory=SafetyMonitorConfig)
    odom_topic: str = "/odom"
    base_watchdog_max_s: float = 0.6
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    # The TOML this came from (its base watchdog measurement lies beside it).
    source: str | None = None


def load_hardware_config(path: str | Path) -> HardwareConfig:
    try:
        raw = tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    return dataclasses.replace(hardware_config(raw.get("hardware", raw)), source=str(path))


def _mocap_config(values: Any) -> dict[str, Any]:
    """``[hardware.mocap]`` checked against its system's fields (NatNet's by default)."""
    system = values.get("system", "natnet") if isinstance(values, dict) else "natnet"
    if system not in MOTION_CAPTURE:
        raise ConfigError(f"hardware.mocap.system: unknown {system!r}; known: {', '.join(MOTION_CAPTURE)}")
    _driver, spec, check = MOTION_CAPTURE[system]
    mocap = _typed("hardware.mocap", values, spec)
    if mocap["up_axis"] not in ("y", "z"):
        raise ConfigError(f"hardware.mocap.up_axis must be 'y' or 'z', got {mocap['up_axis']!r}")
    check(mocap)
    return {k: v for k, v in mocap.items() if v is not None}


def _check_natnet(mocap: dict[str, Any]) -> None:
    if mocap["natnet_version"] != "auto":
        try:
            parse_version(mocap["natnet_version"])
        except ValueError as exc:
            raise ConfigError(f"hardware.mocap.natnet_version: {exc}") from None


def _check_cortex(mocap: dict[str, Any]) -> None:
    try:
        board_markers(mocap["markers"])
    except ValueError as exc:
        raise ConfigError(f"hardware.mocap.markers: {exc}") from None
    if mocap["units"] not in ("mm", "m"):
        raise ConfigError(f"hardware.mocap.units must be 'mm' or 'm', got {mocap['units']!r}")
    if not 50.0 <= float(mocap["frame_rate_hz"]) <= 2000.0:
        raise ConfigError(
            f"hardware.mocap.frame_rate_hz must be Cortex's capture rate (50-2000 Hz), got {mocap['frame_rate_hz']}"
        )


# Motion capture systems by [hardware.mocap] system: the driver, its configuration's fields and
# the check of their values.
MOTION_CAPTURE: dict[
    str,
    tuple[
        Callable[..., MotionCapture], dict[str, tuple[type | tuple[type, ...], Any]], Callable[[dict[str, Any]], None]
    ],
] = {
    "natnet": (NatNetClient, NATNET_SPEC, _check_natnet),
    "cortex": (CortexClient, CORTEX_SPEC, _check_cortex),
}


def hardware_config(hw: dict[str, Any]) -> HardwareConfig:
    """The hardware TOML's ``[hardware]`` table, validated: every missing device, unknown key,
    wrong type and unknown NatNet version is named before anything connects.

    Raises:
        ConfigError: naming the field.
    """
    if "netft" not in hw or not hw.get("netft"):
        raise ConfigError("hardware.netft: configure the F/T boxes ([hardware.netft.left], [hardware.netft.right])")
    top = _typed("hardware", hw, HARDWARE_SPEC)
    netft = {}
    for name, values in top["netft"].items():
        section = f"hardware.netft.{name}"
        fields_ = _typed(section, values, NETFT_SPEC)
        fields_["position_b"] = _vector(f"{section}.position_b", fields_["position_b"], 3)
        rows = fields_["rotation_b"]
        if not (isinstance(rows, list) and len(rows) == 3):
            raise ConfigError(f"{section}.rotation_b must be a 3x3 rotation matrix, got {rows!r}")
        fields_["rotation_b"] = tuple(_vector(f"{section}.rotation_b[{i}]", r, 3) for i, r in enumerate(rows))
        for key in ("port", "http_port"):
            if not 0 < fields_[key] < 65536:
                raise ConfigError(f"{section}.{key} must be a port (1-65535), got {fields_[key]}")
        cfg = NetFTConfig(**fields_)
        rot = np.asarray(cfg.rotation_b, dtype=float)
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6):
            raise ConfigError(f"{section}.rotation_b must be a 3x3 rotation matrix")
        if float(np.linalg.det(rot)) < 0.0:
            raise ConfigError(
                f"{section}.rotation_b is a reflection (determinant -1), not a sensor's mounting: one axis is flipped "
                "(use sign = -1 for a sensor that reports the opposite wrench)"
            )
        netft[name] = cfg
    missing = sorted({"left", "right"} - set(netft))
    if missing:
        raise ConfigError(
            f"hardware.netft: no [hardware.netft.{missing[0]}] (both grips, left and right, need a sensor)"
        )
    mocap = _mocap_config(top["mocap"])
    ros = _typed("hardware.ros", top["ros"], ROS_SPEC)
    if not ros["url"].startswith(("ws://", "wss://")):
        raise ConfigError(f"hardware.ros.url must be a websocket address (ws://host:9090), got {ros['url']!r}")
    arm_values = _typed("hardware.arm_safety", top["arm_safety"], ARM_SAFETY_SPEC)
    caps = _vector("hardware.arm_safety.torque_cap_nm", arm_values.pop("torque_cap_nm"), 7)
    arm_safety = ArmSafetyConfig(**{k: float(v) for k, v in arm_values.items()}, torque_cap_nm=caps)
    tablet = None if top["tablet"] is None else _typed("hardware.tablet", top["tablet"], TABLET_SPEC)
    monitor_values = _typed("hardware.safety_monitor", top["safety_monitor"], MONITOR_SPEC)
    monitor = SafetyMonitorConfig(
        required=bool(monitor_values["required"]),
        silence_s=float(monitor_values["silence_s"]),
        hold_s=float(monitor_values["hold_s"]),
        rate_hz=float(monitor_values["rate_hz"]),
        ready_timeout_s=float(monitor_values["ready_timeout_s"]),
    )
    timing = _typed("hardware.timing", top["timing"], TIMING_SPEC)
    ox, oy, oz = _vector("hardware.base_offset_b", top["base_offset_b"], 3)
    stale = float(top["stale_joints_s"])
    if not stale > 0:
        raise ConfigError(f"hardware.stale_joints_s must be > 0, got {stale}")
    for name in ("stale_ft_s", "stale_pose_s"):
        if not STALE_DATA_RANGE_S[0] <= float(top[name]) <= STALE_DATA_RANGE_S[1]:
            low, high = STALE_DATA_RANGE_S
            raise ConfigError(f"hardware.{name} must be within {low}-{high} s, got {top[name]}")
    return HardwareConfig(
        netft=netft,
        mocap=mocap,
        ros=ros,
        dry_run=top["dry_run"],
        base_offset_b=(ox, oy, oz),
        base_yaw_rel_rad=float(top["base_yaw_rel_rad"]),
        arm_safety=arm_safety,
        tablet=tablet,
        stale_joints_s=stale,
        stale_ft_s=float(top["stale_ft_s"]),
        stale_pose_s=float(top["stale_pose_s"]),
        bias_at_start=top["bias_at_start"],
        safety_monitor=monitor,
        odom_topic=top["odom_topic"],
        base_watchdog_max_s=float(top["base_watchdog_max_s"]),
        realtime=RealtimeConfig(**_typed("hardware.realtime", top["realtime"], REALTIME_SPEC)),
        timing=TimingConfig(
            probe_s=float(timing["probe_s"]),
            probe_tries=int(timing["probe_tries"]),
            timeout_missed_cycles=int(timing["timeout_missed_cycles"]),
            timeout_max_s=float(timing["timeout_max_s"]),
        ),
    )


class Tablet:
    """The leader's tablet over HTTP/JSON: ``PUT /task`` shows a trial's task (the tablet answers
    ``ready`` once the leader is at the start), ``POST /task/go`` starts it, ``GET /task`` reports
    ``done`` (the leader's "done"), ``DELETE /task`` clears it."""

    def __init__(self, url: str, ready_timeout_s: float = 10.0) -> None:
        self.url = url.rstrip("/")
        self.ready_timeout_s = float(ready_timeout_s)

    def _call(self, method: str, path: str, body: dict[str, Any] | None = None) -> dict[str, Any]:
        data = None if body is None else json.dumps(body).encode()
        request = urllib.request.Request(
            self.url + path, data=data, method=method, headers={"Content-Type": "application/json"}
        )
        try:
            with urllib.request.urlopen(request, timeout=2.0) as response:
                text = response.read()
        except (urllib.error.URLError, OSError, TimeoutError) as exc:
            raise DeviceError(f"the leader's tablet at {self.url}: {exc}") from None
        try:
            out = json.loads(text or b"{}")
        except ValueError:
            raise DeviceError(f"the leader's tablet at {self.url} answered no JSON") from None
        return out if isinstance(out, dict) else {}

    def show(self, task: dict[str, Any]) -> None:
        """Show the task and wait until the tablet says the leader is ready."""
        self._call("PUT", "/task", task)
        deadline = time.monotonic() + self.ready_timeout_s
        while not self._call("GET", "/task").get("ready"):
            if time.monotonic() > deadline:
                raise DeviceError(f"the leader's tablet did not report ready within {self.ready_timeout_s} s")
            time.sleep(0.02)

    def go(self) -> None:
        self._call("POST", "/task/go", {})

    def done(self, trial_id: str) -> bool:
        state = self._call("GET", "/task")
        return bool(state.get("done")) and state.get("trial_id") == trial_id

    def clear(self) -> None:
        self._call("DELETE", "/task")


class _DoneWatch:
    """Asks the leader's tablet every ``every_s`` whether the trial is done, on a thread of its
    own (an HTTP call is milliseconds: never in the 500 Hz loop); a tablet that does not answer
    is asked again."""

    def __init__(self, tablet: Tablet, trial_id: str, every_s: float = 0.1) -> None:
        self.tablet, self.trial_id, self.every_s = tablet, trial_id, every_s
        self.said = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="tablet-done", daemon=True)
        self._thread.start()

    def _watch(self) -> None:
        while not self._stop.wait(self.every_s):
            with contextlib.suppress(DeviceError):
                if self.tablet.done(self.trial_id):
                    self.said.set()
                    return

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=3.0)


class HardwareBackend(Backend):
    def __init__(self, config: HardwareConfig, *, dry_run: bool | None = None) -> None:
        self.config = config
        self.dry_run = config.dry_run if dry_run is None else dry_run
        self.t0 = time.monotonic()
        clock = self.clock
        self.sensors = {
            name: NetFTDriver(name, c.host, c.port, calibration=c.calibration(), http_port=c.http_port, clock=clock)
            for name, c in config.netft.items()
        }
        self._rot = {name: np.asarray(c.rotation_b, dtype=float) * c.sign for name, c in config.netft.items()}
        self.sensor_positions_b: dict[str, FloatArray] = {
            name: np.asarray(c.position_b, dtype=float) for name, c in config.netft.items()
        }
        m = {k: v for k, v in config.mocap.items() if k != "system"}
        self.mocap: MotionCapture = MOTION_CAPTURE[config.mocap.get("system", "natnet")][0](clock=clock, **m)
        self.robot = BaxterBase(clock=clock, **config.ros)
        self.tablet = Tablet(**config.tablet) if config.tablet else None
        self._done_watch: _DoneWatch | None = None
        self.arm = config.arm
        self.q_cmd = np.array(self.arm.q_cmd_left_rad + self.arm.q_cmd_right_rad)
        self.arms = ArmTorques(
            np.array(self.arm.kp_nm_per_rad * 2), np.array(self.arm.kd_nms_per_rad * 2), self.q_cmd, config.arm_safety
        )
        self.last_twist = BaseTwist()
        self._joints: JointSample | None = None
        self._good_joints: JointSample | None = None
        self.q_hold: FloatArray | None = None
        self.holding = False
        self.last_joint_command: JointCommandSent | None = None  # the joint command sent this tick
        self.joint_commands_sent = 0  # this trial's
        self.connected = False
        self.read_started: float | None = None
        self._twist_sent_t = -1e9
        self.monitor: MonitorLink | None = None
        # What the control process got of real-time scheduling (control/runtime/realtime.py).
        self.realtime: dict[str, Any] = {"scheduler": "not asked (only the control process itself asks)"}
        self.timing: dict[str, Any] | None = None  # the loop probe before the last trial, and the timeout it sized

    def clock(self) -> float:
        return time.monotonic() - self.t0

    def safety_config(self) -> SafetyConfig:
        """The safety layer's limits with this lab's grip caps (``[hardware.arm_safety]``) and
        stale-data limits (``stale_ft_s``, ``stale_pose_s``)."""
        return dataclasses.replace(
            SafetyConfig(),
            max_force_n=self.config.arm_safety.grip_force_cap_n,
            max_torque_nm=self.config.arm_safety.grip_torque_cap_nm,
            stale_ft_s=self.config.stale_ft_s,
            stale_pose_s=self.config.stale_pose_s,
        )

    def connect(self) -> None:
        """Open every device; on any failure release what was opened and re-raise."""
        try:
            for sensor in self.sensors.values():
                sensor.start()
            self.mocap.start()
            self.robot.start(read_only=self.dry_run)
            if not self.dry_run and self.config.safety_monitor.required:
                self.monitor = spawn(self.config.ros, self.config.safety_monitor)
        except Exception:
            self._release()
            raise
        self.connected = True

    def _release(self) -> None:
        if self.monitor is not None:
            with contextlib.suppress(Exception):
                self.monitor.close()
            self.monitor = None
        with contextlib.suppress(Exception):
            self.robot.client.close()
        with contextlib.suppress(Exception):
            self.mocap.stop()
        for sensor in self.sensors.values():
            with contextlib.suppress(Exception):
                sensor.stop()

    def disconnect(self) -> None:
        if not self.connected:
            return
        if not self.dry_run:
            with contextlib.suppress(DeviceError):
                self.hold()
        self.connected = False
        if self.dry_run:
            self.robot.client.close()
        else:
            self.robot.stop()  # a zero twist first
        self.mocap.stop()
        for sensor in self.sensors.values():
            sensor.stop()
        if self.monitor is not None:
            self.monitor.close()  # after the hold and the zero twist: disarmed, then stopped
            self.monitor = None

    # -- a trial ---------------------------------------------------------------------------
    def prepare(self, trial: dict[str, Any]) -> None:
        """Before a trial: show it on the leader's tablet (and wait for the leader), software-bias
        the F/T boxes at the resting load, check Baxter's state, set and read back its command
        timeout, check the safety monitor, and arm the soft start.

        Raises:
            DeviceError: a device that cannot do its part.
        """
        self.robot.client.reset_send_gaps()  # between trials no command is due
        self.joint_commands_sent = 0
        if self.tablet is not None:
            self.tablet.show({**trial, "control_pid": os.getpid()})  # the SITL lab's process faults act on it
        if self.config.bias_at_start:
            for sensor in self.sensors.values():
                sensor.bias()
        # Right before anything moves: Baxter enabled, not e-stopped, no error, its state fresh;
        # its command timeout set and read back; the safety monitor there and connected.
        self.robot.wait_for_state()
        self.robot.check()
        pose_problem = board_pose_problem(self.mocap.latest())
        if pose_problem is not None:
            raise DeviceError(pose_problem)
        # How well this machine keeps the 2 ms loop now, and Baxter's command timeout sized from it.
        # A busy moment passes: it refuses only when every one of ``probe_tries`` probes does.
        probes = 0
        while True:
            probes += 1
            timing = loop_timing(probe_loop(self.config.timing.probe_s), self.config.timing.probe_s)
            timeout, refused = command_timeout(timing, self.robot.joint_command_timeout_s, self.config.timing)
            if refused is None or probes >= self.config.timing.probe_tries:
                break
        self.timing = {**timing, "probes": probes, "joint_command_timeout_s": round(timeout, 4)}
        if refused is not None:
            raise DeviceError(refused)
        if not self.dry_run:
            self.robot.set_command_timeout(timeout)
        refused = watchdog_refusal(self.config.source, self.config.base_watchdog_max_s)
        if refused is not None and not self.dry_run:
            raise DeviceError(refused)
        if not self.dry_run and self.config.safety_monitor.required:
            if self.monitor is None:
                raise DeviceError("no safety monitor: a hardware trial does not start without it (connect() starts it)")
            self.monitor.ready(self.config.safety_monitor.hold_s + 1.0)  # a stop under way runs its course first
        self.arms.reset()
        self.holding = False
        self.q_hold = None
        self.read_started = None
        self.robot.client.reset_send_gaps()
        if self.tablet is not None:
            self.tablet.go()
            self._done_watch = _DoneWatch(self.tablet, str(trial.get("trial_id", "")))

    def end_trial(self) -> None:
        """After a trial: hold the robot (then the safety monitor stops watching; a hold that
        could not be sent is the monitor's to do) and clear the tablet."""
        try:
            self.hold()
        except DeviceError:
            pass  # hold() has asked the monitor
        else:
            if self.monitor is not None:
                self.monitor.disarm()
        if self._done_watch is not None:
            self._done_watch.close()
            self._done_watch = None
        if self.tablet is not None:
            with contextlib.suppress(DeviceError):
                self.tablet.clear()

    def leader_said_done(self) -> bool:
        """Whether the leader's tablet has reported this trial done (polled by its own thread,
        :class:`_DoneWatch`: the loop reads a flag)."""
        watch = self._done_watch
        return watch is not None and watch.said.is_set()

    # -- reading ---------------------------------------------------------------------------
    def _ft(self, name: str, sample: WrenchSample) -> WrenchSample:
        rot = self._rot[name]
        return WrenchSample(t=sample.t, force_n=rot @ sample.force_n, torque_nm=rot @ sample.torque_nm, seq=sample.seq)

    def _base_pose(self, pose: PoseSample | None) -> FloatArray | None:
        if pose is None:
            return None
        yaw = yaw_of_quat(pose.quaternion_xyzw)
        ox, oy, _ = self.config.base_offset_b
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array(
            [
                pose.position_m[0] + c * ox - s * oy,
                pose.position_m[1] + s * ox + c * oy,
                yaw + self.config.base_yaw_rel_rad,
            ]
        )

    def _check_joints(self, now: float) -> JointSample | None:
        """This tick's arm state; a stale (per arm, from arm joints only) state is a fault."""
        jt, states, times = self.robot.arm_state()
        limit = self.config.stale_joints_s
        if self.read_started is None:
            self.read_started = now
        for side, t in times.items():
            age = now - (t if t is not None else self.read_started)
            if age > limit:
                what = f"silent for {age:.3f} s" if t is not None else f"not reported within {limit} s"
                raise DeviceError(f"stale joint states: Baxter's {side} arm {what} (limit {limit} s)")
        if jt is None or states is None:
            return None
        arr = np.array(states)
        return JointSample(t=jt, q_rad=arr[:, 0], qd_radps=arr[:, 1], tau_nm=arr[:, 2])

    def read(self) -> Observation:
        now = self.clock()
        self._joints = None  # send() commands the impedance only from this tick's joint states
        if self.connected:
            if self.monitor is not None:
                self.monitor.check()  # first: when it has stopped the robot, that is what happened
            self.robot.check()
        ft = {}
        for name, sensor in self.sensors.items():
            sample = sensor.latest()
            if sample is not None:
                ft[name] = self._ft(name, sample)
        pose = self.mocap.latest()
        joints = self._check_joints(now) if self.connected else None
        self._joints = joints
        if joints is not None and np.all(np.isfinite(joints.q_rad)):
            self._good_joints = joints
        base = self._base_pose(pose)
        return Observation(
            t=now,
            ft=ft,
            sensor_positions_b=self.sensor_positions_b,
            pose=pose,
            joints=joints,
            base_twist=self.last_twist,
            base_pose_world=base if base is not None else np.full(3, np.nan),
        )

    @property
    def recorded_sensor_points_b(self) -> dict[str, FloatArray]:
        return self.sensor_positions_b

    def samples(self, obs: Observation) -> Iterator[Sample]:
        """Every F/T and motion-capture sample at its device's own rate, and the joint command
        sent this tick (its mode, then mode 3's torques or mode 1's hold angles)."""
        for channel, items in self.drain().items():
            for sample in items:
                yield channel, sample
        sent = self.last_joint_command
        if sent is not None:
            yield JointCommandSent.CHANNEL, sent

    def drain(self) -> dict[str, list[Any]]:
        """Every F/T and motion-capture sample since the last call, at the devices' own rates
        (F/T in the board frame): the trial file's raw channels."""
        out: dict[str, list[Any]] = {
            WrenchSample.channel_of(name): [self._ft(name, s) for s in sensor.drain()]
            for name, sensor in self.sensors.items()
        }
        out[PoseSample.CHANNEL] = self.mocap.drain()
        return out

    # -- commanding ------------------------------------------------------------------------
    def arm_torques(self, joints: JointSample | None, q_cmd: FloatArray) -> FloatArray | None:
        """Eq. torque_imp without the gravity term (the SDK adds it in torque mode), soft-started
        and limited (:class:`ArmTorques`)."""
        if joints is None or not (np.all(np.isfinite(joints.q_rad)) and np.all(np.isfinite(joints.qd_radps))):
            return None
        now = self.clock()
        self.arms.set_target(q_cmd, joints.q_rad, now)
        tau = self.arms.torques(joints.q_rad, joints.qd_radps, now)
        blocked = self.arms.blocked(now)
        if blocked is not None:
            raise DeviceError(blocked)
        return tau

    def _sent(self, t: float, mode: int, values: FloatArray) -> JointCommandSent:
        self.joint_commands_sent += 1
        return JointCommandSent(t, mode, values, self.joint_commands_sent)

    def hold(self, twist: BaseTwist | None = None) -> None:
        """Arms in position hold at the angles measured when the stop began, and ``twist`` (zero
        by default) to the base. Sends what the link allows; the first failure is raised."""
        self.last_joint_command = None
        if self.dry_run:
            return
        twist = twist or BaseTwist()
        if not self.holding:
            self.holding = True
            good = self._good_joints
            # Angles older than half a second are no place to hold: Baxter's own command timeout
            # holds the arm where it is instead.
            self.q_hold = good.q_rad.copy() if good is not None and self.clock() - good.t < 0.5 else None
        error: DeviceError | None = None
        try:
            self.robot.command_twist(twist.vx_mps, twist.vy_mps, twist.wz_radps)
            self.last_twist = twist
        except DeviceError as exc:
            error = exc
        if self.q_hold is not None:
            try:
                self.robot.hold_position(self.q_hold.tolist())
                self.last_joint_command = self._sent(self.clock(), POSITION_MODE, self.q_hold)
            except DeviceError as exc:
                error = error or exc
        if error is not None:
            error = self._first_cause(error)
            if self.monitor is not None:
                self.monitor.request_stop(f"the control process could not hold the robot: {error}")
            raise error

    def _first_cause(self, error: DeviceError) -> DeviceError:
        """A link's error just after the safety monitor stopped the robot is the monitor's doing
        (a stalled process resumes mid-tick and finds its messages waiting): its reason first,
        as at the top of each tick (:meth:`read`)."""
        if self.monitor is not None:
            try:
                self.monitor.check()
            except DeviceError as fired:
                return fired
        return error

    def send(self, command: Command) -> Command:
        if command.arm_q_cmd is not None:
            self.q_cmd = np.asarray(command.arm_q_cmd, dtype=float)
        twist = command.twist
        if self.dry_run:
            return Command(
                twist=BaseTwist(), arm_q_cmd=command.arm_q_cmd, mode=command.mode, stop=command.stop
            )  # the trial's metadata says dry_run
        if command.stop is not None or self.holding:
            self.hold(twist)
            if self.monitor is not None:
                self.monitor.beat()
            return Command(twist=twist, arm_q_cmd=command.arm_q_cmd, mode=command.mode, stop=command.stop)
        torques = self.arm_torques(self._joints, self.q_cmd)
        self.last_joint_command = None
        now = self.clock()
        try:
            if torques is not None:
                self.robot.command_torques(torques.tolist())
                self.last_joint_command = self._sent(now, TORQUE_MODE, torques)
            if twist != self.last_twist or now - self._twist_sent_t >= TWIST_RENEW_S:
                self.robot.command_twist(twist.vx_mps, twist.vy_mps, twist.wz_radps)
                self.last_twist, self._twist_sent_t = twist, now
        except DeviceError as exc:
            raise self._first_cause(exc) from None
        if self.monitor is not None:
            self.monitor.beat()  # the loop is alive: the monitor watches for its silence
        return Command(twist=twist, arm_q_cmd=command.arm_q_cmd, mode=command.mode)

    def status(self) -> dict[str, Any]:
        robot = self.robot
        return {
            "dry_run": self.dry_run,
            "netft": {name: s.stats_json() for name, s in self.sensors.items()},
            "mocap": self.mocap.stats_json(),
            "safety_monitor": None
            if self.monitor is None
            else {"address": list(self.monitor.address), "armed": self.monitor.armed, "fired": self.monitor.fired},
            "base_watchdog": load_watchdog(self.config.source) or "unmeasured (comanip hardware check --watchdog)",
            "realtime": self.realtime,
            "timing_before_trial": self.timing,
            "ros": {
                "connected": robot.client.connected,
                "lost_reason": robot.client.lost_reason,
                "errors": list(robot.client.errors[:5]),
                "joint_states": len(robot.joint_states),
                "arm_messages": {side: a.messages for side, a in robot.arms.items()},
                "other_joint_messages": robot.other_joint_messages,
                "robot_state": robot.robot_state,
                "commands_sent": robot.commands_sent,
                "holds_sent": robot.holds_sent,
                "messages_sent": robot.client.sent,
                "stale_commands_dropped": robot.client.stale_dropped,
                "largest_send_gap_ms": {
                    topic: round(1000 * gap, 1) for topic, gap in robot.client.largest_send_gap_s.items()
                },
                "max_abs_torque_nm": [round(float(v), 3) for v in self.arms.max_abs_tau],
            },
        }
