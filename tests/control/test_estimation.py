"""Estimation: filters, the wrench at the board centre, Euler's equations, twist from pose."""

import math

import numpy as np
import pytest

from control.config import BoardConfig, SensorConfig
from control.estimation.estimator import Estimator
from control.estimation.filters import LowPass2
from control.estimation.wrench import external_wrench, paper_torque_on_board, wrench_at_centre
from control.types import BaseTwist, Observation, PoseSample


def _gain(cutoff: float, rate: float, freq: float) -> float:
    lp = LowPass2(cutoff, rate, 1)
    n = int(rate * 4)
    t = np.arange(n) / rate
    out = np.array([lp.step(np.array([math.sin(2 * math.pi * freq * ti)]))[0] for ti in t])
    return float(np.abs(out[n // 2 :]).max())


def test_low_pass_is_minus_3_db_at_the_cutoff_and_passes_dc():
    assert _gain(20.0, 100.0, 20.0) == pytest.approx(1 / math.sqrt(2), rel=0.02)
    assert _gain(10.0, 200.0, 10.0) == pytest.approx(1 / math.sqrt(2), rel=0.02)
    assert _gain(20.0, 100.0, 1.0) == pytest.approx(1.0, rel=0.01)
    assert _gain(10.0, 500.0, 40.0) < 0.08  # 2nd order: -12 dB per octave


def test_low_pass_starts_without_a_transient_and_writes_in_place():
    lp = LowPass2(20.0, 100.0, 3)
    out = lp.step(np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(out, [1.0, 2.0, 3.0])
    assert lp.step(np.array([1.0, 2.0, 3.0])) is out


def test_wrench_at_centre_matches_a_hand_computed_case():
    # Sensors at the leader's end, as in Eq. torque_on_board: (-l/2, +w/2, -d) and (-l/2, -w/2, -d).
    length, w, d = 1.22, 0.59, 0.02
    points = np.array([[-length / 2, w / 2, -d], [-length / 2, -w / 2, -d]])
    forces = np.array([[2.0, 3.0, 10.0], [-1.0, 5.0, 4.0]])
    out = wrench_at_centre(forces, np.zeros((2, 3)), points, np.zeros(6))
    # By hand: tau = sum r x F.
    tau_x = (w / 2) * 10.0 - (-d) * 3.0 + (-w / 2) * 4.0 - (-d) * 5.0
    tau_y = (-d) * 2.0 - (-length / 2) * 10.0 + (-d) * (-1.0) - (-length / 2) * 4.0
    tau_z = (-length / 2) * 3.0 - (w / 2) * 2.0 + (-length / 2) * 5.0 - (-w / 2) * (-1.0)
    np.testing.assert_allclose(out, [1.0, 8.0, 14.0, tau_x, tau_y, tau_z], atol=1e-12)
    # The paper's form (left = first sensor) agrees once its tau_y typo is corrected ...
    np.testing.assert_allclose(paper_torque_on_board(forces[0], forces[1], length, w, d), out[3:], atol=1e-12)
    # ... and the line as printed, -(F_r,x + F_r,y) d, would not.
    printed_tau_y = (forces[1, 2] + forces[0, 2]) * length / 2 - (forces[1, 0] + forces[1, 1]) * d
    assert printed_tau_y != pytest.approx(out[4])


def test_sensor_torques_are_added_unless_neglected():
    points = np.zeros((2, 3))
    torques = np.array([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]])
    with_t = wrench_at_centre(np.zeros((2, 3)), torques, points, np.zeros(6))
    without = wrench_at_centre(np.zeros((2, 3)), torques, points, np.zeros(6), sensor_torques=False)
    np.testing.assert_allclose(with_t[3:], [0.5, 0.7, 0.9])
    np.testing.assert_allclose(without[3:], 0.0)


def test_external_wrench_is_newton_and_euler_for_the_prism():
    inertia = BoardConfig().inertia_diag_kgm2()
    omega = np.array([0.1, -0.2, 0.5])
    alpha = np.array([0.3, 0.0, -1.0])
    out = external_wrench(
        10.3, inertia, np.array([0.5, 0.0, 0.0]), np.array([0.0, 0.0, -9.81]), omega, alpha, np.zeros(6)
    )
    ixx, iyy, izz = inertia
    np.testing.assert_allclose(out[:3], [10.3 * 0.5, 0.0, 10.3 * 9.81])
    assert out[3] == pytest.approx(ixx * 0.3 - (iyy - izz) * (-0.2) * 0.5)
    assert out[4] == pytest.approx(0.0 - (izz - ixx) * 0.1 * 0.5)
    assert out[5] == pytest.approx(izz * -1.0 - (ixx - iyy) * 0.1 * (-0.2))


def test_board_twist_from_pose_converges_to_the_true_motion_in_the_board_frame():
    sensors = SensorConfig()
    est = Estimator(BoardConfig(), sensors)
    yaw0, wz, v_world = 0.3, 0.2, np.array([0.1, 0.25, 0.0])
    estimate = None
    for k in range(400):
        t = k / sensors.mocap_rate_hz
        yaw = yaw0 + wz * t
        pose = PoseSample(
            t=t,
            position_m=v_world * t,
            quaternion_xyzw=np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]),
            seq=k + 1,
        )
        obs = Observation(
            t=t,
            ft={},
            sensor_positions_b={},
            pose=pose,
            joints=None,
            base_twist=BaseTwist(),
            base_pose_world=np.zeros(3),
        )
        estimate = est.update(obs)
    assert estimate is not None
    yaw = yaw0 + wz * (399 / sensors.mocap_rate_hz)
    c, s = math.cos(yaw), math.sin(yaw)
    v_board = np.array([c * v_world[0] + s * v_world[1], -s * v_world[0] + c * v_world[1]])
    # The filter lags a slowly rotating frame a little; 1 mm/s and 1 mrad/s is plenty.
    np.testing.assert_allclose(estimate.twist[:2], v_board, atol=2e-3)
    assert estimate.twist[5] == pytest.approx(wz, abs=1e-3)
