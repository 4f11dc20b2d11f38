"""The one geometry module (control/geometry.py), tested once: quaternion products, matrices
and back, yaw, and the orders and wrapping the project uses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.geometry import (
    matrix_to_quat,
    quat_conj,
    quat_from_yaw,
    quat_mul,
    quat_to_matrix,
    wrap_angle,
    wxyz,
    yaw_of_quat,
    yaws_of_quats,
)


def _random_quats(n: int, seed: int = 0) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _axis_angle(axis: tuple[float, float, float], angle: float) -> tuple[float, float, float, float]:
    s = math.sin(angle / 2)
    return (axis[0] * s, axis[1] * s, axis[2] * s, math.cos(angle / 2))


def test_the_product_is_the_product_of_the_rotations() -> None:
    for a, b in zip(_random_quats(50, 1), _random_quats(50, 2), strict=True):
        np.testing.assert_allclose(quat_to_matrix(quat_mul(a, b)), quat_to_matrix(a) @ quat_to_matrix(b), atol=1e-12)
        np.testing.assert_allclose(quat_mul(a, quat_conj(a)), (0.0, 0.0, 0.0, 1.0), atol=1e-12)
    # A quarter turn about Z takes X to Y (the matrix and the product agree on the convention).
    quarter = _axis_angle((0.0, 0.0, 1.0), math.pi / 2)
    np.testing.assert_allclose(quat_to_matrix(quarter) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(quat_mul(quarter, quarter), _axis_angle((0.0, 0.0, 1.0), math.pi), atol=1e-12)


def test_the_matrix_is_written_in_place_when_asked() -> None:
    out = np.zeros((3, 3))
    q = _random_quats(1, 3)[0]
    assert quat_to_matrix(q, out) is out
    np.testing.assert_allclose(out @ out.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(out) == pytest.approx(1.0)


@pytest.mark.parametrize("angle", [0.0, 0.3, 1.6, math.pi - 1e-9, math.pi, -2.9])
@pytest.mark.parametrize("axis", [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (0.6, 0.0, 0.8)])
def test_a_matrix_and_back_is_the_same_rotation_in_every_branch(axis: tuple[float, float, float], angle: float) -> None:
    """Shepperd's four branches: a positive trace, and each diagonal element the largest."""
    rot = quat_to_matrix(_axis_angle(axis, angle))
    q = matrix_to_quat(rot)
    assert q[3] >= 0.0
    assert np.linalg.norm(q) == pytest.approx(1.0)
    np.testing.assert_allclose(quat_to_matrix(q), rot, atol=1e-9)


def test_yaw_from_a_quaternion_alone_or_in_rows() -> None:
    for yaw in (0.0, 0.5, -1.2, 3.0, -3.1):
        assert yaw_of_quat(quat_from_yaw(yaw)) == pytest.approx(yaw)
    # A tilted board keeps its heading: roll and pitch after the yaw (ZYX) do not change it.
    tilted = quat_mul(
        quat_mul(quat_from_yaw(0.8), _axis_angle((0.0, 1.0, 0.0), 0.2)), _axis_angle((1.0, 0.0, 0.0), -0.15)
    )
    assert yaw_of_quat(tilted) == pytest.approx(0.8)
    rows = _random_quats(20, 4)
    np.testing.assert_allclose(yaws_of_quats(rows), [yaw_of_quat(q) for q in rows], atol=1e-12)


def test_orders_and_wrapping() -> None:
    assert wxyz((0.1, 0.2, 0.3, 0.9)) == (0.9, 0.1, 0.2, 0.3)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(-0.4) == pytest.approx(-0.4)
    assert abs(wrap_angle(2 * math.pi + 0.1) - 0.1) < 1e-12
