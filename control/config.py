"""The lab's configuration: frozen dataclasses with the paper's values as defaults.

Every field carries its unit in its name. Each class validates itself on construction, so a bad
value fails at the edge (CLI, config file) with a message naming the field, never in the loop.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Any, TypeVar

import numpy as np

from control.errors import ConfigError
from control.types import FloatArray
from control.validate import in_range, non_negative, positive, vector

T = TypeVar("T")

# Section "Robot Hardware Platform Description": impedance gains and set-points of both arms.
PAPER_KP = (40.0, 120.0, 40.0, 16.0, 8.0, 10.0, 12.0)
PAPER_KD = (7.0, 8.0, 4.0, 7.0, 1.5, 1.5, 1.0)
PAPER_Q_CMD_LEFT = (0.0, -0.84, -1.27, 2.26, -0.34, -1.22, -2.25)
PAPER_Q_CMD_RIGHT = (0.0, -0.84, 1.27, 2.26, 0.34, -1.22, 2.25)
GRAVITY_MPS2 = 9.81


@dataclass(frozen=True)
class BoardConfig:
    """The table: a 1.22 x 0.59 x 0.02 m board of 10.3 kg (section "Table").

    The long side lies along the board's X axis. Handles: the leader's two at the -X end, the
    follower's two at the +X end, ``handle_y_m`` to each side and ``handle_drop_m`` below the
    mid-plane (the paper's lever arm ``d`` in Eq. torque_on_board).
    """

    length_m: float = 1.22
    width_m: float = 0.59
    thickness_m: float = 0.02
    mass_kg: float = 10.3
    handle_y_m: float = 0.25
    handle_drop_m: float = 0.02

    def __post_init__(self) -> None:
        positive("board.length_m", self.length_m)
        positive("board.width_m", self.width_m)
        positive("board.thickness_m", self.thickness_m)
        positive("board.mass_kg", self.mass_kg)
        in_range("board.handle_y_m", self.handle_y_m, 0.0, self.width_m / 2)
        non_negative("board.handle_drop_m", self.handle_drop_m)

    def inertia_diag_kgm2(self) -> FloatArray:
        """Principal moments of a rectangular prism about its centre."""
        m, a, b, c = self.mass_kg, self.length_m, self.width_m, self.thickness_m
        return np.array([m * (b * b + c * c) / 12.0, m * (a * a + c * c) / 12.0, m * (a * a + b * b) / 12.0])

    def handle_points_b(self, end: int) -> FloatArray:
        """The two handle points (left-of-leader first) of one end (-1 leader, +1 follower)."""
        x = end * self.length_m / 2
        return np.array([[x, self.handle_y_m, -self.handle_drop_m], [x, -self.handle_y_m, -self.handle_drop_m]])


@dataclass(frozen=True)
class MecanumConfig:
    """Four-wheel mecanum platform (AMP-I class): geometry and drive limits.

    ``lx_m``/``ly_m`` are the half wheel-base and half track; limits apply per wheel.
    """

    wheel_radius_m: float = 0.1016
    lx_m: float = 0.27
    ly_m: float = 0.24
    max_wheel_speed_radps: float = 10.0
    max_wheel_accel_radps2: float = 12.0

    def __post_init__(self) -> None:
        positive("mecanum.wheel_radius_m", self.wheel_radius_m)
        positive("mecanum.lx_m", self.lx_m)
        positive("mecanum.ly_m", self.ly_m)
        positive("mecanum.max_wheel_speed_radps", self.max_wheel_speed_radps)
        positive("mecanum.max_wheel_accel_radps2", self.max_wheel_accel_radps2)


@dataclass(frozen=True)
class ArmConfig:
    """Joint impedance of both arms, Eq. torque_imp: tau = Kp (q_cmd - q) - Kd qdot (+ gravity)."""

    kp_nm_per_rad: tuple[float, ...] = PAPER_KP
    kd_nms_per_rad: tuple[float, ...] = PAPER_KD
    q_cmd_left_rad: tuple[float, ...] = PAPER_Q_CMD_LEFT
    q_cmd_right_rad: tuple[float, ...] = PAPER_Q_CMD_RIGHT
    gravity_compensation: bool = True

    def __post_init__(self) -> None:
        for name in ("kp_nm_per_rad", "kd_nms_per_rad"):
            for i, v in enumerate(vector(f"arm.{name}", getattr(self, name), 7)):
                non_negative(f"arm.{name}[{i}]", v)
        vector("arm.q_cmd_left_rad", self.q_cmd_left_rad, 7)
        vector("arm.q_cmd_right_rad", self.q_cmd_right_rad, 7)


@dataclass(frozen=True)
class GripConfig:
    """Stiffness of each wrist's hold on its handle (F/T sensor plus adapter), as a spring-damper.

    Stiff enough that the grip deflects about a millimetre under the board's weight, soft enough to
    stay stable when coupled explicitly to the 0.9 kg wrist at 500 Hz.
    """

    stiffness_npm: float = 20000.0
    damping_nspm: float = 130.0
    rotational_stiffness_nmprad: float = 1000.0
    rotational_damping_nmsprad: float = 6.0

    def __post_init__(self) -> None:
        for f in fields(self):
            positive(f"grip.{f.name}", getattr(self, f.name))


@dataclass(frozen=True)
class SensorConfig:
    """Sensor rates, noise (1 sigma) and bias; every sample is stamped by the simulation clock.

    F/T defaults follow an ATI Mini45 on a Net F/T box at 100 Hz; motion capture a Cortex/Kestrel
    system at 200 Hz.
    """

    ft_rate_hz: float = 100.0
    ft_force_noise_n: float = 0.06
    ft_torque_noise_nm: float = 0.002
    ft_force_bias_n: float = 0.4
    ft_torque_bias_nm: float = 0.02
    mocap_rate_hz: float = 200.0
    mocap_position_noise_m: float = 0.0004
    mocap_angle_noise_rad: float = 0.001
    mocap_latency_s: float = 0.005
    joint_rate_hz: float = 500.0
    joint_position_noise_rad: float = 1e-4

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            (positive if f.name.endswith("rate_hz") else non_negative)(f"sensors.{f.name}", value)


@dataclass(frozen=True)
class PhysicsConfig:
    """Physics stepping: 500 Hz as the paper's arm and control loop."""

    rate_hz: float = 500.0
    solver_iterations: int = 10
    gui: bool = False
    visuals: bool = False

    def __post_init__(self) -> None:
        in_range("physics.rate_hz", self.rate_hz, 100.0, 5000.0)
        in_range("physics.solver_iterations", self.solver_iterations, 1, 500)

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class LabConfig:
    """Everything the simulated lab needs; defaults reproduce the paper's set-up."""

    board: BoardConfig = field(default_factory=BoardConfig)
    mecanum: MecanumConfig = field(default_factory=MecanumConfig)
    arm: ArmConfig = field(default_factory=ArmConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    grip: GripConfig = field(default_factory=GripConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    board_height_m: float = 0.85
    robot_urdf: str | None = None

    def __post_init__(self) -> None:
        positive("board_height_m", self.board_height_m)


def from_mapping(cls: type[T], data: dict[str, Any], prefix: str = "") -> T:
    """Build a (nested) config dataclass from a mapping, rejecting unknown keys by name.

    Raises:
        ConfigError: an unknown key, or a value its field rejects.
    """
    if not is_dataclass(cls):
        raise TypeError(f"{cls} is not a dataclass")
    known = {f.name: f for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key not in known:
            raise ConfigError(f"unknown field {prefix}{key!r}; known: {', '.join(sorted(known))}")
        default = getattr(cls(), key)
        if is_dataclass(default) and isinstance(value, dict):
            kwargs[key] = from_mapping(type(default), value, prefix=f"{prefix}{key}.")
        elif isinstance(default, tuple):
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"{prefix or cls.__name__}: {exc}") from exc


def with_overrides(config: T, **changes: Any) -> T:
    """``dataclasses.replace`` that re-validates (the dataclasses are frozen)."""
    return replace(config, **changes)  # type: ignore[type-var]
