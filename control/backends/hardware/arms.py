"""Baxter's arms on the hardware: the joint impedance made safe for a person at the other end.

Eq. torque_imp, ``tau = Kp (q_set - q) - Kd qdot``, is what comanip commands in TORQUE_MODE (the
SDK adds its gravity compensation). Three rules keep it within what the arm and a person can take:

* **Soft start.** The set-point starts at the angles measured when commanding begins (as Rethink's
  torque example does) and moves to the paper's ``q_cmd`` on a minimum-jerk ramp (Eq.
  calc_min_jerk) whose duration keeps every joint under ``ramp_speed_radps`` at its peak, never
  shorter than ``min_ramp_s``. From Baxter's neutral pose a step to ``q_cmd`` would ask 51 N·m of
  e0 (its limit is 50) and 25-27 N·m of w1/w2 (limit 15).
* **Torque limits, chosen for a person.** Every joint's torque is clamped to ``torque_cap_nm``
  (:data:`PERSON_TORQUE_CAP_NM` by default: twice the most that trials with a person needed), and
  never above Baxter's URDF effort limits (s0 50, s1 100, e0 50, e1 50, w0-w2 15 N·m) times
  ``torque_limit_fraction``.
* **The grips' wrench is capped** (``grip_force_cap_n``, ``grip_torque_cap_nm``): beyond it the
  safety layer stops the trial (:meth:`HardwareBackend.safety_config`).
* **A blocked arm is a fault.** A joint whose torque stays at its cap for ``blocked_after_s``
  (an arm pushing against a person or an obstacle, where the torque would otherwise build up
  to the cap and stay there) stops the trial: :meth:`ArmTorques.blocked`.
* **Torque-rate limits.** Between two commands a joint's torque changes by at most
  ``torque_rate_per_s`` times its limit per second (the first command starts from zero added torque,
  which is what the arm had in position hold).

Pure: no I/O and no clocks; the caller passes the time of each command.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.errors import ConfigError
from control.humans.minjerk import MJ_PEAK_RATE, min_jerk
from control.types import FloatArray
from control.validate import in_range, positive

JOINTS = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
# Baxter's URDF effort limits (N·m), per arm in JOINTS order.
BAXTER_EFFORT_LIMITS_NM = (50.0, 100.0, 50.0, 50.0, 15.0, 15.0, 15.0)
# baxter_interface Limb.move_to_neutral(): the same for both arms.
BAXTER_NEUTRAL_RAD = (0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0)
# Baxter's joint limits (rad), from its URDF, per arm in JOINTS order (the right arm mirrors s0).
BAXTER_JOINT_LIMITS_RAD = (
    (-1.7016, 1.7016),
    (-2.147, 1.047),
    (-3.0541, 3.0541),
    (-0.05, 2.618),
    (-3.059, 3.059),
    (-1.5707, 2.094),
    (-3.059, 3.059),
)
# The joint-torque caps while a person is at the other end (N·m, per arm in JOINTS order): twice
# the largest |torque| either arm needed in 12 SITL trials with the arms holding the board (EVIC
# translations and rotations both ways, NNPC translation and rotation, seeds 1 and 2, timeouts
# included; 2026-12-24): s0 10.7, s1 15.2, e0 5.0, e1 7.3, w0 2.5, w1 4.4, w2 2.7, rounded up.
# A lab whose arms need more (gravity compensation that does not know its sensors and adapters)
# raises them in [hardware.arm_safety] torque_cap_nm, from `comanip hardware run`'s
# max_abs_torque_nm on its own trials.
PERSON_TORQUE_CAP_NM = (22.0, 31.0, 10.0, 15.0, 5.0, 9.0, 6.0)


@dataclass(frozen=True)
class ArmSafetyConfig:
    """Limits on what comanip asks of Baxter's arms (units in the names)."""

    torque_limit_fraction: float = 1.0
    torque_rate_per_s: float = 10.0
    ramp_speed_radps: float = 0.4
    min_ramp_s: float = 1.0
    torque_cap_nm: tuple[float, ...] = PERSON_TORQUE_CAP_NM
    blocked_after_s: float = 1.0
    # What one grip may apply at the board before the safety layer stops the trial (per F/T
    # sensor): the same 12 SITL trials reached 94.4 N and 24.2 N·m at one grip (an EVIC rotation
    # that timed out, a fight), so 120 N (1.27x) and 25 N·m (1.03x: a fight harder than that one
    # is stopped). At most the safety layer's own 150 N and 25 N·m.
    grip_force_cap_n: float = 120.0
    grip_torque_cap_nm: float = 25.0

    def __post_init__(self) -> None:
        in_range("arm_safety.torque_limit_fraction", self.torque_limit_fraction, 0.05, 1.0)
        positive("arm_safety.torque_rate_per_s", self.torque_rate_per_s)
        positive("arm_safety.ramp_speed_radps", self.ramp_speed_radps)
        positive("arm_safety.min_ramp_s", self.min_ramp_s)
        in_range("arm_safety.blocked_after_s", self.blocked_after_s, 0.05, 10.0)
        in_range("arm_safety.grip_force_cap_n", self.grip_force_cap_n, 1.0, 150.0)
        in_range("arm_safety.grip_torque_cap_nm", self.grip_torque_cap_nm, 0.1, 25.0)
        if len(self.torque_cap_nm) != len(JOINTS):
            raise ConfigError(
                f"arm_safety.torque_cap_nm: one cap per joint ({', '.join(JOINTS)}), got {len(self.torque_cap_nm)}"
            )
        for joint, cap, limit in zip(JOINTS, self.torque_cap_nm, BAXTER_EFFORT_LIMITS_NM, strict=True):
            if not 0.0 < cap <= limit:
                raise ConfigError(
                    f"arm_safety.torque_cap_nm: {joint} must be within 0 and Baxter's {limit:g} N·m, got {cap}"
                )

    def torque_limits(self) -> FloatArray:
        """Per joint, left arm then right (14,): the cap, never above the effort limit times
        ``torque_limit_fraction``."""
        return np.minimum(
            np.array(self.torque_cap_nm * 2), np.array(BAXTER_EFFORT_LIMITS_NM * 2) * self.torque_limit_fraction
        )


class ArmTorques:
    """Soft-started, limited joint impedance for both arms (14 joints, left then right)."""

    def __init__(
        self, kp: FloatArray, kd: FloatArray, q_cmd: FloatArray, config: ArmSafetyConfig | None = None
    ) -> None:
        self.config = config or ArmSafetyConfig()
        self.kp = np.asarray(kp, dtype=float)
        self.kd = np.asarray(kd, dtype=float)
        self.q_cmd = np.asarray(q_cmd, dtype=float).copy()
        self.limits = self.config.torque_limits()
        self.rate_limits = self.limits * self.config.torque_rate_per_s
        self.reset()

    def reset(self) -> None:
        """The next command soft-starts again from the angles it measures."""
        self.q0: FloatArray | None = None
        self.t0 = 0.0
        self.ramp_s = 0.0
        self.last_tau = np.zeros(14)
        self.last_t: float | None = None
        self.max_abs_tau = np.zeros(14)
        self.at_cap_since: list[float | None] = [None] * 14

    def set_target(self, q_cmd: FloatArray, q_now: FloatArray | None = None, t: float | None = None) -> None:
        """A new set-point: ramp to it from where the set-point is now (or from ``q_now``)."""
        q_cmd = np.asarray(q_cmd, dtype=float)
        if np.array_equal(q_cmd, self.q_cmd):
            return
        if self.q0 is not None and t is not None:
            self._begin(self.setpoint(t), t)
        elif q_now is not None and t is not None:
            self._begin(np.asarray(q_now, dtype=float), t)
        self.q_cmd = q_cmd.copy()
        if self.q0 is not None:
            self.ramp_s = self._ramp_duration(self.q0)

    def _ramp_duration(self, q0: FloatArray) -> float:
        extent = float(np.max(np.abs(self.q_cmd - q0)))
        return max(self.config.min_ramp_s, MJ_PEAK_RATE * extent / self.config.ramp_speed_radps)

    def _begin(self, q0: FloatArray, t: float) -> None:
        self.q0 = q0.copy()
        self.t0 = t
        self.ramp_s = self._ramp_duration(self.q0)

    def setpoint(self, t: float) -> FloatArray:
        """The ramped set-point at ``t`` (``q_cmd`` once the ramp is over)."""
        if self.q0 is None:
            return self.q_cmd
        s = min(max((t - self.t0) / self.ramp_s, 0.0), 1.0)
        return self.q0 + (self.q_cmd - self.q0) * min_jerk(s)

    @property
    def ramping(self) -> bool:
        return self.q0 is None or self.last_t is None or self.last_t - self.t0 < self.ramp_s

    def torques(self, q: FloatArray, qd: FloatArray, t: float) -> FloatArray:
        """Eq. torque_imp towards the ramped set-point, clamped and rate-limited (14,)."""
        if self.q0 is None:
            self._begin(np.asarray(q, dtype=float), t)
        tau = self.kp * (self.setpoint(t) - q) - self.kd * qd  # Eq. torque_imp
        np.clip(tau, -self.limits, self.limits, out=tau)
        if self.last_t is not None:
            step = self.rate_limits * max(t - self.last_t, 0.0)
            np.clip(tau, self.last_tau - step, self.last_tau + step, out=tau)
        else:
            step = self.rate_limits * 0.002  # the first command of a start: one tick's worth from zero
            np.clip(tau, -step, step, out=tau)
        self.last_tau = tau
        self.last_t = t
        np.maximum(self.max_abs_tau, np.abs(tau), out=self.max_abs_tau)
        at_cap = np.abs(tau) >= self.limits * (1.0 - 1e-9)
        since = self.at_cap_since
        for j in range(14):
            if not at_cap[j]:
                since[j] = None
            elif since[j] is None:
                since[j] = t
        return tau

    def blocked(self, t: float) -> str | None:
        """Which joint has been at its cap for ``blocked_after_s`` at ``t`` (the first), else None."""
        for j, since in enumerate(self.at_cap_since):
            if since is not None and t - since >= self.config.blocked_after_s:
                side = "left" if j < 7 else "right"
                return (
                    f"{side} arm's {JOINTS[j % 7]} has been at its {self.limits[j]:g} N·m cap for {t - since:.1f} "
                    "s: the arm is blocked (by the person, or by an obstacle)"
                )
        return None
