"""What Baxter and the mecanum base do with the commands they receive, in the SITL lab.

Baxter (the SDK's documented behaviour): each arm is in one of four states.

* ``hold`` (position hold): at start, after its joint command timeout passes without a new
  command, and once enabled again. It holds the angles it had when it entered the state.
* ``off``: while disabled (``/robot/state`` enabled false) or e-stopped: motor power off, as on
  Baxter (the Rethink SDK wiki, "Robot State and EStop"): no torque and no gravity
  compensation, joint commands ignored; the arm falls and the robot's end of the board drops.
* ``torque`` (TORQUE_MODE, ``mode = 3``): the commanded torques are applied as they are, plus the
  SDK's gravity compensation unless ``suppress_gravity_compensation`` has been published within the
  last 0.2 s (the SDK needs it above 5 Hz to stay off). A command not renewed within
  ``joint_command_timeout`` (0.2 s by default; clients set it on
  ``/robot/limb/<side>/joint_command_timeout``) drops the arm to ``hold``.
* ``position`` (POSITION_MODE, ``mode = 1``): the arm servoes to the commanded angles.

The timeout runs on the robot's own clock, the simulation's (``now``, and the time each command
arrived on it): a lab that falls behind the wall clock never times a command out that arrived in
time, and a control process that stops sending is timed out on schedule. It is checked every
physics tick (2 ms); Baxter checks it in its 1 kHz loop.

Baxter's gravity compensation is a model: ``gravity_error`` (``comanip sitl --gravity-error``,
0 by default) is the share of the true gravity torque it misses.

Position servoing and hold: the set point moves to the commanded (or held) angles no faster than
the SDK's joint position speed ratio (``set_joint_position_speed``, 0.3 by default) times each
joint's top speed (Baxter's hardware specification: 2.0 rad/s at s0-e1, 4.0 at the wrists), and a
stiff joint PD (10x the paper's stiffness, 3x its damping) with gravity compensation tracks it.
Rethink documents neither its position controller's gains nor its stiffness, so these gains are
an assumption. Measured in the SITL lab: 20 N pushed along the resting board moves it 4.9 mm
against the held arms (15.2 mm with the earlier 3x stiffness and 2x damping).

The series-elastic actuators deliver torque through a spring and their own torque loop: the
applied torque follows the arm's demand (commanded torques, the gravity model, the position
servo) through a first-order lag of ``torque_bandwidth_hz`` (``comanip sitl
--torque-bandwidth-hz``, 25 Hz by default; 0: instant). Rethink publishes no bandwidth for
Baxter's SEAs; 25 Hz is an assumption within the 10-30 Hz that series-elastic torque loops of
this kind reach. Baxter's own collision-safety reflexes, which modify commands on an impact, are
not modelled. Every applied torque is clamped to Baxter's effort limits (the motors can give no
more); the largest *commanded* torque per joint is kept so a test can tell whether the client
ever asked for more.

The base: a ``geometry_msgs/Twist`` is followed until ``watchdog_s`` passes without a new one, then
the base is commanded to zero (real base drivers have such a command timeout: 0.5 s by default,
as ``diff_drive_controller``'s ``cmd_vel_timeout``; mecanum controllers' default to 1.0 s;
``comanip sitl --base-watchdog-s``). comanip relies on it only when rosbridge itself is lost: a
control process that dies or stalls is covered by its safety monitor.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

from control.backends.hardware.arms import BAXTER_EFFORT_LIMITS_NM
from control.config import ArmConfig
from control.types import BaseTwist, FloatArray

SIDES = ("left", "right")
DEFAULT_COMMAND_TIMEOUT_S = 0.2
GRAVITY_SUPPRESS_WINDOW_S = 0.2
TORQUE_MODE = 3
POSITION_MODE = 1
# Baxter's top joint speeds (rad/s, s0 s1 e0 e1 w0 w1 w2; Rethink's hardware specification) and
# the SDK's default joint position speed ratio.
MAX_JOINT_SPEED_RADPS = (2.0, 2.0, 2.0, 2.0, 4.0, 4.0, 4.0)
POSITION_SPEED_RATIO = 0.3
HOLD_KP_SCALE = 10.0
HOLD_KD_SCALE = 3.0
DEFAULT_TORQUE_BANDWIDTH_HZ = 25.0


@dataclass
class ArmSide:
    mode: str = "hold"
    target: FloatArray = field(default_factory=lambda: np.zeros(7))  # the commanded (or held) angles
    setpoint: FloatArray = field(default_factory=lambda: np.zeros(7))  # where the servo is now, on its way there
    applied: FloatArray = field(default_factory=lambda: np.zeros(7))  # the actuators' torque (the SEA lag's state)
    torques: FloatArray = field(default_factory=lambda: np.zeros(7))
    last_command_t: float = -1e9
    timeout_s: float = DEFAULT_COMMAND_TIMEOUT_S
    suppress_t: float = -1e9
    commands: int = 0
    max_commanded: FloatArray = field(default_factory=lambda: np.zeros(7))
    over_limit: int = 0


class SitlBaxter:
    """Both arms' command state; ``effort()`` is the lab's torque source (``SimLab.arm_effort``)."""

    def __init__(
        self,
        arm: ArmConfig,
        gravity_error: float = 0.0,
        *,
        dt_s: float = 0.002,
        torque_bandwidth_hz: float = DEFAULT_TORQUE_BANDWIDTH_HZ,
    ) -> None:
        """``gravity_error``: the share of the true gravity torque that Baxter's own gravity model
        misses (its model knows nothing of the F/T sensors and adapters at the wrists); the
        controller's torques must make it up. ``dt_s``: the physics step (one ``effort`` call);
        ``torque_bandwidth_hz``: the SEAs' torque lag (0: none)."""
        self.lock = threading.Lock()
        self.gravity_known = 1.0 - float(gravity_error)
        self.sides = {side: ArmSide() for side in SIDES}
        self.limits = np.array(BAXTER_EFFORT_LIMITS_NM)
        self.kp_hold = np.array(arm.kp_nm_per_rad) * HOLD_KP_SCALE
        self.kd_hold = np.array(arm.kd_nms_per_rad) * HOLD_KD_SCALE
        self.dt_s = dt_s
        self.max_step = np.array(MAX_JOINT_SPEED_RADPS) * POSITION_SPEED_RATIO * dt_s
        self.torque_bandwidth_hz = torque_bandwidth_hz
        self.lag = 1.0 - float(np.exp(-2.0 * np.pi * torque_bandwidth_hz * dt_s)) if torque_bandwidth_hz > 0 else 1.0
        self.enabled = True
        self.stopped = False
        self.now = 0.0
        self._needs_hold = True

    def reset(self) -> None:
        """A new world: both arms in hold where they are."""
        with self.lock:
            for side in self.sides.values():
                side.mode = "hold"
                side.last_command_t = -1e9
            self._needs_hold = True

    def command(self, side: str, mode: int, values: list[float], t: float) -> str | None:
        """A JointCommand for one arm; returns an error text for a command Baxter rejects."""
        if mode not in (TORQUE_MODE, POSITION_MODE):
            return f"JointCommand mode {mode} is not simulated (TORQUE_MODE 3 and POSITION_MODE 1 are)"
        if len(values) != 7 or not all(np.isfinite(values)):
            return f"JointCommand for the {side} arm needs 7 finite values, got {values!r}"
        with self.lock:
            arm = self.sides[side]
            arm.commands += 1
            if arm.mode == "off":
                return None  # motor power is off: Baxter ignores joint commands
            arm.last_command_t = t
            v = np.asarray(values, dtype=float)
            if mode == TORQUE_MODE:
                arm.mode = "torque"
                arm.torques = v
                np.maximum(arm.max_commanded, np.abs(v), out=arm.max_commanded)
                if np.any(np.abs(v) > self.limits + 1e-9):
                    arm.over_limit += 1
            else:
                arm.mode = "position"
                arm.target = v
        return None

    def set_timeout(self, side: str, seconds: float) -> None:
        with self.lock:
            self.sides[side].timeout_s = float(seconds)

    def suppress_gravity(self, side: str, t: float) -> None:
        with self.lock:
            self.sides[side].suppress_t = t

    def modes(self) -> dict[str, str]:
        with self.lock:
            return {name: side.mode for name, side in self.sides.items()}

    def effort(self, q: FloatArray, qd: FloatArray, gravity: FloatArray) -> FloatArray:
        """Applied torques for both arms (14,), at the lab's time ``self.now``."""
        tau = np.empty(14)
        t = self.now
        with self.lock:
            if self._needs_hold:
                for k, side in enumerate(self.sides.values()):
                    side.target = q[7 * k : 7 * k + 7].copy()
                    side.setpoint = side.target.copy()
                    side.applied = np.zeros(7)
                self._needs_hold = False
            for k, side in enumerate(self.sides.values()):
                sl = slice(7 * k, 7 * k + 7)
                if not self.enabled or self.stopped:
                    # Motor power off (the Rethink SDK wiki, "Robot State and EStop"): no torque,
                    # no gravity compensation, commands ignored; the arm falls.
                    side.mode = "off"
                    side.applied = np.zeros(7)
                    tau[sl] = 0.0
                    continue
                if side.mode == "off":  # enabled again: Baxter holds where the arm is
                    side.mode = "hold"
                    side.target = q[sl].copy()
                    side.setpoint = side.target.copy()
                elif side.mode in ("torque", "position") and t - side.last_command_t > side.timeout_s:
                    side.mode = "hold"  # the joint command timeout: position hold where it is
                    side.target = q[sl].copy()
                    side.setpoint = side.target.copy()
                if side.mode == "torque":
                    side.setpoint = q[sl].copy()  # a later position command starts from here
                    demand = side.torques.copy()
                    if t - side.suppress_t > GRAVITY_SUPPRESS_WINDOW_S:
                        demand += self.gravity_known * gravity[sl]
                else:
                    side.setpoint = side.setpoint + np.clip(side.target - side.setpoint, -self.max_step, self.max_step)
                    demand = (
                        self.kp_hold * (side.setpoint - q[sl])
                        - self.kd_hold * qd[sl]
                        + self.gravity_known * gravity[sl]
                    )
                side.applied = side.applied + self.lag * (np.clip(demand, -self.limits, self.limits) - side.applied)
                tau[sl] = side.applied
        return tau

    def stats(self) -> dict[str, object]:
        with self.lock:
            return {
                name: {
                    "mode": side.mode,
                    "commands": side.commands,
                    "timeout_s": side.timeout_s,
                    "max_commanded_torque_nm": [round(float(v), 3) for v in side.max_commanded],
                    "commands_over_limit": side.over_limit,
                }
                for name, side in self.sides.items()
            }

    def clear_stats(self) -> None:
        with self.lock:
            for side in self.sides.values():
                side.max_commanded = np.zeros(7)
                side.over_limit = 0
                side.commands = 0


class SitlBase:
    """The mecanum base's command watchdog."""

    def __init__(self, watchdog_s: float = 0.5) -> None:
        self.watchdog_s = watchdog_s
        self.lock = threading.Lock()
        self.twist = BaseTwist()
        self.last_t = -1e9
        self.commands = 0

    def command(self, twist: BaseTwist, t: float) -> None:
        with self.lock:
            self.twist = twist
            self.last_t = t
            self.commands += 1

    def reset(self) -> None:
        with self.lock:
            self.twist = BaseTwist()
            self.last_t = -1e9

    def current(self, t: float) -> BaseTwist:
        with self.lock:
            return self.twist if t - self.last_t <= self.watchdog_s else BaseTwist()
