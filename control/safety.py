"""The safety layer between controller and backend.

Every tick the controller's command passes through :meth:`SafetyLayer.filter`:

* **e-stop**: the twist is zeroed at once, no ramp;
* **faults** (latched until :meth:`SafetyLayer.reset`): a non-finite sensor value or command, a
  force or torque beyond its limit on either F/T sensor (BMVIC sheared Baxter's arm parts in the
  paper), or stale data (no new F/T or pose sample within the configured time); each becomes a
  controlled stop, decelerating at ``stop_decel``;
* otherwise the twist is clamped to its limits and then rate-limited in acceleration and jerk.

Every intervention is a :class:`SafetyEvent` with its reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from control.controllers.motion import saturate
from control.types import BaseTwist, Command, Observation
from control.validate import positive
from control.vocabulary import StopRule

# The names of the modes the safety layer puts in place of the controller's while it stops the
# robot (its commands also say so in ``Command.stop``, which is what acts); recorded in trial
# files and results, where the analysis reads them back with :func:`is_stop_mode`.
ESTOP_MODE = "estop"
SAFETY_STOP_MODE = "safety_stop"  # followed by ":RULE"


def safety_stop_mode(rule: StopRule) -> str:
    """The recorded mode of the safety layer's stop for ``rule``."""
    return f"{SAFETY_STOP_MODE}:{rule}"


def is_stop_mode(mode: str) -> bool:
    """Whether a recorded mode is the safety layer's stop (an E-STOP or a rule's), as
    :data:`ESTOP_MODE` and :func:`safety_stop_mode` name them."""
    return mode in (ESTOP_MODE, SAFETY_STOP_MODE) or mode.startswith(SAFETY_STOP_MODE + ":")


@dataclass(frozen=True)
class SafetyConfig:
    max_linear_speed_mps: float = 0.6
    max_angular_speed_radps: float = 0.8
    max_linear_accel_mps2: float = 1.0
    max_angular_accel_radps2: float = 1.5
    max_linear_jerk_mps3: float = 20.0
    max_angular_jerk_radps3: float = 30.0
    max_force_n: float = 150.0
    max_torque_nm: float = 25.0
    stale_ft_s: float = 0.05
    stale_pose_s: float = 0.05
    stop_linear_decel_mps2: float = 1.0
    stop_angular_decel_radps2: float = 1.5

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            positive(f"safety.{name}", value)


@dataclass(frozen=True)
class SafetyEvent:
    t: float
    rule: StopRule
    detail: str
    action: str

    def to_json(self) -> dict[str, object]:
        return {"t": round(self.t, 4), "rule": self.rule, "detail": self.detail, "action": self.action}


class SafetyLayer:
    """Stateful filter; one per trial."""

    def __init__(self, config: SafetyConfig | None = None, sensor_names: tuple[str, ...] = ("left", "right")) -> None:
        self.config = config or SafetyConfig()
        self.names = sensor_names
        self.events: list[SafetyEvent] = []
        self.reset()

    def reset(self) -> None:
        """Clear latched faults and e-stop; the next command starts from rest."""
        self.fault: StopRule | None = None
        self.estopped = False
        self.v = [0.0, 0.0, 0.0]
        self.a = [0.0, 0.0, 0.0]
        self.started_at: float | None = None
        # The samples whose values were last checked: a sensor's sample stays the newest for
        # several ticks (F/T at 100 Hz, motion capture at 200 Hz, the loop at 500 Hz), and what
        # it holds cannot change, so only its age is judged again.
        self._checked_ft: dict[str, object] = {}
        self._checked_pose: object = None

    @property
    def stopped(self) -> bool:
        return self.estopped or self.fault is not None

    def estop(self, t: float, reason: str = "operator") -> None:
        if not self.estopped:
            self.estopped = True
            self.events.append(SafetyEvent(t, "estop", reason, "immediate_stop"))

    def trip(self, t: float, rule: StopRule, detail: str) -> None:
        """Latch a fault from outside the layer (e.g. the runtime's deadline budget)."""
        self._trip(t, rule, detail)

    def _trip(self, t: float, rule: StopRule, detail: str) -> None:
        if self.fault is None:
            self.fault = rule
            self.events.append(SafetyEvent(t, rule, detail, "controlled_stop"))

    def _check(self, obs: Observation, command: Command) -> None:
        c = self.config
        t = obs.t
        if self.started_at is None:
            self.started_at = t
        for name in self.names:
            sample = obs.ft.get(name)
            if sample is None:
                if t - self.started_at > c.stale_ft_s:
                    self._trip(t, "stale_ft", f"no sample from F/T sensor {name!r} within {c.stale_ft_s} s")
                continue
            checked = self._checked_ft.get(name) is sample
            f, tq = sample.force_n, sample.torque_nm
            if not checked and not all(math.isfinite(float(x)) for x in (*f, *tq)):
                self._trip(t, "non_finite_sensor", f"F/T sensor {name!r} reported a non-finite value")
                continue
            if t - sample.t > c.stale_ft_s:
                self._trip(
                    t, "stale_ft", f"F/T sensor {name!r} silent for {t - sample.t:.3f} s (limit {c.stale_ft_s} s)"
                )
            if checked:
                continue
            self._checked_ft[name] = sample
            force = math.sqrt(float(f[0]) ** 2 + float(f[1]) ** 2 + float(f[2]) ** 2)
            torque = math.sqrt(float(tq[0]) ** 2 + float(tq[1]) ** 2 + float(tq[2]) ** 2)
            if force > c.max_force_n:
                self._trip(t, "wrench_limit", f"F/T sensor {name!r}: force {force:.1f} N > {c.max_force_n} N")
            elif torque > c.max_torque_nm:
                self._trip(t, "wrench_limit", f"F/T sensor {name!r}: torque {torque:.2f} N·m > {c.max_torque_nm} N·m")
        pose = obs.pose
        if pose is None:
            if t - self.started_at > c.stale_pose_s:
                self._trip(t, "stale_pose", f"no motion-capture sample within {c.stale_pose_s} s")
        else:
            finite = pose is self._checked_pose or all(
                math.isfinite(float(x)) for x in (*pose.position_m, *pose.quaternion_xyzw)
            )
            if not finite:
                self._trip(t, "non_finite_sensor", "motion capture reported a non-finite pose")
            else:
                self._checked_pose = pose
                if t - pose.t > c.stale_pose_s:
                    self._trip(
                        t, "stale_pose", f"motion capture silent for {t - pose.t:.3f} s (limit {c.stale_pose_s} s)"
                    )
        tw = command.twist
        if not (math.isfinite(tw.vx_mps) and math.isfinite(tw.vy_mps) and math.isfinite(tw.wz_radps)):
            self._trip(t, "non_finite_command", f"controller commanded {tw}")

    def filter(self, obs: Observation, command: Command, dt: float) -> Command:
        """The command made safe for this tick (never non-finite)."""
        c = self.config
        if self.estopped:
            self.v = [0.0, 0.0, 0.0]
            self.a = [0.0, 0.0, 0.0]
            return Command(mode=ESTOP_MODE, stop="estop")
        self._check(obs, command)
        if self.fault is not None:
            self.a = [0.0, 0.0, 0.0]
            decel = (c.stop_linear_decel_mps2, c.stop_linear_decel_mps2, c.stop_angular_decel_radps2)
            for i in range(3):
                step = decel[i] * dt
                v = self.v[i]
                self.v[i] = v - step if v > step else v + step if v < -step else 0.0
            return Command(twist=BaseTwist(*self.v), mode=safety_stop_mode(self.fault), stop="safety")
        tw = command.twist
        target = (
            saturate(tw.vx_mps, c.max_linear_speed_mps),
            saturate(tw.vy_mps, c.max_linear_speed_mps),
            saturate(tw.wz_radps, c.max_angular_speed_radps),
        )
        limits = (
            (c.max_linear_accel_mps2, c.max_linear_jerk_mps3),
            (c.max_linear_accel_mps2, c.max_linear_jerk_mps3),
            (c.max_angular_accel_radps2, c.max_angular_jerk_radps3),
        )
        for i in range(3):
            a_max, j_max = limits[i]
            error = target[i] - self.v[i]
            # The largest acceleration that can still be jerked back to zero on reaching the target.
            wanted = math.copysign(min(a_max, math.sqrt(2.0 * j_max * abs(error))), error)
            a = self.a[i] + saturate(wanted - self.a[i], j_max * dt)
            v = self.v[i] + a * dt
            if error * (target[i] - v) <= 0.0:
                v, a = target[i], 0.0
            self.v[i], self.a[i] = v, a
        return Command(twist=BaseTwist(*self.v), arm_q_cmd=command.arm_q_cmd, mode=command.mode)
