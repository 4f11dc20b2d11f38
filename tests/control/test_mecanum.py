"""Mecanum kinematics and drive limits."""

import numpy as np
import pytest

from control.backends.sim.mecanum import MecanumDrive, MecanumKinematics
from control.config import MecanumConfig
from control.types import BaseTwist


@pytest.mark.parametrize("twist", [(0.3, 0.0, 0.0), (0.0, -0.35, 0.0), (0.0, 0.0, 0.4), (0.2, -0.1, 0.3)])
def test_inverse_then_forward_kinematics_returns_the_twist(twist):
    kin = MecanumKinematics(MecanumConfig())
    wheels = kin.inverse(np.array(twist))
    np.testing.assert_allclose(kin.forward_twist(wheels), twist, atol=1e-12)


def test_pure_lateral_motion_spins_diagonal_wheels_in_opposite_senses():
    cfg = MecanumConfig()
    fl, fr, rl, rr = MecanumKinematics(cfg).inverse(np.array([0.0, 0.5, 0.0]))
    assert fl == pytest.approx(-0.5 / cfg.wheel_radius_m)
    assert fr == pytest.approx(0.5 / cfg.wheel_radius_m)
    assert rl == pytest.approx(fr)
    assert rr == pytest.approx(fl)


def test_drive_reaches_a_reachable_twist_within_the_acceleration_limit():
    cfg = MecanumConfig()
    drive = MecanumDrive(cfg)
    target = BaseTwist(0.0, 0.35, 0.0)
    dt = 0.002
    steps_needed = 0.35 / cfg.wheel_radius_m / cfg.max_wheel_accel_radps2 / dt
    achieved = BaseTwist()
    for _ in range(int(steps_needed) + 2):
        achieved = drive.step(target, dt)
    assert achieved.vy_mps == pytest.approx(0.35, abs=1e-9)
    drive.reset()
    first = drive.step(target, dt)
    assert first.vy_mps == pytest.approx(cfg.max_wheel_accel_radps2 * dt * cfg.wheel_radius_m)


def test_wheel_speed_limit_scales_the_whole_twist_and_keeps_its_direction():
    cfg = MecanumConfig()
    drive = MecanumDrive(cfg)
    achieved = BaseTwist()
    for _ in range(5000):
        achieved = drive.step(BaseTwist(3.0, 3.0, 0.0), 0.002)
    assert max(abs(w) for w in drive.wheels) == pytest.approx(cfg.max_wheel_speed_radps)
    assert achieved.vx_mps == pytest.approx(achieved.vy_mps)
