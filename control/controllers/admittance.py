"""A plain admittance follower: the stand-in used to exercise the closed loop (bench, tests).

The base moves so as to relieve the force and z-torque the robot feels through its grips,
``v = F / c`` and ``omega = tau_z / b`` (first-order, no virtual mass), in the base frame. It is
not one of the paper's controllers; it exists so the lab can be benchmarked and tested before
and independently of them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.controllers.base import Controller, ControllerContext
from control.types import BaseTwist, Command, Observation
from control.validate import positive


@dataclass(frozen=True)
class AdmittanceConfig:
    damping_nspm: float = 30.0
    angular_damping_nmspr: float = 25.0
    deadband_n: float = 1.0
    max_speed_mps: float = 0.5
    max_rate_radps: float = 0.6

    def __post_init__(self) -> None:
        positive("damping_nspm", self.damping_nspm)
        positive("angular_damping_nmspr", self.angular_damping_nmspr)
        positive("max_speed_mps", self.max_speed_mps)
        positive("max_rate_radps", self.max_rate_radps)


class AdmittanceController(Controller):
    name = "admittance"

    def __init__(self, context: ControllerContext | None = None, config: AdmittanceConfig | None = None) -> None:
        self.config = config or AdmittanceConfig()

    def reset(self) -> None:
        return None

    def step(self, observation: Observation, dt: float) -> Command:
        c = self.config
        if len(observation.ft) < 2:
            return Command(mode="waiting")
        force = np.zeros(3)
        torque_z = 0.0
        for name, sample in observation.ft.items():
            r = observation.sensor_positions_b[name]
            force += sample.force_n
            torque_z += float(r[0] * sample.force_n[1] - r[1] * sample.force_n[0]) + float(sample.torque_nm[2])
        # The robot applies ``force`` to the board; its partner pushes the other way. The base
        # faces the board's -X axis, so board-frame (x, y) maps to base-frame (-x, -y).
        fx, fy = float(force[0]), float(force[1])
        if abs(fx) < c.deadband_n:
            fx = 0.0
        if abs(fy) < c.deadband_n:
            fy = 0.0
        vx = _clamp(fx / c.damping_nspm, c.max_speed_mps)
        vy = _clamp(fy / c.damping_nspm, c.max_speed_mps)
        wz = _clamp(-torque_z / c.angular_damping_nmspr, c.max_rate_radps)
        return Command(twist=BaseTwist(vx, vy, wz), mode="admittance")


def _clamp(value: float, limit: float) -> float:
    return limit if value > limit else -limit if value < -limit else value
