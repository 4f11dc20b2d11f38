"""What both human models share: the board's state, a delayed view of it, and hand impedance."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from control.humans.params import ParticipantParams
from control.types import FloatArray

HISTORY_FIELDS = ("t", "x", "y", "yaw", "vx", "vy", "wz")
# How much harder than it pulls a person holds against a motion it does not want (an assumption).
RESIST_FACTOR = 2.5
# The anterior pull each person puts on the board (section int_force), the same for both roles
# (control/humans/leader.py and follower.py say more): each hand's share fluctuates slowly
# (TENSION_TAU_S) and never beyond twice the person's pull (PULL_MAX, an assumption: without a
# bound the widest fluctuations of the population, 0.8, swung one hand between pushing and
# 2.5x); it is taken up over the first TENSION_RISE_S (as the person lifts and settles the
# board), and let go as the board comes towards the person, all of it at TENSION_GIVE_M.
TENSION_TAU_S = 0.4
TENSION_RISE_S = 1.0
PULL_MAX = 2.0
TENSION_GIVE_M = 0.04
PLAN_SPEED_SCALE_MPS = 0.05


IDENTITY_3 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


class BoardState:
    """The board's true state in the world frame, set by the lab each physics step (:meth:`set`).

    It is kept as the plain float tuples pybullet gives (``p``; ``m``, the rotation matrix,
    row-major; ``v``; ``w``), which the per-tick arithmetic of the hands and grips reads: on
    3-vectors numpy's per-call cost would be most of it. The arrays (``position``, ``rotation``,
    ``velocity``, ``angular_velocity``) are built from them when first read after a step.
    """

    __slots__ = ("_arrays", "m", "p", "t", "v", "w", "yaw")

    def __init__(self) -> None:
        self.set(0.0, (0.0, 0.0, 0.0), IDENTITY_3, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

    def set(self, t: float, p: Sequence[float], m: Sequence[float], v: Sequence[float], w: Sequence[float]) -> None:
        """The state at ``t``: position, rotation matrix (9, row-major), velocity, angular velocity."""
        self.t = t
        self.p, self.m, self.v, self.w = p, m, v, w
        self.yaw = math.atan2(m[3], m[0])
        self._arrays: tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None = None

    def _built(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        if self._arrays is None:
            self._arrays = (
                np.array(self.p, dtype=float),
                np.array(self.m, dtype=float).reshape(3, 3),
                np.array(self.v, dtype=float),
                np.array(self.w, dtype=float),
            )
        return self._arrays

    @property
    def position(self) -> FloatArray:
        return self._built()[0]

    @property
    def rotation(self) -> FloatArray:
        return self._built()[1]

    @property
    def velocity(self) -> FloatArray:
        return self._built()[2]

    @property
    def angular_velocity(self) -> FloatArray:
        return self._built()[3]

    def points_world(self, points_b: FloatArray) -> FloatArray:
        return self.position + points_b @ self.rotation.T

    def point_velocities(self, points_w: FloatArray) -> FloatArray:
        return self.velocity + (points_w - self.position) @ skew(self.angular_velocity).T


class BoardHistory:
    """Ring buffer of the planar board state at the physics rate, for delayed perception."""

    def __init__(self, dt: float, horizon_s: float = 2.0) -> None:
        self.dt = dt
        self.size = math.ceil(horizon_s / dt) + 2
        self.rows = np.zeros((self.size, len(HISTORY_FIELDS)))
        self.count = 0

    def push(self, board: BoardState) -> None:
        p, v = board.p, board.v
        self.rows[self.count % self.size] = (board.t, p[0], p[1], board.yaw, v[0], v[1], board.w[2])
        self.count += 1

    def delayed(self, delay_s: float) -> list[float]:
        """The row recorded ``delay_s`` ago (the oldest one if the history is shorter), as floats
        (``HISTORY_FIELDS``: the arithmetic of a person's brain on numpy scalars cost it twice)."""
        back = min(round(delay_s / self.dt), self.count - 1, self.size - 1)
        row: list[float] = self.rows[(self.count - 1 - back) % self.size].tolist()
        return row


class OUNoise:
    """Band-limited force noise (Ornstein-Uhlenbeck, stationary std ``sigma``)."""

    def __init__(self, rng: np.random.Generator, sigma: float, tau_s: float, dt: float, shape: tuple[int, ...]) -> None:
        self.rng = rng
        self.a = math.exp(-dt / tau_s)
        self.b = sigma * math.sqrt(1.0 - self.a * self.a)
        self.value = np.zeros(shape)

    def step(self) -> FloatArray:
        self.value *= self.a
        self.value += self.b * self.rng.standard_normal(self.value.shape)
        return self.value


class SmoothNoise:
    """Slow fluctuations (std ``sigma``) with a bounded rate: two cascaded first-order stages of
    time constant ``tau_s`` each. (A single Ornstein-Uhlenbeck stage has a white derivative: as a
    hand force its rate, and so the MTM, would be set by the analysis' low-pass, not the person.)

    Its state is plain floats (a person's brain steps it at 100 Hz on a few numbers, where numpy's
    per-call cost was most of it); :meth:`step` gives an array of ``shape``, :meth:`values` the
    same numbers flat."""

    def __init__(self, rng: np.random.Generator, sigma: float, tau_s: float, dt: float, shape: tuple[int, ...]) -> None:
        self.rng = rng
        self.shape = shape
        self.n = math.prod(shape)
        self.a = math.exp(-dt / tau_s)
        a = self.a
        # Var(stage 2) = Var(stage 1) (1 + a^2) / (1 + a)^2 for identical stages.
        var1 = sigma * sigma * (1.0 + a) ** 2 / (1.0 + a * a)
        self.b = math.sqrt(var1 * (1.0 - a * a))
        self._x = [0.0] * self.n
        self._value = [0.0] * self.n

    def advance(self, z: list[float]) -> list[float]:
        """One step driven by the standard normals ``z`` (flat, ``n`` of them)."""
        a, b, c = self.a, self.b, 1.0 - self.a
        x = self._x = [xi * a + b * zi for xi, zi in zip(self._x, z, strict=True)]
        value = self._value = [vi * a + c * xi for vi, xi in zip(self._value, x, strict=True)]
        return value

    def values(self) -> list[float]:
        return self.advance(self.rng.standard_normal(self.n).tolist())

    def step(self) -> FloatArray:
        return np.array(self.values()).reshape(self.shape)


class HandNoise:
    """The hands' force noise, band-limited as a person's is (an assumption in form and level; see
    :mod:`control.humans.params`): physiological tremor, a resonance near 10 Hz (std
    ``tremor_n``), plus slow postural drift below ~2 Hz (Ornstein-Uhlenbeck, 0.5 s, std
    ``drift_n``). White noise at the brain's rate, as the previous model had, puts most of its
    power in the torque *rate* and so in the MTM even while the board stands still.

    Plain floats, as :class:`SmoothNoise`; the tremor's and the drift's normals in one draw (the
    same numbers, in the same order, as a draw for each)."""

    TREMOR_HZ = 10.0
    TREMOR_DAMPING = 0.2
    DRIFT_TAU_S = 0.25

    def __init__(
        self, rng: np.random.Generator, tremor: float, drift: float, dt: float, shape: tuple[int, ...]
    ) -> None:
        self.rng = rng
        self.shape = shape
        self.n = math.prod(shape)
        w = 2.0 * math.pi * self.TREMOR_HZ * dt
        r = math.exp(-self.TREMOR_DAMPING * 2.0 * math.pi * self.TREMOR_HZ * dt)
        self.a1, self.a2 = 2.0 * r * math.cos(w * math.sqrt(max(1.0 - self.TREMOR_DAMPING**2, 0.0))), -r * r
        # Stationary variance of the AR(2) per unit input variance.
        gain = (1.0 - self.a2) / ((1.0 + self.a2) * ((1.0 - self.a2) ** 2 - self.a1**2))
        self.b_tremor = tremor / math.sqrt(gain) if gain > 0 else 0.0
        self._x1 = [0.0] * self.n
        self._x2 = [0.0] * self.n
        self.drift = SmoothNoise(rng, drift, self.DRIFT_TAU_S, dt, shape)

    def values(self) -> list[float]:
        """One step, flat (``n`` numbers)."""
        n, a1, a2, b = self.n, self.a1, self.a2, self.b_tremor
        z = self.rng.standard_normal(2 * n).tolist()
        x = [a1 * p + a2 * q + b * zi for p, q, zi in zip(self._x1, self._x2, z[:n], strict=True)]
        self._x2, self._x1 = self._x1, x
        return [xi + di for xi, di in zip(x, self.drift.advance(z[n:]), strict=True)]

    def step(self) -> FloatArray:
        return np.array(self.values()).reshape(self.shape)


class TwoHandedBody:
    """The "muscle" side of a person holding one end of the board by two handles.

    The person's "brain" (:meth:`think`, at ``think_hz``, 100 Hz by default: human motor control
    is far slower than the physics) sets where the hands should be, how fast those targets move,
    and what extra force to add (weight share, cues, noise). Every physics step the hands then
    act as a spring-damper towards those moving targets, which is what keeps the coupling with
    the board stable at any physics rate.
    """

    def __init__(self, params: ParticipantParams, points_b: FloatArray, dt: float, think_hz: float = 100.0) -> None:
        self.params = params
        self.points_b = points_b
        self._points_b = [tuple(p) for p in np.asarray(points_b, dtype=float).tolist()]
        self.dt = dt
        self.every = max(1, round(1.0 / (think_hz * dt)))
        self.think_dt = self.every * dt
        self.tick = 0
        # The hands' stiffness and damping (x, y, z), as floats for the per-tick impedance.
        self.k = (
            float(params.hand_stiffness_npm),
            float(params.hand_stiffness_npm),
            float(params.vertical_stiffness_npm),
        )
        self.d = (float(params.hand_damping_nspm), float(params.hand_damping_nspm), float(params.vertical_damping_nspm))
        self.stiffness_scale = 1.0
        # How much of the hands' impedance along ``compliant_axis`` (a world unit vector) the
        # person gives up (0: none; 1: all), e.g. an arm that pushes to signal and lets the board go.
        self.compliance = 0.0
        self.compliant_axis = np.array([0.0, 1.0, 0.0])
        # A person pulls sideways only so hard, then waits (params.max_hand_force_n).
        self.max_spring = params.max_hand_force_n
        self.targets = np.zeros((2, 3))
        self.target_velocity = np.zeros((2, 3))
        self.feedforward = np.zeros((2, 3))
        self.last_spring = np.zeros((2, 3))
        self.last_forces = np.zeros((2, 3))
        self.tension_scale = 1.0

    def think(self, t: float, board: BoardState, history: BoardHistory) -> None:
        raise NotImplementedError

    def anterior_pull(self, t: float, towards_m: float, tension: SmoothNoise) -> list[float]:
        """Each hand's pull towards the person (N, >= 0) at ``t``, with the board ``towards_m``
        nearer the person than it expects: the more, the more of the pull it lets go."""
        self.tension_scale += 0.1 * (max(0.0, 1.0 - towards_m / TENSION_GIVE_M) - self.tension_scale)
        k = self.params.tension_n * self.tension_scale * min(1.0, t / TENSION_RISE_S)
        return [k * min(max(1.0 + v, 0.0), PULL_MAX) for v in tension.values()]

    def step(self, t: float, board: BoardState, history: BoardHistory) -> tuple[FloatArray, FloatArray]:
        """Hand forces (2x3, world) and their points of application (2x3, world).

        Plain floats on the board's tuples (:class:`BoardState`): this runs every 2 ms tick, and
        on 3-vectors numpy's per-call cost would be most of it."""
        if self.tick % self.every == 0:
            self.think(t, board, history)
        self.tick += 1
        (px, py, pz), m, (vx, vy, vz), (wx, wy, wz) = board.p, board.m, board.v, board.w
        scale = self.stiffness_scale
        kx, ky, kz = self.k
        kx, ky, kz = kx * scale, ky * scale, kz * scale
        dx, dy, dz = self.d
        compliance = self.compliance
        nx, ny, nz = self.compliant_axis.tolist() if compliance > 0.0 else (0.0, 0.0, 0.0)
        max_spring = self.max_spring
        points, springs, forces = [], [], []
        for b, target, tv, ff in zip(
            self._points_b, self.targets.tolist(), self.target_velocity.tolist(), self.feedforward.tolist(), strict=True
        ):
            # The handle in the world, and its velocity v + w x r.
            rx, ry, rz = (
                m[0] * b[0] + m[1] * b[1] + m[2] * b[2],
                m[3] * b[0] + m[4] * b[1] + m[5] * b[2],
                m[6] * b[0] + m[7] * b[1] + m[8] * b[2],
            )
            point = [px + rx, py + ry, pz + rz]
            sx, sy, sz = kx * (target[0] - point[0]), ky * (target[1] - point[1]), kz * (target[2] - point[2])
            ex = dx * (tv[0] - (vx + wy * rz - wz * ry))
            ey = dy * (tv[1] - (vy + wz * rx - wx * rz))
            ez = dz * (tv[2] - (vz + wx * ry - wy * rx))
            if compliance > 0.0:
                along_s, along_d = (
                    compliance * (sx * nx + sy * ny + sz * nz),
                    compliance * (ex * nx + ey * ny + ez * nz),
                )
                sx, sy, sz = sx - along_s * nx, sy - along_s * ny, sz - along_s * nz
                ex, ey, ez = ex - along_d * nx, ey - along_d * ny, ez - along_d * nz
            # The limit is on pulling the board along where the person wants to go (beyond it the
            # person waits); holding the board against a motion it does not want goes further.
            # The limit moves smoothly between the two with the angle between the pull and the
            # hand's planned motion (a step in it would be a step in force).
            lateral = math.hypot(sx, sy)
            if lateral > max_spring:
                along = (sx * tv[0] + sy * tv[1]) / (lateral * (math.hypot(tv[0], tv[1]) + PLAN_SPEED_SCALE_MPS))
                limit = max_spring * (1.0 + (RESIST_FACTOR - 1.0) * min(1.0, max(0.0, 0.5 - along)))
                if lateral > limit:
                    sx, sy = sx * (limit / lateral), sy * (limit / lateral)
            points.append(point)
            springs.append([sx, sy, sz])
            forces.append([sx + ex + ff[0], sy + ey + ff[1], sz + ez + ff[2]])
        self.last_spring = np.array(springs)
        self.last_forces = out = np.array(forces)
        self.targets += self.target_velocity * self.dt
        return out, np.array(points)


def hand_impedance(
    params: ParticipantParams,
    targets_w: FloatArray,
    target_velocity_w: FloatArray,
    points_w: FloatArray,
    velocities_w: FloatArray,
    stiffness_scale: float = 1.0,
) -> FloatArray:
    """Cartesian impedance of two hands towards their targets: K (x* - x) + D (v* - v)."""
    k = (
        np.array([params.hand_stiffness_npm, params.hand_stiffness_npm, params.vertical_stiffness_npm])
        * stiffness_scale
    )
    d = np.array([params.hand_damping_nspm, params.hand_damping_nspm, params.vertical_damping_nspm])
    return k * (targets_w - points_w) + d * (target_velocity_w - velocities_w)


def skew(w: FloatArray) -> FloatArray:
    """The cross-product matrix: ``skew(w) @ r == np.cross(w, r)`` (far cheaper for tiny arrays)."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def moment_sum(points: FloatArray, forces: FloatArray) -> FloatArray:
    """Sum of ``r_i x F_i`` over rows (the torque of point forces about the origin)."""
    rx, ry, rz = points[:, 0], points[:, 1], points[:, 2]
    fx, fy, fz = forces[:, 0], forces[:, 1], forces[:, 2]
    return np.array(
        [float((ry * fz - rz * fy).sum()), float((rz * fx - rx * fz).sum()), float((rx * fy - ry * fx).sum())]
    )


def rot_z(theta: float) -> FloatArray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def smooth_window(t: float, on: float, off: float, ramp: float) -> float:
    """1 inside [on, off], raised-cosine ramps of ``ramp`` seconds on either side, else 0."""
    if t <= on or t >= off + ramp:
        return 0.0
    if t < on + ramp:
        return 0.5 - 0.5 * math.cos(math.pi * (t - on) / ramp)
    if t <= off:
        return 1.0
    return 0.5 + 0.5 * math.cos(math.pi * (t - off) / ramp)


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class Leader(Protocol):
    """What the trial loop asks of a simulated leader (the person model,
    :class:`control.humans.leader.HumanLeader`, or one driven from the 3D view's sliders): its
    "done", and its intent at its brain's rate (every ``every`` ticks). The simulated lab also
    steps its hands (:meth:`TwoHandedBody.step`)."""

    @property
    def every(self) -> int: ...

    @property
    def done(self) -> bool: ...

    def intent(self) -> dict[str, float | str | bool]: ...
