"""The estimation stage of the loop: raw samples in, the board's state and wrenches out.

Per tick, only streams that delivered a new sample are processed (F/T at 100 Hz, motion capture
at 200 Hz), each at its own rate; every output array is preallocated and updated in place.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control.config import GRAVITY_MPS2, BoardConfig, SensorConfig
from control.estimation.filters import LowPass2
from control.estimation.wrench import external_wrench, wrench_at_centre
from control.geometry import quat_to_matrix, wrap_angle
from control.types import Observation
from control.validate import positive


@dataclass(frozen=True)
class EstimatorConfig:
    """Filter cut-offs (the paper: forces near 20 Hz; velocity through a 2nd-order low-pass)."""

    force_cutoff_hz: float = 20.0
    twist_cutoff_hz: float = 10.0
    accel_cutoff_hz: float = 5.0
    sensor_torques: bool = True
    inertial_partner_model: bool = False

    def __post_init__(self) -> None:
        positive("force_cutoff_hz", self.force_cutoff_hz)
        positive("twist_cutoff_hz", self.twist_cutoff_hz)
        positive("accel_cutoff_hz", self.accel_cutoff_hz)


class Estimate:
    """What the estimator knows after a tick (all in the board frame, SI units).

    Attributes:
        robot_wrench: wrench the robot applies to the board, about its centre, filtered (6,).
        robot_wrench_rate: time derivative of ``robot_wrench`` (6,).
        partner_wrench: wrench the partner applies, about the centre: Newton-Euler on the board,
            ``W_partner = W_e - W_robot`` (or ``-W_robot`` less gravity when not inertial) (6,).
        partner_wrench_rate: its time derivative (6,).
        interaction_wrench: Eq. ftot/calc_int_tq for the measured sensors, ``W_i = W_t - W_e``
            with ``W_t`` the robot's wrench and ``W_e`` the external one (6,).
        external_wrench: the wrench that moves the board, Eqs. fext/torque_eq (6,).
        twist: board twist (vx, vy, vz, wx, wy, wz), filtered: the NNPC input (6,).
        accel: board linear and angular acceleration, filtered (6,).
        base_offset_b: robot base position relative to the board centre, board frame (3,).
        base_yaw_rel: base yaw minus board yaw (rad).
        ft_time, pose_time: time of the newest F/T and pose sample used (-inf before any).
        valid: at least one F/T sample of every sensor and two poses have arrived.
    """

    def __init__(self) -> None:
        self.robot_wrench = np.zeros(6)
        self.robot_wrench_rate = np.zeros(6)
        self.partner_wrench = np.zeros(6)
        self.partner_wrench_rate = np.zeros(6)
        self.interaction_wrench = np.zeros(6)
        self.external_wrench = np.zeros(6)
        self.twist = np.zeros(6)
        self.accel = np.zeros(6)
        self.base_offset_b = np.zeros(3)
        self.base_yaw_rel = math.pi
        self.board_rotation = np.eye(3)
        self.board_yaw = 0.0
        self.ft_time = -math.inf
        self.pose_time = -math.inf
        self.valid = False


class Estimator:
    """Streaming estimator for one trial; :meth:`update` once per tick."""

    def __init__(
        self,
        board: BoardConfig,
        sensors: SensorConfig,
        config: EstimatorConfig | None = None,
        sensor_names: tuple[str, ...] = ("left", "right"),
    ) -> None:
        self.config = config or EstimatorConfig()
        self.board = board
        self.sensors = sensors
        self.names = sensor_names
        self.mass = board.mass_kg
        self.inertia = board.inertia_diag_kgm2()
        self.reset()

    def reset(self) -> None:
        """Forget every sample (start of a trial); buffers are allocated here, not in the loop."""
        cfg, sensors = self.config, self.sensors
        self.ft_lp = LowPass2(cfg.force_cutoff_hz, sensors.ft_rate_hz, 6)
        self.twist_lp = LowPass2(cfg.twist_cutoff_hz, sensors.mocap_rate_hz, 6)
        self.accel_lp = LowPass2(cfg.accel_cutoff_hz, sensors.mocap_rate_hz, 6)
        self.est = Estimate()
        n = len(self.names)
        self._forces = np.zeros((n, 3))
        self._torques = np.zeros((n, 3))
        self._points = np.zeros((n, 3))
        self._raw_wrench = np.zeros(6)
        self._prev_wrench = np.zeros(6)
        self._prev_partner = np.zeros(6)
        self._seq = dict.fromkeys(self.names, -1)
        self._pose_seq = -1
        self._prev_pos = np.zeros(3)
        self._prev_rot = np.eye(3)
        self._rot = np.eye(3)
        self._raw_twist = np.zeros(6)
        self._prev_twist = np.zeros(6)
        self._raw_accel = np.zeros(6)
        self._prev_pose_t = -math.inf
        self._gravity_w = np.array([0.0, 0.0, -GRAVITY_MPS2])
        self._gravity_b = np.zeros(3)
        self._ext = np.zeros(6)
        self._poses = 0
        self._prev_ft_t = -math.inf

    def update(self, obs: Observation) -> Estimate:
        est = self.est
        self._update_pose(obs)
        self._update_ft(obs)
        if obs.base_pose_world is not None and self._poses > 0:
            bx, by, byaw = obs.base_pose_world
            board_pos = self._prev_pos
            d = np.array([bx - board_pos[0], by - board_pos[1], 0.0])
            est.base_offset_b[:] = self._rot.T @ d
            est.base_yaw_rel = wrap_angle(byaw - est.board_yaw)
        est.valid = self._poses >= 2 and all(s >= 0 for s in self._seq.values())
        return est

    def _update_pose(self, obs: Observation) -> None:
        pose = obs.pose
        if pose is None or pose.seq == self._pose_seq:
            return
        est = self.est
        self._pose_seq = pose.seq
        rot = quat_to_matrix(pose.quaternion_xyzw, self._rot)
        if self._poses > 0 and pose.t > self._prev_pose_t:
            dt = pose.t - self._prev_pose_t
            # Linear velocity in the board frame; angular from R_prev^T R = exp([w] dt).
            self._raw_twist[:3] = rot.T @ ((pose.position_m - self._prev_pos) / dt)
            rel = self._prev_rot.T @ rot
            self._raw_twist[3] = (rel[2, 1] - rel[1, 2]) / (2.0 * dt)
            self._raw_twist[4] = (rel[0, 2] - rel[2, 0]) / (2.0 * dt)
            self._raw_twist[5] = (rel[1, 0] - rel[0, 1]) / (2.0 * dt)
            twist = self.twist_lp.step(self._raw_twist)
            if self._poses > 1:
                np.subtract(twist, self._prev_twist, out=self._raw_accel)
                self._raw_accel /= dt
                est.accel[:] = self.accel_lp.step(self._raw_accel)
            self._prev_twist[:] = twist
            est.twist[:] = twist
        self._prev_pos[:] = pose.position_m
        self._prev_rot[:] = rot
        self._prev_pose_t = pose.t
        self._poses += 1
        est.pose_time = pose.t
        est.board_rotation[:] = rot
        est.board_yaw = math.atan2(rot[1, 0], rot[0, 0])

    def _update_ft(self, obs: Observation) -> None:
        fresh = False
        for i, name in enumerate(self.names):
            sample = obs.ft.get(name)
            if sample is None or sample.seq == self._seq[name]:
                continue
            self._seq[name] = sample.seq
            self._forces[i] = sample.force_n
            self._torques[i] = sample.torque_nm
            self._points[i] = obs.sensor_positions_b[name]
            fresh = True
            self.est.ft_time = max(self.est.ft_time, sample.t)
        if not fresh or any(s < 0 for s in self._seq.values()):
            return
        est = self.est
        wrench_at_centre(
            self._forces, self._torques, self._points, self._raw_wrench, sensor_torques=self.config.sensor_torques
        )
        filtered = self.ft_lp.step(self._raw_wrench)
        rate_dt = self._ft_dt()
        np.subtract(filtered, self._prev_wrench, out=est.robot_wrench_rate)
        est.robot_wrench_rate /= rate_dt
        self._prev_wrench[:] = filtered
        est.robot_wrench[:] = filtered
        np.matmul(est.board_rotation.T, self._gravity_w, out=self._gravity_b)
        if self.config.inertial_partner_model:
            external_wrench(
                self.mass, self.inertia, est.accel[:3], self._gravity_b, est.twist[3:], est.accel[3:], self._ext
            )
        else:
            self._ext[:3] = -self.mass * self._gravity_b
            self._ext[3:] = 0.0
        est.external_wrench[:] = self._ext
        np.subtract(self._ext, filtered, out=est.partner_wrench)
        np.subtract(est.partner_wrench, self._prev_partner, out=est.partner_wrench_rate)
        est.partner_wrench_rate /= rate_dt
        self._prev_partner[:] = est.partner_wrench
        # Eqs. ftot / calc_int_tq: what the sensors carry beyond what moves the board.
        np.subtract(filtered, self._ext, out=est.interaction_wrench)

    def _ft_dt(self) -> float:
        t, prev = self.est.ft_time, self._prev_ft_t
        self._prev_ft_t = t
        if math.isfinite(prev) and t > prev:
            return t - prev
        return 1.0 / self.sensors.ft_rate_hz
