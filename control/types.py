"""Plain value types shared by backends, controllers and the runtime, and the data path's message
set: each sample type the trial file records declares its channel (``CHANNEL``, or
:meth:`WrenchSample.channel_of` for a sensor's), its value fields in the file's order
(``FIELDS``: bare names whose units :func:`control.runtime.channels.unit_name` adds) and its row
(``values()``); :meth:`control.runtime.recorder.TrialRecorder.take` records one
(:mod:`control.runtime.channels` builds the file's layout from them).

Frames: the *world* frame is the arena's (Z up). The *board* frame sits at the board's geometric
centre with the paper's axes (Fig. tabdir): X anterior (from the leader's end towards the
follower's end), Y lateral (to the leader's left), Z superior. The leader holds the -X end, the
follower (human or robot) the +X end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar, Protocol

import numpy as np
from numpy.typing import NDArray

from control.vocabulary import StopKind

FloatArray = NDArray[np.float64]
JOINT_NAMES = tuple(f"{side}_{j}" for side in ("left", "right") for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2"))


class Recorded(Protocol):
    """A sample the trial file records: its time (s), sequence number and row of ``FIELDS``."""

    FIELDS: ClassVar[tuple[str, ...]]

    @property
    def t(self) -> float: ...

    @property
    def seq(self) -> int: ...

    def values(self) -> FloatArray: ...


# Why a command stops the robot (set by the safety layer alone): ``estop`` at once, ``safety`` by
# a controlled deceleration to rest. On hardware either puts the arms in position hold.


@dataclass(frozen=True)
class BaseTwist:
    """Planar twist of the mobile base in its own frame (m/s, m/s, rad/s)."""

    vx_mps: float = 0.0
    vy_mps: float = 0.0
    wz_radps: float = 0.0

    # Recorded as a controller's command (``controller_cmd``) and as sent (``base_cmd``).
    FIELDS: ClassVar[tuple[str, ...]] = ("vx", "vy", "wz")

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
    """One F/T sensor sample: wrench applied to the board at the sensor, in the board frame.
    Recorded in its sensor's channel (``ft_left``, ``ft_right``) at the sensor's own rate; ``t``
    is when it arrived (an ATI Net F/T's RDT stream carries no clock, only its sequence)."""

    t: float
    force_n: FloatArray
    torque_nm: FloatArray
    seq: int

    FIELDS: ClassVar[tuple[str, ...]] = ("fx", "fy", "fz", "tx", "ty", "tz")

    @staticmethod
    def channel_of(sensor: str) -> str:
        return f"ft_{sensor}"

    def values(self) -> FloatArray:
        return np.concatenate([self.force_n, self.torque_nm])


@dataclass(frozen=True)
class PoseSample:
    """One motion-capture sample of the board: position (m) and quaternion (x, y, z, w) in world.

    ``t`` is when the frame was measured, on this computer's clock: where the system has a clock
    of its own (NatNet's frame timestamp, Cortex's frame numbers) it is carried over from that
    clock (:class:`~control.backends.hardware.udp.DeviceClock`), so frames taken 5 ms apart are
    5 ms apart however unevenly they arrived. ``received_t`` is when it arrived here (``None``:
    not known apart from ``t``); the trial file records the difference as ``latency_s``."""

    t: float
    position_m: FloatArray
    quaternion_xyzw: FloatArray
    seq: int
    received_t: float | None = None

    CHANNEL: ClassVar[str] = "mocap"
    FIELDS: ClassVar[tuple[str, ...]] = ("x", "y", "z", "qx", "qy", "qz", "qw", "latency")

    def values(self) -> FloatArray:
        latency = math.nan if self.received_t is None else self.received_t - self.t
        return np.concatenate([self.position_m, self.quaternion_xyzw, [latency]])


@dataclass(frozen=True)
class JointSample:
    """Joint states of both arms (left 7 then right 7): rad, rad/s, commanded N·m."""

    t: float
    q_rad: FloatArray
    qd_radps: FloatArray
    tau_nm: FloatArray

    CHANNEL: ClassVar[str] = "joints"
    FIELDS: ClassVar[tuple[str, ...]] = tuple(f"{kind}_{n}" for kind in ("q", "qd", "tau") for n in JOINT_NAMES)

    def values(self) -> FloatArray:
        return np.concatenate([self.q_rad, self.qd_radps, self.tau_nm])


@dataclass(frozen=True)
class JointCommandSent:
    """Baxter's JointCommand as sent, at ``t``: its ``mode`` (3: torques in N·m; 1: position hold,
    angles in rad), the 14 values of ``command`` (left arm, then right) and the trial's count of
    commands sent (``seq``)."""

    t: float
    mode: int
    command: FloatArray
    seq: int

    # Hardware: recorded in ``joint_cmd``, the mode and then the values. (Files written before
    # 2026-12-24 carry the mode in ``seq``; ``load_trial`` gives them the column.)
    CHANNEL: ClassVar[str] = "joint_cmd"
    FIELDS: ClassVar[tuple[str, ...]] = ("baxter_mode", *(f"cmd_{n}" for n in JOINT_NAMES))

    def values(self) -> FloatArray:
        """The trial file's ``joint_cmd`` row: the mode, then the values."""
        return np.concatenate(([float(self.mode)], self.command))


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
