"""The simulated human leader: holds the board's -X end by two handles and wants a task done.

Model (the "brain" runs at 100 Hz, the hands' impedance at the physics rate):

* **Plan.** The leader's intended board pose follows the minimum-jerk trajectory (Eq.
  calc_min_jerk) from the task's start to its goal. The plan's duration sets the MJ peak speed
  (``T = 1.875 D / v_peak``) to the person's preferred steady speed for long moves, less for
  short ones; its phase advances more slowly while the board lags behind the plan (people wait
  for a partner who is not keeping up).
* **Hands.** Each hand is a Cartesian impedance towards where it would be if the board were on the
  plan, plus a quarter of the board's weight and band-limited force noise.
* **Cues** (section "Lateral and Rotation Movement Characteristics", Figs. ztorqs/xtorqs). At the
  start the leader rolls the board (a differential vertical force between the hands gives an
  x-torque whose sign follows Algorithm 1: + for a left translation or a right (ccw) rotation, -
  otherwise). For a translation it also pushes sideways at once, so the z-torque grows quickly;
  for a rotation it holds still for about a second first, so the z-torque hovers near zero.
* **Reaction.** It sees the board with a reaction delay. When the board goes the wrong way (yaw
  during a translation, sideways drift during a rotation) it corrects: it flexes one arm (a
  doubled roll cue, mostly from the dominant hand) and pushes harder (stiffer hands).
* **Sighted partner.** With a sighted follower the leader skips the rotation hold and moves
  more boldly (a 25 % faster plan).
* **Done.** Once the plan is over and it has seen the board settled at the goal for a moment, it
  says "done".
"""

from __future__ import annotations

import math

import numpy as np

from control.config import GRAVITY_MPS2, BoardConfig
from control.humans.body import BoardHistory, BoardState, OUNoise, TwoHandedBody, rot_z, skew, smooth_window, wrap_angle
from control.humans.minjerk import MJ_PEAK_RATE, min_jerk, min_jerk_rate
from control.humans.params import ParticipantParams
from control.tasks import Task
from control.types import FloatArray

# A move reaches the person's steady speed only when it is long enough (Fig. cvel: a 2+ m lateral
# move reached 0.35 m/s); shorter moves peak lower, as sqrt(D / D_steady).
STEADY_DISTANCE_M = 2.4
STEADY_ANGLE_RAD = 1.9
# With a partner who sees the task there is nothing to signal first and no confusion to wait
# out: no rotation hold, and a bolder plan (the paper treats sighted dyads as the upper bound).
SIGHTED_SPEEDUP = 1.25
ROLL_CUE_NM = 2.6
LATERAL_CUE_N = 6.0
CUE_RAMP_S = 0.3
CUE_HOLD_S = 1.75
ROTATION_HOLD_S = 1.0
CORRECTION_GAIN = 1.4
GOAL_POSITION_TOL_M = 0.05
GOAL_ANGLE_TOL_RAD = 0.06
SETTLE_SPEED_MPS = 0.05
SETTLE_RATE_RADPS = 0.08
SETTLE_TIME_S = 0.4
ROLL_SIGN = {"left_translation": 1.0, "right_rotation": 1.0, "left_rotation": -1.0, "right_translation": -1.0}


class HumanLeader(TwoHandedBody):
    """A leader who knows the task; see the module docstring for the model."""

    role = "leader"

    def __init__(
        self,
        task: Task,
        params: ParticipantParams,
        board: BoardConfig,
        height_m: float,
        rng: np.random.Generator,
        dt: float,
        *,
        partner_sighted: bool = False,
    ) -> None:
        super().__init__(params, board.handle_points_b(-1), dt)
        self.partner_sighted = partner_sighted
        self.task = task
        self.handle_y = board.handle_y_m
        self.height = height_m
        self.weight_share = board.mass_kg * GRAVITY_MPS2 / 4.0
        self.noise = OUNoise(rng, params.force_noise_n, 0.12, self.think_dt, (2, 3))
        self.start = np.array(task.start)
        self.delta = np.array(task.delta)
        if task.kind == "rotation":
            self.extent = abs(float(self.delta[2]))
            peak = params.preferred_angular_speed_radps * min(1.0, math.sqrt(self.extent / STEADY_ANGLE_RAD))
        else:
            self.extent = float(np.hypot(self.delta[0], self.delta[1]))
            peak = params.preferred_speed_mps * min(1.0, math.sqrt(self.extent / STEADY_DISTANCE_M))
        if partner_sighted:
            peak *= SIGHTED_SPEEDUP
        self.duration = MJ_PEAK_RATE * self.extent / peak
        self.t_cue = params.start_delay_s
        hold = ROTATION_HOLD_S if task.kind == "rotation" and not partner_sighted else 0.0
        self.t_plan = self.t_cue + hold
        self.roll_sign = ROLL_SIGN.get(task.algorithm1_label, 0.0)
        self.lateral_push = LATERAL_CUE_N * task.sign if task.kind == "translation" else 0.0
        # The dominant hand does most of the flexing: row 0 is the left hand (+Y), row 1 the right.
        self.flex_share = np.array([0.35, 0.65]) if params.handedness == "right" else np.array([0.65, 0.35])
        self.s = 0.0
        self.correcting = False
        self.corrections = 0
        self.settled_since: float | None = None
        self.done = False
        self.done_t: float | None = None
        self.cue_level = 0.0
        self.targets = self.points_b + np.array([task.start[0], task.start[1], height_m])
        self.feedforward[:, 2] = self.weight_share

    # -- plan -------------------------------------------------------------------------------
    def reference(self) -> tuple[FloatArray, FloatArray]:
        """Planned board pose (x, y, theta) and its rate at the current phase."""
        pose = self.start + self.delta * min_jerk(self.s)
        rate = self.delta * (min_jerk_rate(self.s) / self.duration)
        return pose, rate

    def progress(self, x: float, y: float, yaw: float) -> float:
        """How far along the task the board is, 0 at the start and 1 at the goal."""
        if self.task.kind == "rotation":
            return wrap_angle(yaw - self.start[2]) / float(self.delta[2])
        d = np.array([x, y]) - self.start[:2]
        return float(d @ self.delta[:2]) / (self.extent * self.extent)

    def off_axis(self, x: float, y: float, yaw: float) -> float:
        """Wrong-way motion relative to its tolerance: yaw in a translation, drift in a rotation."""
        if self.task.kind == "rotation":
            return float(math.hypot(x - self.start[0], y - self.start[1])) / 0.08
        return abs(wrap_angle(yaw - self.start[2])) / 0.07

    # -- brain --------------------------------------------------------------------------------
    def think(self, t: float, board: BoardState, history: BoardHistory) -> None:
        p = self.params
        _, x, y, yaw, vx, vy, wz = history.delayed(p.reaction_delay_s)
        if t >= self.t_plan and self.s < 1.0:
            lag = max(0.0, self.s - self.progress(x, y, yaw))
            speed = min(1.0, max(0.1, 1.0 - max(0.0, lag - 0.08) / 0.25))
            self.s = min(1.0, self.s + speed * self.think_dt / self.duration)
        off = self.off_axis(x, y, yaw) if t >= self.t_cue else 0.0
        if not self.correcting and off > 1.0 and not self.done:
            self.correcting = True
            self.corrections += 1
        elif self.correcting and off < 0.45:
            self.correcting = False
        self.stiffness_scale = CORRECTION_GAIN if self.correcting else 1.0

        pose, rate = self.reference()
        rot = rot_z(float(pose[2]))
        offsets = self.points_b @ rot.T
        self.targets = np.array([pose[0], pose[1], self.height]) + offsets
        self.target_velocity = np.array([rate[0], rate[1], 0.0]) + offsets @ skew(np.array([0.0, 0.0, rate[2]])).T

        ff = self.feedforward
        ff[:] = self.noise.step()
        ff[:, 2] += self.weight_share
        window = smooth_window(t, self.t_cue, self.t_cue + CUE_HOLD_S, CUE_RAMP_S)
        level = max(window, 1.0 if self.correcting else 0.0)
        self.cue_level = level if not self.done else 0.0
        if self.cue_level > 0.0:
            amplitude = ROLL_CUE_NM * p.cue_strength * level * (2.0 if self.correcting else 1.0) * self.roll_sign
            # tau_x = h (F_left,z - F_right,z): each hand takes its share of the differential.
            dfz = amplitude / self.handle_y
            ff[0, 2] += dfz * self.flex_share[0]
            ff[1, 2] -= dfz * self.flex_share[1]
            push = self.lateral_push * p.cue_strength * window / 2.0
            ff[:, 0] += -math.sin(pose[2]) * push
            ff[:, 1] += math.cos(pose[2]) * push
        self._update_done(t, x, y, yaw, vx, vy, wz)

    def _update_done(self, t: float, x: float, y: float, yaw: float, vx: float, vy: float, wz: float) -> None:
        if self.done or self.s < 1.0:
            return
        goal = self.task.goal
        settled = (
            math.hypot(x - goal[0], y - goal[1]) < GOAL_POSITION_TOL_M
            and abs(wrap_angle(yaw - goal[2])) < GOAL_ANGLE_TOL_RAD
            and math.hypot(vx, vy) < SETTLE_SPEED_MPS
            and abs(wz) < SETTLE_RATE_RADPS
        )
        if not settled:
            self.settled_since = None
        elif self.settled_since is None:
            self.settled_since = t
        elif t - self.settled_since >= SETTLE_TIME_S:
            self.done = True
            self.done_t = t

    def intent(self) -> dict[str, float | str | bool]:
        """The leader's internal state, recorded alongside the trial in the sim."""
        return {
            "task": self.task.algorithm1_label,
            "phase": self.s,
            "cue_level": self.cue_level,
            "correcting": self.correcting,
            "done": self.done,
        }
