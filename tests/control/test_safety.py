"""The safety layer: every rule fires, with a reason, and no command is ever non-finite."""

import math

import numpy as np
import pytest

from control.safety import SafetyConfig, SafetyLayer
from control.types import BaseTwist, Command, Observation, PoseSample, WrenchSample

DT = 0.002


def obs(
    t: float, *, force=(0.0, 0.0, 20.0), ft_t: float | None = None, pose_t: float | None = None, pose_value=0.0
) -> Observation:
    ft_time = t if ft_t is None else ft_t
    ft = {
        name: WrenchSample(t=ft_time, force_n=np.array(force, dtype=float), torque_nm=np.zeros(3), seq=1)
        for name in ("left", "right")
    }
    pose = PoseSample(
        t=t if pose_t is None else pose_t,
        position_m=np.array([pose_value, 0.0, 0.85]),
        quaternion_xyzw=np.array([0.0, 0.0, 0.0, 1.0]),
        seq=1,
    )
    return Observation(
        t=t, ft=ft, sensor_positions_b={}, pose=pose, joints=None, base_twist=BaseTwist(), base_pose_world=np.zeros(3)
    )


def run(layer: SafetyLayer, command: Command, steps: int, **kw) -> Command:
    out = command
    for k in range(steps):
        out = layer.filter(obs(k * DT, **kw), command, DT)
    return out


def test_twist_is_clamped_to_its_limits():
    layer = SafetyLayer(SafetyConfig(max_linear_speed_mps=0.5, max_angular_speed_radps=0.6))
    out = run(layer, Command(twist=BaseTwist(2.0, -2.0, 3.0)), 3000)
    assert (out.twist.vx_mps, out.twist.vy_mps, out.twist.wz_radps) == pytest.approx((0.5, -0.5, 0.6))
    assert layer.events == []


def test_acceleration_and_jerk_are_limited():
    cfg = SafetyConfig(max_linear_accel_mps2=1.0, max_linear_jerk_mps3=10.0)
    layer = SafetyLayer(cfg)
    speeds = []
    for k in range(400):
        speeds.append(layer.filter(obs(k * DT), Command(twist=BaseTwist(0.5, 0.0, 0.0)), DT).twist.vx_mps)
    accel = np.diff([0.0, *speeds]) / DT
    jerk = np.diff([0.0, *accel]) / DT
    assert accel.max() <= cfg.max_linear_accel_mps2 + 1e-9
    assert jerk.max() <= cfg.max_linear_jerk_mps3 + 1e-6
    assert speeds[-1] == pytest.approx(0.5)


def test_wrench_beyond_the_limit_is_a_controlled_stop_with_a_logged_reason():
    cfg = SafetyConfig(max_force_n=100.0)
    layer = SafetyLayer(cfg)
    run(layer, Command(twist=BaseTwist(0.4, 0.0, 0.0)), 1000)
    out = layer.filter(obs(2.0, force=(0.0, 0.0, 140.0)), Command(twist=BaseTwist(0.4, 0.0, 0.0)), DT)
    assert layer.fault == "wrench_limit"
    assert 0.0 < out.twist.vx_mps < 0.4  # decelerating, not a jump
    assert layer.events[0].rule == "wrench_limit"
    assert "140.0 N" in layer.events[0].detail
    out = run(layer, Command(twist=BaseTwist(0.4, 0.0, 0.0)), 500)
    assert out.twist.vx_mps == 0.0  # latched until reset
    layer.reset()
    assert not layer.stopped


def test_stale_force_torque_data_stops_the_robot():
    layer = SafetyLayer(SafetyConfig(stale_ft_s=0.05))
    run(layer, Command(twist=BaseTwist(0.2, 0.0, 0.0)), 10)
    layer.filter(obs(1.0, ft_t=0.9), Command(twist=BaseTwist(0.2, 0.0, 0.0)), DT)
    assert layer.fault == "stale_ft"
    assert "silent" in layer.events[0].detail


def test_stale_pose_stops_the_robot():
    layer = SafetyLayer(SafetyConfig(stale_pose_s=0.05))
    layer.filter(obs(1.0, pose_t=0.8), Command(twist=BaseTwist(0.2, 0.0, 0.0)), DT)
    assert layer.fault == "stale_pose"


def test_estop_zeroes_the_twist_at_once():
    layer = SafetyLayer()
    run(layer, Command(twist=BaseTwist(0.4, 0.0, 0.3)), 2000)
    layer.estop(4.0)
    out = layer.filter(obs(4.0), Command(twist=BaseTwist(0.4, 0.0, 0.3)), DT)
    assert (out.twist.vx_mps, out.twist.vy_mps, out.twist.wz_radps) == (0.0, 0.0, 0.0)
    assert layer.events[-1].action == "immediate_stop"


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_sensor_values_stop_safely_and_never_leak_into_the_command(bad):
    layer = SafetyLayer()
    run(layer, Command(twist=BaseTwist(0.3, 0.0, 0.0)), 500)
    out = layer.filter(obs(1.0, force=(bad, 0.0, 0.0)), Command(twist=BaseTwist(0.3, 0.0, 0.0)), DT)
    assert layer.fault == "non_finite_sensor"
    assert all(math.isfinite(v) for v in (out.twist.vx_mps, out.twist.vy_mps, out.twist.wz_radps))
    out = layer.filter(obs(1.0, pose_value=bad), Command(twist=BaseTwist(0.3, 0.0, 0.0)), DT)
    assert math.isfinite(out.twist.vx_mps)


def test_non_finite_command_stops_safely():
    layer = SafetyLayer()
    out = layer.filter(obs(0.0), Command(twist=BaseTwist(math.nan, 0.0, 0.0)), DT)
    assert layer.fault == "non_finite_command"
    assert out.twist.vx_mps == 0.0


def test_safety_parameters_are_validated_by_name():
    from control.errors import ConfigError

    with pytest.raises(ConfigError, match=r"safety\.max_force_n"):
        SafetyConfig(max_force_n=0.0)


def test_a_sample_held_over_several_ticks_is_judged_once_for_its_values_and_every_tick_for_its_age():
    # A sensor's newest sample stays in the observation for several ticks (F/T 100 Hz, mocap
    # 200 Hz, loop 500 Hz): the layer checks its values once, but its age on every tick, and
    # judges it afresh after a reset.
    cfg = SafetyConfig(max_force_n=100.0, stale_ft_s=0.05, stale_pose_s=0.05)
    held = obs(0.0)
    layer = SafetyLayer(cfg)
    command = Command(twist=BaseTwist(0.2, 0.0, 0.0))
    for k in range(20):  # 38 ms: still fresh
        layer.filter(Observation(**{**held.__dict__, "t": k * DT}), command, DT)
    assert layer.events == []
    layer.filter(Observation(**{**held.__dict__, "t": 0.06}), command, DT)
    assert layer.fault == "stale_ft"

    strong = obs(0.0, force=(0.0, 0.0, 140.0))
    layer = SafetyLayer(cfg)
    layer.filter(strong, command, DT)
    assert layer.fault == "wrench_limit"
    layer.reset()
    layer.filter(Observation(**{**strong.__dict__, "t": DT}), command, DT)
    assert layer.fault == "wrench_limit"  # the same sample object, judged again after the reset
    assert [e.rule for e in layer.events] == ["wrench_limit", "wrench_limit"]

    # A pose held while its age grows trips on staleness, not before.
    layer = SafetyLayer(SafetyConfig(stale_ft_s=1.0, stale_pose_s=0.05))
    fresh_ft = {
        name: WrenchSample(t=0.0, force_n=np.array([0.0, 0.0, 20.0]), torque_nm=np.zeros(3), seq=1)
        for name in ("left", "right")
    }
    for k in range(40):
        t = k * DT
        layer.filter(Observation(**{**held.__dict__, "t": t, "ft": fresh_ft}), command, DT)
        assert layer.stopped == (t > 0.05)
    assert layer.fault == "stale_pose"
