"""From a desired board twist to a base twist: Eq. transport_theorem, ``v_r = v_rel + w x p``.

Every follower controller decides how the *board* should move (a planar twist in the board
frame) and hands it to the mobile base through the transport theorem: ``p`` is the base's
position relative to the board centre, and the result is rotated into the base frame by the
measured relative yaw (the paper assumes the frames do not rotate independently).
"""

from __future__ import annotations

import math

from control.types import BaseTwist, FloatArray


def board_to_base_twist(
    vx_b: float, vy_b: float, wz: float, base_offset_b: FloatArray, base_yaw_rel: float
) -> BaseTwist:
    """Eq. transport_theorem: base twist (base frame) that moves the board with (vx_b, vy_b, wz).

    Args:
        vx_b, vy_b: desired board-centre velocity in the board frame (m/s).
        wz: desired board yaw rate (rad/s), equal to the base's since the grip is rigid in yaw.
        base_offset_b: base centre relative to the board centre, board frame (m).
        base_yaw_rel: base yaw minus board yaw (rad); pi when Baxter faces the leader.
    """
    # w x p for w = (0, 0, wz): (-wz p_y, wz p_x).
    vx = vx_b - wz * float(base_offset_b[1])
    vy = vy_b + wz * float(base_offset_b[0])
    c, s = math.cos(base_yaw_rel), math.sin(base_yaw_rel)
    return BaseTwist(c * vx + s * vy, -s * vx + c * vy, wz)


def ramp_towards(current: float, target: float, max_rate: float, dt: float) -> float:
    """Move ``current`` towards ``target`` by at most ``max_rate * dt``."""
    step = max_rate * dt
    if target > current + step:
        return current + step
    if target < current - step:
        return current - step
    return target


def saturate(value: float, limit: float) -> float:
    return limit if value > limit else -limit if value < -limit else value
