"""EVIC: the paper's Extended Variable-Impedance Controller (section "Planar Extension of VIC").

* Anterior (board X): Eq. forcevic on the partner's force, ``F = m p'' + c p' - alpha F' p'`` with
  ``m = 1.2``, ``c = 0.6``, ``alpha = 0.2``.
* Lateral translation and planar rotation: Algorithm 1's torque triggers on the partner's torques
  about the board centre (tau_z threshold 3.0 N·m, tau_x 1.5 N·m). On a trigger the board's lateral
  speed ramps to 0.35 m/s or its yaw rate to 0.4 rad/s within the base's acceleration; with no
  trigger ("Stop") both ramp to zero.

Signs (board frame, leader at -X): a left translation is +Y, a right rotation (ccw) is +theta_z.
"""

from __future__ import annotations

from dataclasses import dataclass

from control.controllers.base import BoardFollower, ControllerContext
from control.controllers.motion import ramp_towards, saturate
from control.controllers.vic import vic_velocity_step
from control.estimation.estimator import Estimate
from control.validate import finite, non_negative, positive

MODES = ("stop", "left_translation", "right_translation", "left_rotation", "right_rotation")


def algorithm1(tau_z: float, tau_x: float, tau_z_threshold: float, tau_x_threshold: float) -> str:
    """Algorithm 1 (Extended Variable Impedance Control), row by row."""
    if tau_z <= -tau_z_threshold and tau_x >= tau_x_threshold:
        return "left_translation"
    if abs(tau_z) <= tau_z_threshold and tau_x >= tau_x_threshold:
        return "right_rotation"
    if abs(tau_z) <= tau_z_threshold and tau_x <= -tau_x_threshold:
        return "left_rotation"
    if tau_z >= tau_z_threshold and tau_x <= -tau_x_threshold:
        return "right_translation"
    return "stop"


@dataclass(frozen=True)
class EVICConfig:
    """EVIC's parameters; defaults are the paper's."""

    virtual_mass_kg: float = 1.2
    damping_nspm: float = 0.6
    alpha: float = 0.2
    tau_z_threshold_nm: float = 3.0
    tau_x_threshold_nm: float = 1.5
    lateral_speed_mps: float = 0.35
    angular_speed_radps: float = 0.4
    lateral_accel_mps2: float = 0.6
    angular_accel_radps2: float = 0.8
    max_anterior_speed_mps: float = 0.5

    def __post_init__(self) -> None:
        positive("virtual_mass_kg", self.virtual_mass_kg)
        positive("damping_nspm", self.damping_nspm)
        finite("alpha", self.alpha)
        non_negative("tau_z_threshold_nm", self.tau_z_threshold_nm)
        non_negative("tau_x_threshold_nm", self.tau_x_threshold_nm)
        positive("lateral_speed_mps", self.lateral_speed_mps)
        positive("angular_speed_radps", self.angular_speed_radps)
        positive("lateral_accel_mps2", self.lateral_accel_mps2)
        positive("angular_accel_radps2", self.angular_accel_radps2)
        positive("max_anterior_speed_mps", self.max_anterior_speed_mps)


class EVICController(BoardFollower):
    name = "evic"

    def __init__(self, context: ControllerContext, config: EVICConfig | None = None) -> None:
        super().__init__(context)
        self.config = config or EVICConfig()
        self.vx = 0.0
        self.vy = 0.0
        self.wz = 0.0
        self.mode = "stop"

    def reset(self) -> None:
        super().reset()
        self.vx = self.vy = self.wz = 0.0
        self.mode = "stop"

    def board_twist(self, est: Estimate, dt: float) -> tuple[float, float, float, str]:
        c = self.config
        partner = est.partner_wrench
        # Eq. forcevic on the anterior axis, integrated from the board's measured velocity (the
        # law's p'), so the command cannot wind up beyond what the base achieves.
        self.vx = saturate(
            vic_velocity_step(
                float(est.twist[0]),
                float(partner[0]),
                float(est.partner_wrench_rate[0]),
                c.virtual_mass_kg,
                c.damping_nspm,
                c.alpha,
                dt,
            ),
            c.max_anterior_speed_mps,
        )
        self.mode = algorithm1(float(partner[5]), float(partner[3]), c.tau_z_threshold_nm, c.tau_x_threshold_nm)
        vy_target = {"left_translation": c.lateral_speed_mps, "right_translation": -c.lateral_speed_mps}.get(
            self.mode, 0.0
        )
        wz_target = {"right_rotation": c.angular_speed_radps, "left_rotation": -c.angular_speed_radps}.get(
            self.mode, 0.0
        )
        self.vy = ramp_towards(self.vy, vy_target, c.lateral_accel_mps2, dt)
        self.wz = ramp_towards(self.wz, wz_target, c.angular_accel_radps2, dt)
        return self.vx, self.vy, self.wz, self.mode
