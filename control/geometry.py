"""Rotations and planar poses, once for the whole project (control and server alike).

Quaternions are ``(x, y, z, w)`` (pybullet's, ROS's and the trial files' order) unless a name
says ``wxyz`` (viser's). The Hamilton product ``quat_mul(a, b)`` is the rotation ``R(a) R(b)``.
Yaw is the rotation about the world's Z (Z up), from the ZYX (yaw-pitch-roll) decomposition.
The scalar functions take and give plain floats: they run on the 500 Hz loop's path.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from control.types import FloatArray

Quat = tuple[float, float, float, float]
QuatLike = Sequence[float] | FloatArray  # four numbers, x y z w


def quat_mul(a: QuatLike, b: QuatLike) -> Quat:
    """The Hamilton product of two ``(x, y, z, w)`` quaternions: the rotation ``R(a) R(b)``."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def quat_conj(q: QuatLike) -> Quat:
    """The inverse rotation of a unit quaternion."""
    x, y, z, w = q
    return (-float(x), -float(y), -float(z), float(w))


def quat_to_matrix(q: QuatLike, out: FloatArray | None = None) -> FloatArray:
    """The rotation matrix of a unit ``(x, y, z, w)`` quaternion, written into ``out`` (3 x 3)
    when given (no allocation on the loop's path)."""
    x, y, z, w = q
    m = np.empty((3, 3)) if out is None else out
    m[0, 0] = 1 - 2 * (y * y + z * z)
    m[0, 1] = 2 * (x * y - z * w)
    m[0, 2] = 2 * (x * z + y * w)
    m[1, 0] = 2 * (x * y + z * w)
    m[1, 1] = 1 - 2 * (x * x + z * z)
    m[1, 2] = 2 * (y * z - x * w)
    m[2, 0] = 2 * (x * z - y * w)
    m[2, 1] = 2 * (y * z + x * w)
    m[2, 2] = 1 - 2 * (x * x + y * y)
    return m


def matrix_to_quat(rot: FloatArray) -> FloatArray:
    """A rotation matrix as a unit ``(x, y, z, w)`` quaternion with ``w >= 0`` (Shepperd's
    method: the largest of the four diagonal combinations is divided by, so no case loses
    precision)."""
    m = rot
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    out = np.array(q)
    out /= np.linalg.norm(out)
    return out if out[3] >= 0.0 else -out


def yaw_of_quat(q: QuatLike) -> float:
    """The yaw (about world Z, radians in (-pi, pi]) of an ``(x, y, z, w)`` quaternion."""
    x, y, z, w = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def yaws_of_quats(quats: FloatArray) -> FloatArray:
    """:func:`yaw_of_quat` of each row of an (N, 4) array (not unwrapped)."""
    x, y, z, w = quats[:, 0], quats[:, 1], quats[:, 2], quats[:, 3]
    return np.asarray(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def quat_from_yaw(yaw: float) -> Quat:
    """The ``(x, y, z, w)`` quaternion of a rotation by ``yaw`` about Z."""
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def wxyz(q: QuatLike) -> Quat:
    """An ``(x, y, z, w)`` quaternion in viser's ``(w, x, y, z)`` order."""
    x, y, z, w = q
    return (float(w), float(x), float(y), float(z))


def wrap_angle(angle: float) -> float:
    """``angle`` in (-pi, pi]."""
    return math.atan2(math.sin(angle), math.cos(angle))
