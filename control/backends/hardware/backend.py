"""The lab's hardware behind the same backend contract as the pybullet lab.

Two Net F/T boxes (the robot's grips), the board's rigid body from motion capture, Baxter's arms
and the base through rosbridge. ``read()`` gives the newest sample of every stream stamped on
arrival with the backend's clock; ``send()`` commands the arms' joint impedance (Eq. torque_imp,
``tau = Kp (q_cmd - q) - Kd qdot``; the Baxter SDK adds gravity compensation in torque mode) and
the base twist. ``dry_run`` reads every sensor and commands nothing. A device that fails hard
(rosbridge lost) raises :class:`DeviceError` from ``read``/``send``; :func:`run_loop` turns it
into a safety stop.

Configuration (TOML, ``comanip hardware check --config FILE``)::

    [hardware]
    dry_run = false
    base_offset_b = [1.05, 0.0, 0.0]    # base centre relative to the board centre, board frame (m)
    base_yaw_rel_rad = 3.14159           # Baxter faces the leader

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

    [hardware.ros]
    url = "ws://192.168.1.30:9090"
    base_topic = "/cmd_vel"
    joint_command_timeout_s = 0.05
"""

from __future__ import annotations

import math
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from control.backends.base import Backend
from control.backends.hardware.mocap import MOTION_CAPTURE, MotionCapture
from control.backends.hardware.netft import DeviceError, NetFTCalibration, NetFTDriver
from control.backends.hardware.ros import BaxterBase
from control.config import ArmConfig
from control.errors import ConfigError
from control.types import BaseTwist, Command, FloatArray, JointSample, Observation, PoseSample, WrenchSample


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


def load_hardware_config(path: str | Path) -> HardwareConfig:
    try:
        raw = tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    return hardware_config(raw.get("hardware", raw))


def hardware_config(hw: dict[str, Any]) -> HardwareConfig:
    known = {"netft", "mocap", "ros", "dry_run", "base_offset_b", "base_yaw_rel_rad"}
    unknown = sorted(set(hw) - known)
    if unknown:
        raise ConfigError(f"hardware: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    sensors = hw.get("netft") or {}
    if not sensors:
        raise ConfigError("hardware.netft: configure the F/T boxes ([hardware.netft.left], [hardware.netft.right])")
    netft = {}
    for name, values in sensors.items():
        try:
            fields: dict[str, Any] = {k: tuple(map(tuple, v)) if k == "rotation_b" else tuple(v) if k == "position_b" else v for k, v in values.items()}
            cfg = NetFTConfig(**fields)
        except TypeError as exc:
            raise ConfigError(f"hardware.netft.{name}: {exc}") from None
        rot = np.asarray(cfg.rotation_b, dtype=float)
        if rot.shape != (3, 3) or not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6):
            raise ConfigError(f"hardware.netft.{name}.rotation_b must be a 3x3 rotation matrix")
        netft[name] = cfg
    mocap = dict(hw.get("mocap") or {})
    if mocap.get("system", "natnet") not in MOTION_CAPTURE:
        raise ConfigError(f"hardware.mocap.system: unknown {mocap.get('system')!r}; known: {', '.join(MOTION_CAPTURE)}")
    for key in ("host", "rigid_body_id"):
        if key not in mocap:
            raise ConfigError(f"hardware.mocap.{key} is required")
    ros = dict(hw.get("ros") or {})
    if "url" not in ros:
        raise ConfigError("hardware.ros.url is required (the rosbridge websocket, e.g. ws://baxter:9090)")
    ox, oy, oz = (float(v) for v in hw.get("base_offset_b", (1.05, 0.0, 0.0)))
    return HardwareConfig(netft=netft, mocap=mocap, ros=ros, dry_run=bool(hw.get("dry_run", False)), base_offset_b=(ox, oy, oz), base_yaw_rel_rad=float(hw.get("base_yaw_rel_rad", math.pi)))


class HardwareBackend(Backend):
    def __init__(self, config: HardwareConfig, *, dry_run: bool | None = None) -> None:
        self.config = config
        self.dry_run = config.dry_run if dry_run is None else dry_run
        self.t0 = time.monotonic()
        clock = self.clock
        self.sensors = {name: NetFTDriver(name, c.host, c.port, calibration=c.calibration(), http_port=c.http_port, clock=clock) for name, c in config.netft.items()}
        self._rot = {name: np.asarray(c.rotation_b, dtype=float) * c.sign for name, c in config.netft.items()}
        self.sensor_positions_b: dict[str, FloatArray] = {name: np.asarray(c.position_b, dtype=float) for name, c in config.netft.items()}
        m = {k: v for k, v in config.mocap.items() if k != "system"}
        self.mocap: MotionCapture = MOTION_CAPTURE[config.mocap.get("system", "natnet")](clock=clock, **m)
        self.robot = BaxterBase(clock=clock, **config.ros)
        self.arm = config.arm
        self.q_cmd = np.array(self.arm.q_cmd_left_rad + self.arm.q_cmd_right_rad)
        self.kp = np.array(self.arm.kp_nm_per_rad * 2)
        self.kd = np.array(self.arm.kd_nms_per_rad * 2)
        self.last_twist = BaseTwist()
        self._joints: JointSample | None = None
        self.connected = False

    def clock(self) -> float:
        return time.monotonic() - self.t0

    def connect(self) -> None:
        for sensor in self.sensors.values():
            sensor.start()
        self.mocap.start()
        self.robot.start(read_only=self.dry_run)
        self.connected = True

    def disconnect(self) -> None:
        if not self.connected:
            return
        self.connected = False
        if self.dry_run:
            self.robot.client.close()
        else:
            self.robot.stop()  # a zero twist first
        self.mocap.stop()
        for sensor in self.sensors.values():
            sensor.stop()

    def _ft(self, name: str, sample: WrenchSample) -> WrenchSample:
        rot = self._rot[name]
        return WrenchSample(t=sample.t, force_n=rot @ sample.force_n, torque_nm=rot @ sample.torque_nm, seq=sample.seq)

    def _base_pose(self, pose: PoseSample | None) -> FloatArray | None:
        if pose is None:
            return None
        x, y, z, w = pose.quaternion_xyzw
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        ox, oy, _ = self.config.base_offset_b
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([pose.position_m[0] + c * ox - s * oy, pose.position_m[1] + s * ox + c * oy, yaw + self.config.base_yaw_rel_rad])

    def read(self) -> Observation:
        if not self.robot.client.connected and self.connected:
            raise DeviceError(self.robot.client.lost_reason or "rosbridge is not connected")
        ft = {}
        for name, sensor in self.sensors.items():
            sample = sensor.latest()
            if sample is not None:
                ft[name] = self._ft(name, sample)
        pose = self.mocap.latest()
        jt, states = self.robot.arm_state()
        joints = None
        if jt is not None and states is not None:
            arr = np.array(states)
            joints = JointSample(t=jt, q_rad=arr[:, 0], qd_radps=arr[:, 1], tau_nm=arr[:, 2])
        self._joints = joints  # send() commands the impedance from the same tick's joint states
        base = self._base_pose(pose)
        return Observation(
            t=self.clock(), ft=ft, sensor_positions_b=self.sensor_positions_b, pose=pose, joints=joints, base_twist=self.last_twist, base_pose_world=base if base is not None else np.full(3, np.nan)
        )

    def arm_torques(self, joints: JointSample | None, q_cmd: FloatArray) -> FloatArray | None:
        """Eq. torque_imp without the gravity term (the SDK adds it in torque mode)."""
        if joints is None:
            return None
        return self.kp * (q_cmd - joints.q_rad) - self.kd * joints.qd_radps

    def send(self, command: Command) -> Command:
        if command.arm_q_cmd is not None:
            self.q_cmd = np.asarray(command.arm_q_cmd, dtype=float)
        twist = command.twist
        if self.dry_run:
            return Command(twist=BaseTwist(), arm_q_cmd=command.arm_q_cmd, mode=f"dry-run:{command.mode}")
        torques = self.arm_torques(self._joints, self.q_cmd)
        if torques is not None:
            self.robot.command_torques(torques.tolist())
        self.robot.command_twist(twist.vx_mps, twist.vy_mps, twist.wz_radps)
        self.last_twist = twist
        return Command(twist=twist, arm_q_cmd=command.arm_q_cmd, mode=command.mode)

    def status(self) -> dict[str, Any]:
        return {
            "dry_run": self.dry_run,
            "netft": {name: s.stats.to_json() for name, s in self.sensors.items()},
            "mocap": self.mocap.stats_json(),
            "ros": {
                "connected": self.robot.client.connected,
                "lost_reason": self.robot.client.lost_reason,
                "joint_states": len(self.robot.joint_states),
                "commands_sent": self.robot.commands_sent,
                "messages_sent": self.robot.client.sent,
            },
        }
