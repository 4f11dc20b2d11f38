"""BMVIC: the paper's bi-manual VIC, the literature's best pHRI controller made planar.

Eq. forcevic on each planar axis of the partner's force (m = 1.2, c = 0.6, alpha = 0.2) and Eq.
torquevic on its torque about the board centre (I = 0.12, b = 0.6, beta = 0.2). A lateral push at
the leader's end is both a force and a torque about the centre, so BMVIC translates *and* rotates:
the translation-versus-rotation problem the paper reports.
"""

from __future__ import annotations

from dataclasses import dataclass

from control.controllers.base import BoardFollower, ControllerContext
from control.controllers.motion import saturate
from control.controllers.vic import vic_velocity_step
from control.estimation.estimator import Estimate
from control.validate import finite, positive


@dataclass(frozen=True)
class BMVICConfig:
    """BMVIC's parameters; defaults are the paper's."""

    virtual_mass_kg: float = 1.2
    damping_nspm: float = 0.6
    alpha: float = 0.2
    virtual_inertia_kgm2: float = 0.12
    angular_damping_nmspr: float = 0.6
    beta: float = 0.2
    max_speed_mps: float = 0.6
    max_angular_speed_radps: float = 0.8

    def __post_init__(self) -> None:
        positive("virtual_mass_kg", self.virtual_mass_kg)
        positive("damping_nspm", self.damping_nspm)
        finite("alpha", self.alpha)
        positive("virtual_inertia_kgm2", self.virtual_inertia_kgm2)
        positive("angular_damping_nmspr", self.angular_damping_nmspr)
        finite("beta", self.beta)
        positive("max_speed_mps", self.max_speed_mps)
        positive("max_angular_speed_radps", self.max_angular_speed_radps)


class BMVICController(BoardFollower):
    name = "bmvic"

    def __init__(self, context: ControllerContext, config: BMVICConfig | None = None) -> None:
        super().__init__(context)
        self.config = config or BMVICConfig()
        self.v = [0.0, 0.0, 0.0]

    def reset(self) -> None:
        super().reset()
        self.v = [0.0, 0.0, 0.0]

    def board_twist(self, est: Estimate, dt: float) -> tuple[float, float, float, str]:
        c = self.config
        w, wd = est.partner_wrench, est.partner_wrench_rate
        for axis in (0, 1):  # Eq. forcevic per planar axis
            v = vic_velocity_step(
                self.v[axis], float(w[axis]), float(wd[axis]), c.virtual_mass_kg, c.damping_nspm, c.alpha, dt
            )
            self.v[axis] = saturate(v, c.max_speed_mps)
        # Eq. torquevic about the superior axis.
        wz = vic_velocity_step(
            self.v[2], float(w[5]), float(wd[5]), c.virtual_inertia_kgm2, c.angular_damping_nmspr, c.beta, dt
        )
        self.v[2] = saturate(wz, c.max_angular_speed_radps)
        return self.v[0], self.v[1], self.v[2], "bmvic"
