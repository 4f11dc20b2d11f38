"""The pybullet lab: the board, Baxter on its mecanum base, sensors, and the human partners.

One physics step is one 2 ms tick of the 500 Hz loop. Per tick the lab

1. applies the human hands' forces at their handles (the leader at the -X end; in a human-human
   dyad the follower at the +X end),
2. drives the base: the commanded twist goes through the mecanum wheels (limits included) and
   the achieved twist drives Baxter's planar base joints,
3. runs the arms' joint impedance ``tau = Kp (q_cmd - q) - Kd qdot`` plus gravity compensation
   (Eq. torque_imp; pybullet's inverse dynamics stands in for Baxter's built-in compensation),
4. steps the physics and samples the sensors on the one simulation clock.

Baxter holds the board's +X end with both wrists. Each grip is a stiff 6-axis spring-damper
between the gripper frame and its handle (the sensor and its adapter, 20 kN/m and 1 kN·m/rad by
default); the wrench it applies to the board is exactly what that wrist's F/T sensor reads. (A rigid
pybullet constraint was tried first: its reported reaction is biased while the robot moves.)
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from time import perf_counter
from typing import Any

import numpy as np

from control.backends.sim.baxter_urdf import (
    ARM_JOINTS,
    BASE_JOINTS,
    BaseGeometry,
    RobotModelError,
    default_baxter_urdf,
    example_robot_data_share,
    fixed_chain_offset,
    rewrite_baxter_urdf,
)
from control.backends.sim.mecanum import MecanumDrive
from control.backends.sim.quiet import import_pybullet, quiet_native_output
from control.backends.sim.sensors import ForceTorqueModel, MocapModel, RateGate
from control.config import GRAVITY_MPS2, LabConfig
from control.geometry import quat_mul
from control.humans.body import BoardHistory, BoardState
from control.types import BaseTwist, FloatArray, JointSample, PoseSample, WrenchSample

SIDES = ("left", "right")


@dataclass(frozen=True)
class Grip:
    """One wrist's hold on its handle: the grip frame in the wrist's inertial frame and on the board.

    Stored as plain tuples (quaternions x, y, z, w) for the per-tick float arithmetic.
    """

    link: int
    offset: tuple[float, ...]
    quat_com: tuple[float, ...]
    point: tuple[float, ...]
    quat_b: tuple[float, ...]


@dataclass
class Channels:
    """Every sample the lab produced, per channel, in arrival order (for trial results)."""

    ft: dict[str, list[WrenchSample]] = field(default_factory=lambda: {"left": [], "right": []})
    mocap: list[PoseSample] = field(default_factory=list)
    joints: int = 0
    base_cmd: int = 0

    def counts(self) -> dict[str, int]:
        out = {f"ft_{name}": len(samples) for name, samples in self.ft.items()}
        out["mocap"] = len(self.mocap)
        out["joints"] = self.joints
        out["base_cmd"] = self.base_cmd
        return out


@dataclass
class StepTimes:
    """Wall-clock cost of each part of a tick, summed (only filled when profiling)."""

    physics: float = 0.0
    humans: float = 0.0
    sensors: float = 0.0
    robot: float = 0.0
    other: float = 0.0
    steps: int = 0


class SimLab:
    """A deterministic pybullet world for one trial.

    Args:
        config: the lab's configuration.
        robot: load Baxter as the follower (otherwise the +X end is left to a human follower).
        seed: seeds sensor noise and biases.
        grip_board: Baxter grips the board (off only to test the arms on their own).
    """

    def __init__(self, config: LabConfig, *, robot: bool, seed: int, grip_board: bool = True) -> None:
        self.config = config
        self.with_robot = robot
        self.grip_board = grip_board
        self.rng = np.random.default_rng(seed)
        self.dt = config.physics.dt_s
        self.t = 0.0
        self.steps = 0
        self.board_state = BoardState()
        self.history = BoardHistory(self.dt)
        self.channels = Channels()
        self.client = -1
        self._pb: Any = None
        self.last_ft: dict[str, WrenchSample] = {}
        self.last_pose: PoseSample | None = None
        self.last_joints: JointSample | None = None
        self.sensor_points_b: dict[str, FloatArray] = {}
        self.drive = MecanumDrive(config.mecanum)
        self.base_twist = BaseTwist()
        self.base_pose = np.zeros(3)
        self.joint_gate = RateGate(config.sensors.joint_rate_hz, self.dt, first_s=0.0)
        self.times: StepTimes | None = None
        # The software-in-the-loop lab's Baxter: (q, qd, gravity torques) -> applied torques (14,)
        # in place of the lab's own impedance (control/sitl/baxter.py).
        self.arm_effort: Any = None

    # -- building ---------------------------------------------------------------------------
    def connect(self, start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        """Build the world with the board at ``start_pose`` (x, y, theta) in the world.

        Raises:
            RobotModelError: the robot model cannot be read or loaded.
        """
        pb = import_pybullet()
        self._pb = pb
        cfg = self.config
        self.client = pb.connect(pb.GUI if cfg.physics.gui else pb.DIRECT)
        pb.setGravity(0.0, 0.0, -GRAVITY_MPS2, physicsClientId=self.client)
        pb.setTimeStep(self.dt, physicsClientId=self.client)
        pb.setPhysicsEngineParameter(
            numSolverIterations=cfg.physics.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=self.client,
        )
        self.height = cfg.board_height_m
        x0, y0, th0 = start_pose
        self.board_id = self._make_board((x0, y0, self.height), th0)
        self.board_mass = cfg.board.mass_kg
        if self.with_robot:
            self._load_robot(start_pose)
        self.ft_models = {side: ForceTorqueModel(cfg.sensors, self.rng, self.dt) for side in SIDES}
        self.mocap = MocapModel(cfg.sensors, self.rng, self.dt)
        self._read_board()
        self.history.push(self.board_state)

    def _make_board(self, position: tuple[float, float, float], yaw: float) -> int:
        pb, b = self._pb, self.config.board
        half = [b.length_m / 2, b.width_m / 2, b.thickness_m / 2]
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
        visual = -1
        if self.config.physics.visuals or self.config.physics.gui:
            visual = pb.createVisualShape(
                pb.GEOM_BOX, halfExtents=half, rgbaColor=[0.76, 0.6, 0.42, 1], physicsClientId=self.client
            )
        quat = pb.getQuaternionFromEuler([0.0, 0.0, yaw])
        body = pb.createMultiBody(b.mass_kg, shape, visual, list(position), quat, physicsClientId=self.client)
        pb.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=self.client)
        pb.changeDynamics(
            body,
            -1,
            localInertiaDiagonal=list(b.inertia_diag_kgm2()),
            linearDamping=0.0,
            angularDamping=0.0,
            physicsClientId=self.client,
        )
        return int(body)

    def _load_robot(self, start_pose: tuple[float, float, float]) -> None:
        pb, cfg = self._pb, self.config
        source = Path(cfg.robot_urdf) if cfg.robot_urdf else default_baxter_urdf()
        share = example_robot_data_share()
        keep = cfg.physics.visuals or cfg.physics.gui
        # First pass at a nominal height to find where the grippers sit at q_cmd.
        text = rewrite_baxter_urdf(source, share, keep_visuals=keep, base=BaseGeometry(torso_height_m=0.0))
        self.gripper_offsets = {side: fixed_chain_offset(text, f"{side}_wrist", f"{side}_gripper") for side in SIDES}
        reach = self._gripper_reach(text)
        torso = self.height - cfg.board.handle_drop_m - reach[2]
        if torso <= 0.05:
            raise RobotModelError(f"board_height_m={self.height} is too low for Baxter's grippers at q_cmd")
        text = rewrite_baxter_urdf(source, share, keep_visuals=keep, base=BaseGeometry(torso_height_m=torso))
        with tempfile.NamedTemporaryFile("w", suffix=".urdf", delete=False, dir=None) as handle:
            handle.write(text)
            urdf_path = handle.name
        flags = pb.URDF_USE_INERTIA_FROM_FILE | pb.URDF_MERGE_FIXED_LINKS
        try:
            with quiet_native_output():
                self.robot_id = pb.loadURDF(urdf_path, useFixedBase=True, flags=flags, physicsClientId=self.client)
        except pb.error as exc:
            raise RobotModelError(f"pybullet could not load the robot model {source}: {exc}") from exc
        finally:
            Path(urdf_path).unlink(missing_ok=True)
        joints: dict[str, int] = {}
        links: dict[str, int] = {}
        for j in range(pb.getNumJoints(self.robot_id, physicsClientId=self.client)):
            info = pb.getJointInfo(self.robot_id, j, physicsClientId=self.client)
            joints[info[1].decode()] = j
            links[info[12].decode()] = j
            pb.changeDynamics(
                self.robot_id, j, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0, physicsClientId=self.client
            )
        self.base_joints = [joints[n] for n in BASE_JOINTS]
        self.arm_joints = [joints[f"{side}_{n}"] for side in SIDES for n in ARM_JOINTS]
        self.movable = sorted(self.base_joints + self.arm_joints)
        self.arm_index = np.array([self.movable.index(j) for j in self.arm_joints])
        self._arm_list = self.arm_index.tolist()
        self.wrist_links = {side: links[f"{side}_wrist"] for side in SIDES}
        self.link_index = links  # the links pybullet keeps (fixed ones are merged into them)
        self._visual_source = (source, share, torso)
        self._visual_parts: list[Any] | None = None
        arm = cfg.arm
        self.set_arm_q_cmd(np.array(arm.q_cmd_left_rad + arm.q_cmd_right_rad))
        self.kp = [float(v) for v in arm.kp_nm_per_rad * 2]
        self.kd = [float(v) for v in arm.kd_nms_per_rad * 2]
        self.zeros = [0.0] * len(self.movable)

        # Base so that the grippers' midpoint is at the board's +X end, facing the leader.
        x0, y0, th0 = start_pose
        yaw = th0 + math.pi
        ahead = cfg.board.length_m / 2 + reach[0]
        self.base_pose = np.array([x0 + math.cos(th0) * ahead, y0 + math.sin(th0) * ahead, yaw])
        for j, v in zip(self.base_joints, self.base_pose, strict=True):
            pb.resetJointState(self.robot_id, j, float(v), physicsClientId=self.client)
        for j, v in zip(self.arm_joints, self.q_cmd, strict=True):
            pb.resetJointState(self.robot_id, j, float(v), physicsClientId=self.client)
        pb.setJointMotorControlArray(
            self.robot_id, self.arm_joints, pb.VELOCITY_CONTROL, forces=[0.0] * 14, physicsClientId=self.client
        )
        self.base_force = [1e6] * 3
        pb.setJointMotorControlArray(
            self.robot_id,
            self.base_joints,
            pb.VELOCITY_CONTROL,
            targetVelocities=[0.0] * 3,
            forces=self.base_force,
            physicsClientId=self.client,
        )

        # Grips: each wrist holds its handle through a stiff 6-axis spring-damper (the sensor and
        # its adapter); its wrench is exactly what the F/T sensor reads.
        board_pos, board_quat = pb.getBasePositionAndOrientation(self.board_id, physicsClientId=self.client)
        inv_board = pb.invertTransform(board_pos, board_quat)
        self.grips: dict[str, Grip] = {}
        for side in SIDES if self.grip_board else ():
            grip_pos, grip_quat = self._gripper_pose(side)
            state = pb.getLinkState(
                self.robot_id, self.wrist_links[side], computeForwardKinematics=True, physicsClientId=self.client
            )
            inv_com = pb.invertTransform(state[0], state[1])
            off_pos, off_quat = pb.multiplyTransforms(inv_com[0], inv_com[1], grip_pos, grip_quat)
            child_pos, child_quat = pb.multiplyTransforms(inv_board[0], inv_board[1], grip_pos, grip_quat)
            self.grips[side] = Grip(
                link=self.wrist_links[side],
                offset=tuple(off_pos),
                quat_com=tuple(off_quat),
                point=tuple(child_pos),
                quat_b=tuple(child_quat),
            )
            self.sensor_points_b[side] = np.array(child_pos)
        self.grip_wrench: dict[str, tuple[float, ...]] = {side: (0.0,) * 6 for side in self.grips}
        self._grip_links = [grip.link for grip in self.grips.values()]

    def _gripper_reach(self, text: str) -> FloatArray:
        """Midpoint of both grippers at q_cmd in Baxter's base frame (loaded once, then dropped)."""
        pb, cfg = self._pb, self.config
        with tempfile.NamedTemporaryFile("w", suffix=".urdf", delete=False) as handle:
            handle.write(text)
            path = handle.name
        probe = pb.connect(pb.DIRECT)
        try:
            with quiet_native_output():
                rid = pb.loadURDF(path, useFixedBase=True, flags=pb.URDF_MERGE_FIXED_LINKS, physicsClientId=probe)
        except pb.error as exc:
            raise RobotModelError(f"pybullet could not load the robot model: {exc}") from exc
        finally:
            Path(path).unlink(missing_ok=True)
        try:
            names = {
                pb.getJointInfo(rid, j, physicsClientId=probe)[1].decode(): j
                for j in range(pb.getNumJoints(rid, physicsClientId=probe))
            }
            q = cfg.arm.q_cmd_left_rad + cfg.arm.q_cmd_right_rad
            for (side, n), v in zip([(s, n) for s in SIDES for n in ARM_JOINTS], q, strict=True):
                pb.resetJointState(rid, names[f"{side}_{n}"], v, physicsClientId=probe)
            points = []
            for side in SIDES:
                wrist = names[f"{side}_w2"]
                state = pb.getLinkState(rid, wrist, computeForwardKinematics=True, physicsClientId=probe)
                pos, _ = pb.multiplyTransforms(state[4], state[5], *self.gripper_offsets[side])
                points.append(pos)
            return np.mean(np.array(points), axis=0)
        finally:
            pb.disconnect(physicsClientId=probe)

    def _gripper_pose(self, side: str) -> tuple[Any, Any]:
        pb = self._pb
        state = pb.getLinkState(
            self.robot_id, self.wrist_links[side], computeForwardKinematics=True, physicsClientId=self.client
        )
        return pb.multiplyTransforms(state[4], state[5], *self.gripper_offsets[side])

    def disconnect(self) -> None:
        if self._pb is not None and self.client >= 0:
            self._pb.disconnect(physicsClientId=self.client)
            self.client = -1

    # -- stepping ---------------------------------------------------------------------------
    def _read_board(self) -> None:
        pb, client = self._pb, self.client
        pos, quat = pb.getBasePositionAndOrientation(self.board_id, physicsClientId=client)
        lin, ang = pb.getBaseVelocity(self.board_id, physicsClientId=client)
        self.board_state.set(self.t, pos, pb.getMatrixFromQuaternion(quat), lin, ang)
        self.board_quat = quat

    def apply_hand_forces(self, forces: FloatArray, points: FloatArray) -> None:
        """Apply a (2, 3) set of world-frame hand forces at world points for this step only."""
        pb, board, client, world = self._pb, self.board_id, self.client, self._pb.WORLD_FRAME
        for force, point in zip(forces.tolist(), points.tolist(), strict=True):
            pb.applyExternalForce(board, -1, force, point, world, physicsClientId=client)

    def record_leader_wrenches(self, forces: FloatArray, points: FloatArray) -> None:
        """Without a robot the F/T sensors sit under the leader's hands, as in the HHI study."""
        rt = self.board_state.rotation.T
        for i, side in enumerate(SIDES):
            f_b = rt @ forces[i]
            p_b = rt @ (points[i] - self.board_state.position)
            self.sensor_points_b[side] = p_b
            # A point force: the sensor's own torque is zero (the paper neglects it too).
            self._sample_ft(side, np.concatenate([f_b, np.zeros(3)]))

    def _sample_ft(self, side: str, wrench_b: FloatArray) -> None:
        sample = self.ft_models[side].sample(self.t, wrench_b)
        if sample is not None:
            self._store_ft(side, sample)

    def _store_ft(self, side: str, sample: WrenchSample) -> None:
        self.last_ft[side] = sample
        self.channels.ft[side].append(sample)

    def _robot_pre_step(self, command: BaseTwist) -> None:
        """The base's wheels, then the arms' torques: Eq. torque_imp plus gravity compensation,
        in plain floats (14 joints are too few for numpy's per-call cost to pay off)."""
        pb, client = self._pb, self.client
        achieved = self.drive.step(command, self.dt)
        self.channels.base_cmd += 1
        if achieved != self.base_twist:
            yaw = self.base_pose[2]
            c, s = math.cos(yaw), math.sin(yaw)
            rates = [
                c * achieved.vx_mps - s * achieved.vy_mps,
                s * achieved.vx_mps + c * achieved.vy_mps,
                achieved.wz_radps,
            ]
            pb.setJointMotorControlArray(
                self.robot_id,
                self.base_joints,
                pb.VELOCITY_CONTROL,
                targetVelocities=rates,
                forces=self.base_force,
                physicsClientId=client,
            )
        self.base_twist = achieved
        states = pb.getJointStates(self.robot_id, self.movable, physicsClientId=client)
        q = [st[0] for st in states]
        self.base_pose = np.array(q[:3])
        index = self._arm_list
        qa = [q[i] for i in index]
        qda = [states[i][1] for i in index]
        if self.arm_effort is not None:
            gravity = np.asarray(
                pb.calculateInverseDynamics(self.robot_id, q, self.zeros, self.zeros, physicsClientId=client)
            )[self.arm_index]
            tau = self.arm_effort(np.array(qa), np.array(qda), gravity).tolist()
        else:
            tau = [
                kp * (qc - x) - kd * xd
                for kp, qc, x, kd, xd in zip(self.kp, self._q_cmd, qa, self.kd, qda, strict=True)
            ]  # Eq. torque_imp
            if self.config.arm.gravity_compensation:
                gravity = pb.calculateInverseDynamics(self.robot_id, q, self.zeros, self.zeros, physicsClientId=client)
                tau = [x + gravity[i] for x, i in zip(tau, index, strict=True)]
        pb.setJointMotorControlArray(
            self.robot_id, self.arm_joints, pb.TORQUE_CONTROL, forces=tau, physicsClientId=client
        )
        if self.joint_gate.due(self.t):
            noise = self.rng.normal(0.0, self.config.sensors.joint_position_noise_rad, 14)
            self.last_joints = JointSample(
                t=self.t, q_rad=np.array(qa) + noise, qd_radps=np.array(qda), tau_nm=np.array(tau)
            )
            self.channels.joints += 1

    def _apply_grips(self) -> None:
        """Spring-damper grips: force and torque on the board at each handle, the opposite on the wrist.

        Written with plain floats on the board's tuples: this runs twice every tick and numpy's
        per-call cost on 3-vectors would dominate it. The orientation error is that of
        ``R_grip R_handle^T`` (``R_grip = R_com R_off``, ``R_handle = R_board R_b``) as the vee of
        its skew part, ``sin(angle) axis``, which for the error quaternion ``q_e = (v, w)`` is
        ``2 w v``.
        """
        pb, client, g = self._pb, self.client, self.config.grip
        board = self.board_state
        (bx, by, bz), m, (bvx, bvy, bvz), (bwx, bwy, bwz) = board.p, board.m, board.v, board.w
        bq = self.board_quat
        k, c, kr2, cr = (
            g.stiffness_npm,
            g.damping_nspm,
            2.0 * g.rotational_stiffness_nmprad,
            g.rotational_damping_nmsprad,
        )
        apply_force, apply_torque, world, board_id, robot_id = (
            pb.applyExternalForce,
            pb.applyExternalTorque,
            pb.WORLD_FRAME,
            self.board_id,
            self.robot_id,
        )
        states = pb.getLinkStates(robot_id, self._grip_links, computeLinkVelocity=1, physicsClientId=client)
        for (side, grip), state in zip(self.grips.items(), states, strict=True):
            (cx, cy, cz), cq, (cvx, cvy, cvz), (cwx, cwy, cwz) = state[0], state[1], state[6], state[7]
            rc = pb.getMatrixFromQuaternion(cq)
            ox, oy, oz = grip.offset
            ax, ay, az = (
                rc[0] * ox + rc[1] * oy + rc[2] * oz,
                rc[3] * ox + rc[4] * oy + rc[5] * oz,
                rc[6] * ox + rc[7] * oy + rc[8] * oz,
            )
            p_grip = [cx + ax, cy + ay, cz + az]
            qx, qy, qz = grip.point
            lx, ly, lz = (
                m[0] * qx + m[1] * qy + m[2] * qz,
                m[3] * qx + m[4] * qy + m[5] * qz,
                m[6] * qx + m[7] * qy + m[8] * qz,
            )
            p_handle = [bx + lx, by + ly, bz + lz]
            # Spring on the offset, damper on the relative velocity of the two points (v + w x r).
            fx = k * (p_grip[0] - p_handle[0]) + c * ((cvx + cwy * az - cwz * ay) - (bvx + bwy * lz - bwz * ly))
            fy = k * (p_grip[1] - p_handle[1]) + c * ((cvy + cwz * ax - cwx * az) - (bvy + bwz * lx - bwx * lz))
            fz = k * (p_grip[2] - p_handle[2]) + c * ((cvz + cwx * ay - cwy * ax) - (bvz + bwx * ly - bwy * lx))
            hx, hy, hz, hw = quat_mul(bq, grip.quat_b)
            ex, ey, ez, ew = quat_mul(quat_mul(cq, grip.quat_com), (-hx, -hy, -hz, hw))
            tx, ty, tz = (
                kr2 * ew * ex + cr * (cwx - bwx),
                kr2 * ew * ey + cr * (cwy - bwy),
                kr2 * ew * ez + cr * (cwz - bwz),
            )
            apply_force(board_id, -1, [fx, fy, fz], p_handle, world, physicsClientId=client)
            apply_torque(board_id, -1, [tx, ty, tz], world, physicsClientId=client)
            apply_force(robot_id, grip.link, [-fx, -fy, -fz], p_grip, world, physicsClientId=client)
            apply_torque(robot_id, grip.link, [-tx, -ty, -tz], world, physicsClientId=client)
            # Into the board frame: R_board^T.
            self.grip_wrench[side] = (
                m[0] * fx + m[3] * fy + m[6] * fz,
                m[1] * fx + m[4] * fy + m[7] * fz,
                m[2] * fx + m[5] * fy + m[8] * fz,
                m[0] * tx + m[3] * ty + m[6] * tz,
                m[1] * tx + m[4] * ty + m[7] * tz,
                m[2] * tx + m[5] * ty + m[8] * tz,
            )

    def _robot_post_step(self) -> None:
        for side in self.grips:
            model = self.ft_models[side]
            if model.gate.due(self.t):
                self._store_ft(side, model.measure(self.t, np.array(self.grip_wrench[side])))

    def set_arm_q_cmd(self, q_cmd: FloatArray) -> None:
        self.q_cmd = np.array(q_cmd, dtype=float)
        self._q_cmd = self.q_cmd.tolist()

    def step(self, hands: list[tuple[FloatArray, FloatArray]], command: BaseTwist | None = None) -> None:
        """Advance the world one tick with the given hand forces and base command."""
        prof = self.times
        t0 = perf_counter() if prof is not None else 0.0
        for forces, points in hands:
            self.apply_hand_forces(forces, points)
        if not self.with_robot and hands:
            self.record_leader_wrenches(*hands[0])
        if self.with_robot:
            self._robot_pre_step(command if command is not None else BaseTwist())
            self._apply_grips()
        t1 = perf_counter() if prof is not None else 0.0
        self._pb.stepSimulation(physicsClientId=self.client)
        t2 = perf_counter() if prof is not None else 0.0
        self.steps += 1
        self.t = self.steps * self.dt
        self._read_board()
        self.history.push(self.board_state)
        if self.with_robot:
            self._robot_post_step()
        self.mocap.push(self.t, self.board_state.p, self.board_quat)
        pose = self.mocap.sample(self.t)
        if pose is not None:
            self.last_pose = pose
            self.channels.mocap.append(pose)
        if prof is not None:
            t3 = perf_counter()
            prof.robot += t1 - t0
            prof.physics += t2 - t1
            prof.sensors += t3 - t2
            prof.steps += 1

    def visual_parts(self) -> list[Any]:
        """Baxter's meshes for the 3D view, on the links this body keeps
        (:func:`control.backends.sim.meshes.baxter_parts`; read once, a second or so)."""
        if not self.with_robot:
            return []
        if self._visual_parts is None:
            from control.backends.sim.meshes import baxter_parts

            source, share, torso = self._visual_source
            text = rewrite_baxter_urdf(source, share, keep_visuals=True, base=BaseGeometry(torso_height_m=torso))
            self._visual_parts = baxter_parts(text, set(self.link_index))
        return self._visual_parts

    def link_frames(self, names: list[str]) -> tuple[FloatArray, FloatArray]:
        """World positions (n, 3) and orientations (n, 4: x, y, z, w) of these kept links' frames."""
        pb = self._pb
        states = pb.getLinkStates(
            self.robot_id,
            [self.link_index[n] for n in names],
            computeForwardKinematics=True,
            physicsClientId=self.client,
        )
        return np.array([st[4] for st in states]), np.array([st[5] for st in states])

    def arm_polyline(self) -> FloatArray | None:
        """World positions along both arms (left gripper ... shoulders ... right gripper), for the 3D view."""
        if not self.with_robot:
            return None
        pb = self._pb
        points: list[Any] = []
        for side, order in (("left", -1), ("right", 1)):
            joints = self.arm_joints[:7] if side == "left" else self.arm_joints[7:]
            states = pb.getLinkStates(self.robot_id, joints, physicsClientId=self.client)
            chain = [s[4] for s in states]
            grip = self._gripper_pose(side)[0]
            chain.append(grip)
            points.extend(chain[::order])
        return np.array(points)
