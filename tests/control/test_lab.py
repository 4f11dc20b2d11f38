"""The pybullet lab: statics, arm impedance, sensors, determinism."""

import numpy as np
import pytest

from control.backends.sim.backend import SimBackend
from control.backends.sim.lab import SimLab
from control.config import GRAVITY_MPS2, LabConfig, SensorConfig
from control.humans.body import moment_sum
from control.humans.follower import HumanFollower
from control.humans.leader import HumanLeader
from control.humans.params import ParticipantParams
from control.tasks import make_task
from control.types import Command

STILL = ParticipantParams(start_delay_s=1e3, tremor_n=0.0, drift_n=0.0, tension_n=0.0)


def _robot_at_rest(config: LabConfig, seconds: float = 3.0) -> tuple[SimBackend, HumanLeader]:
    backend = SimBackend(config, seed=3)
    backend.connect()
    leader = HumanLeader(
        make_task("translation", "left"),
        STILL,
        config.board,
        backend.lab.height,
        np.random.default_rng(1),
        backend.lab.dt,
    )
    backend.leader = leader
    for _ in range(int(seconds / backend.lab.dt)):
        backend.send(Command())
    return backend, leader


def test_board_frame_inertia_is_the_rectangular_prism():
    b = LabConfig().board
    ixx, iyy, izz = b.inertia_diag_kgm2()
    assert ixx == pytest.approx(10.3 * (0.59**2 + 0.02**2) / 12)
    assert iyy == pytest.approx(10.3 * (1.22**2 + 0.02**2) / 12)
    assert izz == pytest.approx(10.3 * (1.22**2 + 0.59**2) / 12)


def test_robot_share_plus_human_share_of_the_load_is_the_board_weight(exact_sensors):
    backend, leader = _robot_at_rest(exact_sensors)
    try:
        obs = backend.read()
        rot = backend.lab.board_state.rotation
        robot_world = rot @ sum(s.force_n for s in obs.ft.values())
        human_world = leader.last_forces.sum(axis=0)
        weight = exact_sensors.board.mass_kg * GRAVITY_MPS2
        assert robot_world[2] + human_world[2] == pytest.approx(weight, abs=0.05)
        assert 0.2 * weight < robot_world[2] < 0.6 * weight
        np.testing.assert_allclose(robot_world[:2] + human_world[:2], 0.0, atol=0.05)
    finally:
        backend.disconnect()


def test_sensor_torques_balance_the_leaders_about_the_board_centre(exact_sensors):
    """The grips' readings (r x F + torque) and the hands' moments cancel at rest.

    tau_x and tau_z (the ones the controllers use) balance to 0.01 N·m. tau_y (pitch) keeps a
    residual of about 0.2 N·m (0.5 % of the 39 N·m pitch moment the rigid grips carry) that no
    solver setting removes: it comes from pybullet's reported constraint torque.
    """
    backend, leader = _robot_at_rest(exact_sensors)
    try:
        obs = backend.read()
        state = backend.lab.board_state
        rot = state.rotation
        robot = np.sum(
            [np.cross(obs.sensor_positions_b[n], s.force_n) + s.torque_nm for n, s in obs.ft.items()], axis=0
        )
        points_b = (state.points_world(leader.points_b) - state.position) @ rot
        human = moment_sum(points_b, leader.last_forces @ rot)
        total = robot + human
        assert abs(total[0]) < 0.01
        assert abs(total[2]) < 0.01
        assert abs(total[1]) < 0.01 * abs(robot[1]) + 0.05
    finally:
        backend.disconnect()


def test_two_humans_carry_the_board_weight_at_rest(exact_sensors):
    cfg = exact_sensors
    lab = SimLab(cfg, robot=False, seed=0)
    lab.connect()
    leader = HumanLeader(make_task("rotation", "cw"), STILL, cfg.board, lab.height, np.random.default_rng(0), lab.dt)
    follower = HumanFollower(STILL, cfg.board, lab.height, np.random.default_rng(1), lab.dt, sighted=False)
    try:
        for _ in range(1000):
            lab.step(
                [leader.step(lab.t, lab.board_state, lab.history), follower.step(lab.t, lab.board_state, lab.history)]
            )
        leader_z = sum(s.force_n[2] for s in lab.last_ft.values())
        follower_z = follower.last_forces[:, 2].sum()
        assert leader_z + follower_z == pytest.approx(cfg.board.mass_kg * GRAVITY_MPS2, abs=0.05)
        assert abs(lab.board_state.position[2] - cfg.board_height_m) < 0.01
    finally:
        lab.disconnect()


@pytest.mark.parametrize("compensate", [True, False])
def test_arm_impedance_holds_q_cmd_under_gravity_only_with_compensation(compensate):
    cfg = LabConfig()
    cfg = LabConfig(
        arm=type(cfg.arm)(gravity_compensation=compensate), sensors=SensorConfig(joint_position_noise_rad=0.0)
    )
    lab = SimLab(cfg, robot=True, seed=0, grip_board=False)
    lab.connect()
    try:
        for _ in range(1000):
            lab.step([])
        assert lab.last_joints is not None
        error = np.abs(lab.last_joints.q_rad - lab.q_cmd).max()
        if compensate:
            assert error < 1e-3
        else:
            assert error > 0.02
    finally:
        lab.disconnect()


def test_sensors_run_at_their_rates_on_the_simulation_clock():
    backend, _ = _robot_at_rest(LabConfig(), seconds=2.0)
    try:
        counts = backend.lab.channels.counts()
        assert counts["ft_left"] == counts["ft_right"] == 200
        assert counts["mocap"] == 400
        assert counts["joints"] == 1000
        stamps = np.array([s.t for s in backend.lab.channels.ft["left"]])
        np.testing.assert_allclose(np.diff(stamps), 0.01, atol=1e-9)
    finally:
        backend.disconnect()


def test_ft_bias_is_constant_per_seed_and_noise_is_white():
    cfg = LabConfig(sensors=SensorConfig(ft_force_bias_n=0.5, ft_force_noise_n=0.05))
    backend, _ = _robot_at_rest(cfg, seconds=1.0)
    try:
        bias = backend.lab.ft_models["left"].bias
        assert np.linalg.norm(bias[:3]) > 0.0
        z = np.array([s.force_n[2] for s in backend.lab.channels.ft["left"][50:]])
        assert 0.02 < z.std() < 0.1
    finally:
        backend.disconnect()


def test_motion_capture_runs_on_its_own_200_hz_clock_and_reports_the_pose_after_its_latency():
    latency = 0.01
    cfg = LabConfig(
        sensors=SensorConfig(mocap_position_noise_m=0.0, mocap_angle_noise_rad=0.0, mocap_latency_s=latency)
    )
    lab = SimLab(cfg, robot=False, seed=0)
    lab.connect()
    try:
        push = np.array([[0.0, 20.0, 0.0], [0.0, 20.0, 0.0]])
        weight = np.array([[0.0, 0.0, 25.26], [0.0, 0.0, 25.26]]) * 2
        points = lab.board_state.points_world(LabConfig().board.handle_points_b(-1))
        ts, ys = [0.0], [0.0]
        for _ in range(100):
            lab.step([(push + weight, points)])
            ts.append(lab.t)
            ys.append(lab.board_state.position[1])
        stamps = np.array([p.t for p in lab.channels.mocap])
        np.testing.assert_allclose(np.diff(stamps), 0.005, atol=1e-12)
        for pose in lab.channels.mocap[2:]:
            assert pose.position_m[1] == pytest.approx(np.interp(pose.t - latency, ts, ys), abs=1e-9)
    finally:
        lab.disconnect()
