"""Wrenches on the board: at its centre from the two sensors, and the interaction part.

Eq. torque_on_board gives the torque at the board centre from the two sensors' forces, with the
sensors ``w/2`` to either side and ``d`` below the board, their own torques neglected:

    tau_x = (F_l,z - F_r,z) w/2 + (F_r,y + F_l,y) d
    tau_y = (F_r,z + F_l,z) l/2 - (F_r,x + F_r,y) d        <- as printed
    tau_z = (F_r,x - F_l,x) w/2 - (F_r,y + F_l,y) l/2

The printed tau_y line is mistyped: the lever arm ``d`` multiplies the x-forces of *both* sensors,
``-(F_r,x + F_l,x) d``, as ``r x F`` with ``r = (-l/2, +-w/2, -d)`` gives. We implement the lever-arm
physics in general, ``tau = sum(r_i x F_i) + sum(tau_i)``, from the sensors' actual positions
(this also covers the robot's end, at ``+l/2``); :func:`paper_torque_on_board` keeps the paper's
form, with the corrected tau_y, for comparison and tests.
"""

from __future__ import annotations

import numpy as np

from control.types import FloatArray


def wrench_at_centre(
    forces: FloatArray, torques: FloatArray, points: FloatArray, out: FloatArray, *, sensor_torques: bool = True
) -> FloatArray:
    """Total wrench about the board centre, board frame: ``F = sum F_i``, ``tau = sum r_i x F_i (+ tau_i)``.

    Args:
        forces: (n, 3) sensor forces in the board frame.
        torques: (n, 3) sensor torques in the board frame.
        points: (n, 3) sensor positions in the board frame (centre at the origin).
        out: (6,) array written in place: force then torque.
        sensor_torques: add the sensors' own torques (the paper neglects them).
    """
    rx, ry, rz = points[:, 0], points[:, 1], points[:, 2]
    fx, fy, fz = forces[:, 0], forces[:, 1], forces[:, 2]
    out[0] = fx.sum()
    out[1] = fy.sum()
    out[2] = fz.sum()
    out[3] = (ry * fz - rz * fy).sum()
    out[4] = (rz * fx - rx * fz).sum()
    out[5] = (rx * fy - ry * fx).sum()
    if sensor_torques:
        out[3:] += torques.sum(axis=0)
    return out


def paper_torque_on_board(
    f_left: FloatArray, f_right: FloatArray, length_m: float, width_m: float, depth_m: float
) -> FloatArray:
    """Eq. torque_on_board for sensors at ``(-l/2, +w/2, -d)`` (left) and ``(-l/2, -w/2, -d)`` (right).

    The tau_y line uses ``(F_r,x + F_l,x) d``, the physically correct lever arm, where the paper
    prints ``(F_r,x + F_r,y) d``.
    """
    w2, l2, d = width_m / 2, length_m / 2, depth_m
    tau_x = (f_left[2] - f_right[2]) * w2 + (f_right[1] + f_left[1]) * d
    tau_y = (f_right[2] + f_left[2]) * l2 - (f_right[0] + f_left[0]) * d
    tau_z = (f_right[0] - f_left[0]) * w2 - (f_right[1] + f_left[1]) * l2
    return np.array([tau_x, tau_y, tau_z])


def external_wrench(
    mass_kg: float,
    inertia_diag: FloatArray,
    accel_b: FloatArray,
    gravity_b: FloatArray,
    omega_b: FloatArray,
    alpha_b: FloatArray,
    out: FloatArray,
) -> FloatArray:
    """The wrench that moves the board: Eq. fext ``F_e = m a`` (less gravity) and Eq. torque_eq.

    ``F_e = m (a - g)`` in the board frame (in Z, gravity "also caused a force"), and Euler's
    equations for a prism with principal axes along the board frame:
    ``tau_e,x = I_xx alpha_x - (I_yy - I_zz) w_y w_z`` and cyclic.
    """
    ixx, iyy, izz = inertia_diag
    wx, wy, wz = omega_b
    out[:3] = mass_kg * (accel_b - gravity_b)
    out[3] = ixx * alpha_b[0] - (iyy - izz) * wy * wz
    out[4] = iyy * alpha_b[1] - (izz - ixx) * wx * wz
    out[5] = izz * alpha_b[2] - (ixx - iyy) * wx * wy
    return out
