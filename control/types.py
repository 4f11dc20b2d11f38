"""Plain value types shared by backends, controllers and the runtime.

Frames: the *world* frame is the arena's (Z up). The *board* frame sits at the board's geometric
centre with the paper's axes (Fig. tabdir): X anterior (from the leader's end towards the
follower's end), Y lateral (to the leader's left), Z superior. The leader holds the -X end, the
follower (human or robot) the +X end.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from control.vocabulary import StopKind

FloatArray = NDArray[np.float64]
# Why a command stops the robot (set by the safety layer alone): ``estop`` at once, ``safety`` by
# a controlled deceleration to rest. On hardware either puts the arms in position hold.


@dataclass(frozen=True)
class BaseTwist:
    """Planar twist of the mobile base in its own frame (m/s, m/s, rad/s)."""

    vx_mps: float = 0.0
    vy_mps: float = 0.0
    wz_radps: float = 0.0

    def as_array(self) -> FloatArray:
        return np.array([self.vx_mps, self.vy_mps, self.wz_radps])


@dataclass(frozen=True)
class Command:
    """What a controller asks of the robot for one tick.

    Attributes:
        twist: base twist in the base frame.
        arm_q_cmd: optional joint set-points (left 7, right 7) for the arm impedance; ``None``
            keeps the configured ones.
        mode: the controller's current mode, shown in the console and recorded (e.g.
            ``"left_translation"``); a name only, never read for what the robot does.
        stop: set when the command stops the robot (:data:`StopKind`); the hardware backend
            then holds the arms, whatever the mode's name.
    """

    twist: BaseTwist = field(default_factory=BaseTwist)
    arm_q_cmd: FloatArray | None = None
    mode: str = "idle"
    stop: StopKind | None = None


@dataclass(frozen=True)
class WrenchSample:
    """One F/T sensor sample: wrench applied to the board at the sensor, in the board frame."""

    t: float
    force_n: FloatArray
    torque_nm: FloatArray
    seq: int


@dataclass(frozen=True)
class PoseSample:
    """One motion-capture sample of the board: position (m) and quaternion (x, y, z, w) in world."""

    t: float
    position_m: FloatArray
    quaternion_xyzw: FloatArray
    seq: int


@dataclass(frozen=True)
class JointSample:
    """Joint states of both arms (left 7 then right 7): rad, rad/s, commanded N·m."""

    t: float
    q_rad: FloatArray
    qd_radps: FloatArray
    tau_nm: FloatArray


class JointCommandSent(NamedTuple):
    """Baxter's JointCommand as sent: its ``mode`` (3: torques in N·m; 1: position hold, angles in
    rad), the 14 ``values`` (left arm, then right) and the trial's count of commands sent."""

    mode: int
    values: FloatArray
    seq: int

    def recorded(self) -> FloatArray:
        """The trial file's ``joint_cmd`` row: the mode, then the values."""
        return np.concatenate(([float(self.mode)], self.values))


@dataclass(frozen=True)
class Observation:
    """What a backend reports for one tick; the newest sample of each stream.

    ``ft`` maps a sensor name (``"left"``, ``"right"``) to its newest sample; ``pose`` is the newest
    motion-capture sample; each carries its own timestamp so staleness can be judged.
    """

    t: float
    ft: dict[str, WrenchSample]
    sensor_positions_b: dict[str, FloatArray]
    pose: PoseSample | None
    joints: JointSample | None
    base_twist: BaseTwist
    base_pose_world: FloatArray
