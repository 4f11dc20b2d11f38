"""Four-wheel mecanum kinematics with wheel-speed and wheel-acceleration limits.

Wheel order: front-left, front-right, rear-left, rear-right, rollers at 45 degrees in the usual
"X" arrangement. ``lx`` is half the wheel base (front-rear), ``ly`` half the track (left-right).
"""

from __future__ import annotations

import numpy as np

from control.config import MecanumConfig
from control.types import BaseTwist, FloatArray


class MecanumKinematics:
    """Inverse and forward kinematics between a base twist and wheel speeds."""

    def __init__(self, config: MecanumConfig) -> None:
        r, k = config.wheel_radius_m, config.lx_m + config.ly_m
        # Inverse kinematics: wheel speeds (rad/s) = J @ (vx, vy, wz).
        self.jacobian = np.array([[1.0, -1.0, -k], [1.0, 1.0, k], [1.0, 1.0, -k], [1.0, -1.0, k]]) / r
        # Forward kinematics: the exact left inverse of J.
        self.forward = np.array(
            [[1.0, 1.0, 1.0, 1.0], [-1.0, 1.0, 1.0, -1.0], [-1.0 / k, 1.0 / k, -1.0 / k, 1.0 / k]]
        ) * (r / 4.0)

    def inverse(self, twist: FloatArray) -> FloatArray:
        """Wheel speeds (rad/s) for a base twist (vx, vy, wz)."""
        return self.jacobian @ twist

    def forward_twist(self, wheels: FloatArray) -> FloatArray:
        """Base twist (vx, vy, wz) produced by wheel speeds (rad/s)."""
        return self.forward @ wheels


class MecanumDrive:
    """Wheel-level tracking of a commanded twist within speed and acceleration limits.

    Both limits scale all four wheels by one factor, so the direction of motion is kept.
    """

    def __init__(self, config: MecanumConfig) -> None:
        self.kinematics = MecanumKinematics(config)
        self.max_speed = config.max_wheel_speed_radps
        self.max_accel = config.max_wheel_accel_radps2
        self.r = config.wheel_radius_m
        self.k = config.lx_m + config.ly_m
        self.wheels = [0.0, 0.0, 0.0, 0.0]

    def reset(self) -> None:
        self.wheels = [0.0, 0.0, 0.0, 0.0]

    def step(self, command: BaseTwist, dt: float) -> BaseTwist:
        """Advance the wheels one step towards ``command``; return the achieved twist.

        Plain floats rather than numpy: this runs every 2 ms tick and four wheels are too few for
        numpy's per-call overhead to pay off. Same equations as :class:`MecanumKinematics`.
        """
        r, k = self.r, self.k
        vx, vy, kw = command.vx_mps, command.vy_mps, k * command.wz_radps
        t0, t1, t2, t3 = (vx - vy - kw) / r, (vx + vy + kw) / r, (vx + vy - kw) / r, (vx - vy + kw) / r
        peak = max(abs(t0), abs(t1), abs(t2), abs(t3))
        if peak > self.max_speed:
            scale = self.max_speed / peak
            t0, t1, t2, t3 = t0 * scale, t1 * scale, t2 * scale, t3 * scale
        w0, w1, w2, w3 = self.wheels
        d0, d1, d2, d3 = t0 - w0, t1 - w1, t2 - w2, t3 - w3
        step = max(abs(d0), abs(d1), abs(d2), abs(d3))
        limit = self.max_accel * dt
        if step > limit:
            scale = limit / step
            d0, d1, d2, d3 = d0 * scale, d1 * scale, d2 * scale, d3 * scale
        w = self.wheels = [w0 + d0, w1 + d1, w2 + d2, w3 + d3]
        q = r / 4.0
        return BaseTwist(
            q * (w[0] + w[1] + w[2] + w[3]), q * (-w[0] + w[1] + w[2] - w[3]), q * (-w[0] + w[1] - w[2] + w[3]) / k
        )
