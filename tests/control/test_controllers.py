"""Controllers: the VIC law, Algorithm 1, EVIC, BMVIC, NNPC, the transport theorem, the registry."""

import math

import numpy as np
import pytest

from control.controllers import CONTROLLERS, make_controller
from control.controllers.base import ControllerContext
from control.controllers.bmvic import BMVICController
from control.controllers.evic import EVICConfig, EVICController, algorithm1
from control.controllers.motion import board_to_base_twist
from control.controllers.nnpc import NNPCConfig, NNPCController
from control.controllers.vic import vic_velocity_step
from control.errors import ConfigError
from control.estimation.estimator import Estimate
from control.nnpc.predictor import ConstantVelocityPredictor


def test_discrete_vic_matches_the_closed_form_step_response_without_alpha():
    m, c, force, dt = 1.2, 0.6, 2.0, 0.002
    v = 0.0
    for k in range(1, 2001):
        v = vic_velocity_step(v, force, 0.0, m, c, 0.0, dt)
        if k % 500 == 0:
            t = k * dt
            assert v == pytest.approx(force / c * (1.0 - math.exp(-c * t / m)), rel=1e-9)


def test_rising_force_lowers_the_damping_and_speeds_the_response():
    plain = vic_velocity_step(0.2, 2.0, 0.0, 1.2, 0.6, 0.2, 0.01)
    rising = vic_velocity_step(0.2, 2.0, 2.0, 1.2, 0.6, 0.2, 0.01)
    assert rising > plain
    # c_eff = 0: a pure integrator, v + F dt / m.
    assert vic_velocity_step(0.2, 2.0, 3.0, 1.2, 0.6, 0.2, 0.01) == pytest.approx(0.2 + 2.0 * 0.01 / 1.2)


@pytest.mark.parametrize(
    ("tau_z", "tau_x", "mode"),
    [
        (-3.0, 1.5, "left_translation"),
        (-5.0, 4.0, "left_translation"),
        (-2.9, 1.5, "right_rotation"),
        (3.0, 1.5, "right_rotation"),
        (0.0, 2.0, "right_rotation"),
        (0.0, -1.5, "left_rotation"),
        (-3.0, -2.0, "left_rotation"),
        (3.0, -1.5, "left_rotation"),  # rows are tried in order: |tau_z| <= 3 wins the tie
        (3.01, -1.5, "right_translation"),
        (6.0, -3.0, "right_translation"),
        (3.1, 1.5, "stop"),
        (-3.1, -1.5, "stop"),
        (0.0, 1.49, "stop"),
        (0.0, -1.49, "stop"),
        (-5.0, 0.0, "stop"),
        (5.0, 0.0, "stop"),
        (0.0, 0.0, "stop"),
    ],
)
def test_algorithm1_truth_table(tau_z, tau_x, mode):
    assert algorithm1(tau_z, tau_x, 3.0, 1.5) == mode


def _estimate(force=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0)) -> Estimate:
    est = Estimate()
    est.partner_wrench[:] = [*force, *torque]
    est.valid = True
    return est


def test_evic_ramps_to_the_steady_lateral_speed_within_its_acceleration_and_stops_without_cue():
    cfg = EVICConfig()
    evic = EVICController(ControllerContext(), cfg)
    cue = _estimate(torque=(2.0, 0.0, -4.0))
    dt = 0.002
    vy, wz, mode = 0.0, 0.0, ""
    for _ in range(int(0.2 / dt)):
        _, vy, wz, mode = evic.board_twist(cue, dt)
    assert mode == "left_translation"
    assert vy == pytest.approx(0.2 * cfg.lateral_accel_mps2, rel=1e-6)
    for _ in range(int(1.0 / dt)):
        _, vy, wz, _ = evic.board_twist(cue, dt)
    assert vy == pytest.approx(cfg.lateral_speed_mps)
    assert wz == 0.0
    for _ in range(int(1.0 / dt)):
        _, vy, _, mode = evic.board_twist(_estimate(), dt)
    assert (mode, vy) == ("stop", 0.0)


def test_evic_rotates_at_the_steady_rate_on_a_roll_cue_alone():
    evic = EVICController(ControllerContext())
    for _ in range(2000):
        _, vy, wz, mode = evic.board_twist(_estimate(torque=(-2.0, 0.0, 0.5)), 0.002)
    assert mode == "left_rotation"
    assert (vy, wz) == (0.0, pytest.approx(-0.4))


def test_bmvic_turns_a_lateral_push_into_rotation_too():
    """A push to the left at the leader's end is a force and a torque about the centre."""
    length = 1.22
    push = _estimate(force=(0.0, 5.0, 0.0), torque=(0.0, 0.0, -(length / 2) * 5.0))
    bmvic = BMVICController(ControllerContext())
    for _ in range(500):
        _, vy, wz, _ = bmvic.board_twist(push, 0.002)
    assert vy > 0.1
    assert wz < -0.1  # it rotates (clockwise) although the leader meant to translate
    evic = EVICController(ControllerContext())
    for _ in range(500):
        _, _vy_e, wz_e, _ = evic.board_twist(push, 0.002)
    assert wz_e == 0.0


def test_transport_theorem_against_a_hand_computed_case():
    # v_r = v_rel + w x p, then into the base frame (base yaw relative to the board: pi).
    p = np.array([1.0, 0.2, 0.0])
    twist = board_to_base_twist(0.1, 0.3, 0.5, p, math.pi)
    assert twist.vx_mps == pytest.approx(-(0.1 - 0.5 * 0.2))
    assert twist.vy_mps == pytest.approx(-(0.3 + 0.5 * 1.0))
    assert twist.wz_radps == 0.5
    same_frame = board_to_base_twist(0.1, 0.3, 0.0, p, 0.0)
    assert (same_frame.vx_mps, same_frame.vy_mps) == pytest.approx((0.1, 0.3))


def test_nnpc_commands_the_predicted_twist_saturated_per_dof():
    nnpc = NNPCController(
        ControllerContext(), NNPCConfig(max_vx_mps=0.2, max_vy_mps=0.3, max_wz_radps=0.1, predictor="constant-velocity")
    )
    assert nnpc.predictor.name == "constant-velocity"
    est = _estimate()
    est.twist[:] = [0.5, -0.1, 0.0, 0.0, 0.0, 0.4]
    est.pose_time = 1.0
    vx, vy, wz, mode = nnpc.board_twist(est, 0.002)
    assert (vx, vy, wz) == (0.2, pytest.approx(-0.1), 0.1)
    assert mode == "nnpc:constant-velocity"


def test_constant_velocity_predictor_repeats_the_newest_twist():
    pred = ConstantVelocityPredictor()
    pred.push(np.arange(6.0))
    np.testing.assert_array_equal(pred.predict(50), np.arange(6.0))


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_every_registered_controller_is_built_from_the_registry(name):
    assert make_controller(name).name == name


def test_the_registry_has_the_papers_controllers_and_the_passive_one():
    assert {"evic", "bmvic", "nnpc", "passive"} <= CONTROLLERS.keys()


def test_unknown_controller_and_bad_parameters_are_named():
    with pytest.raises(ConfigError, match="'pid'"):
        make_controller("pid")
    with pytest.raises(ConfigError, match="damping_nspm"):
        EVICConfig(damping_nspm=0.0)
    with pytest.raises(ConfigError, match="alpha"):
        EVICConfig(alpha=float("nan"))
    with pytest.raises(ConfigError, match="tau_z_threshold_nm"):
        EVICConfig(tau_z_threshold_nm=-1.0)
