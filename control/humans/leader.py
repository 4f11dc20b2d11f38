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
  during a translation, sideways drift during a rotation) it corrects: it keeps the roll cue up,
  pushes harder (stiffer hands) and flexes one arm, mostly the dominant one: a z-torque against
  the wrong yaw of a translation, or driving the turn of a rotation.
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
from control.validate import choice

# A move reaches the person's steady speed only when it is long enough (Fig. cvel: a 2+ m lateral
# move reached 0.35 m/s); shorter moves peak lower, as sqrt(D / D_steady).
STEADY_DISTANCE_M = 2.7
STEADY_ANGLE_RAD = 2.3
# With a partner who sees the task there is nothing to signal first and no confusion to wait
# out: no rotation hold, and a bolder plan (the paper treats sighted dyads as the upper bound).
SIGHTED_SPEEDUP = 1.25
ROLL_CUE_NM = 2.6
LATERAL_CUE_N = 6.0
CUE_RAMP_S = 0.3
CUE_HOLD_S = 1.75
ROTATION_HOLD_S = 1.0
CORRECTION_GAIN = 1.4
FLEX_NM = 4.0
GOAL_POSITION_TOL_M = 0.05
GOAL_ANGLE_TOL_RAD = 0.06
SETTLE_SPEED_MPS = 0.05
SETTLE_RATE_RADPS = 0.08
SETTLE_TIME_S = 0.4
STRATEGIES = ("natural", "trigger", "firm")
# A leader trained on NNPC (competency training) learns that the robot copies the board's motion
# and holds the board firmly: the paper's participants rated NNPC lowest on "my partner did not
# push or pull too hard" (2.81 against EVIC's 3.44). Firm hands: 8x the relaxed stiffness,
# 1.6-2.7 kN/m, a co-contracted arm (relaxed arms are 0.2-0.34 kN/m here).
FIRM_GAIN = 8.0
TRIGGER_PUSH_N = 10.0
TRIGGER_ROLL_DELAY_S = 0.2
TRIGGER_COMPLIANCE = 0.5
TRIGGER_STOP_MARGIN = 0.07
TRIGGER_PULSE_S = 0.35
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
        strategy: str = "natural",
    ) -> None:
        super().__init__(params, board.handle_points_b(-1), dt)
        self.partner_sighted = partner_sighted
        self.strategy = choice("strategy", strategy, STRATEGIES)
        self.trigger_pulse_until = -1.0
        self.pulse_label = task.algorithm1_label
        self.settled_wrong_since: float | None = None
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
        hold = ROTATION_HOLD_S if task.kind == "rotation" and not partner_sighted and strategy in ("natural", "firm") else 0.0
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
        if self.strategy == "trigger":
            self._think_trigger(t, board, history)
            return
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
        self.stiffness_scale = (CORRECTION_GAIN if self.correcting else 1.0) * (FIRM_GAIN if self.strategy == "firm" else 1.0)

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
            amplitude = ROLL_CUE_NM * p.cue_strength * level * self.roll_sign
            # tau_x = h (F_left,z - F_right,z): each hand takes its share of the differential.
            dfz = amplitude / self.handle_y
            ff[0, 2] += dfz * self.flex_share[0]
            ff[1, 2] -= dfz * self.flex_share[1]
            push = self.lateral_push * p.cue_strength * window / 2.0
            ff[:, 0] += -math.sin(pose[2]) * push
            ff[:, 1] += math.cos(pose[2]) * push
            self._yield_in_roll(board)
        if self.correcting and not self.done:
            # "The leader would flex their arm on one side of the table": a z-torque from the
            # anterior forces of the hands, against the wrong yaw of a translation, or driving the
            # turn of a rotation. tau_z = h (F_right,x - F_left,x) in the board frame.
            sign = float(np.sign(self.delta[2])) if self.task.kind == "rotation" else -float(np.sign(wrap_angle(yaw - self.start[2])))
            dfx = sign * FLEX_NM * p.cue_strength / self.handle_y
            fx_left, fx_right = -dfx * self.flex_share[0], dfx * self.flex_share[1]
            c, s_ = math.cos(board.yaw), math.sin(board.yaw)
            ff[0, 0] += c * fx_left
            ff[0, 1] += s_ * fx_left
            ff[1, 0] += c * fx_right
            ff[1, 1] += s_ * fx_right
        self._update_done(t, x, y, yaw, vx, vy, wz)

    def _yield_in_roll(self, board: BoardState) -> None:
        """While flexing for a roll cue the hands follow the board's roll instead of resisting it,
        so the cue torque reaches the partner whole (the hands keep the mean height)."""
        z = board.points_world(self.points_b)[:, 2]
        self.targets[:, 2] = self.targets[:, 2].mean() + (z - z.mean())

    def _think_trigger(self, t: float, board: BoardState, history: BoardHistory) -> None:
        """A leader trained on a trigger-based controller (EVIC's competency training).

        It asks for motion with the cue the controller reads (a sideways push, then a roll, for a
        translation; a roll alone for a rotation) and holds the cue while the board is short of
        the goal. Meanwhile it walks with the board in the task's DOF (resisting there would itself
        read as a cue) and holds it on the task's line in the others, with softer hands. It stops
        cueing just before the goal (the base needs room to slow down), then holds the goal, and
        if the board settles off it, gives a brief corrective cue the right way.
        """
        p = self.params
        _, x, y, yaw, vx, vy, wz = history.delayed(p.reaction_delay_s)
        progress = self.progress(x, y, yaw)
        moving = math.hypot(vx, vy) > SETTLE_SPEED_MPS or abs(wz) > SETTLE_RATE_RADPS
        level, label, since = 0.0, self.task.algorithm1_label, t - self.t_cue
        cueing = t >= self.t_cue and not self.done and progress < 1.0 - TRIGGER_STOP_MARGIN and self.trigger_pulse_until < 0.0
        self.stiffness_scale = TRIGGER_COMPLIANCE
        if cueing:
            # Walk with the board along the task (the hands yield in that DOF) and hold it on
            # the task's line in the others.
            pose = self.start.copy()
            if self.task.kind == "rotation":
                pose[2] = board.yaw
            else:
                along = self.delta[:2] / self.extent
                pose[:2] += along * float(along @ (board.position[:2] - self.start[:2]))
            self.s = min(max(self.s, progress), 1.0)
        else:
            if t >= self.t_cue:
                self.s = 1.0
            pose = np.array(self.task.goal) if self.s >= 1.0 else self.start.copy()
        rot = rot_z(float(pose[2]))
        self.targets = np.array([pose[0], pose[1], self.height]) + self.points_b @ rot.T
        # Damp only the hands' motion relative to the board while walking with it.
        self.target_velocity = board.point_velocities(board.points_world(self.points_b)) if cueing else np.zeros((2, 3))

        if t >= self.t_cue and not self.done:
            if cueing:
                level = smooth_window(t, self.t_cue, math.inf, CUE_RAMP_S)
            elif self.s >= 1.0:
                self._maybe_pulse(t, np.array([x, y, yaw]), moving)
                if t < self.trigger_pulse_until:
                    level, label = 1.0, self.pulse_label
                    since = t - (self.trigger_pulse_until - TRIGGER_PULSE_S)
        self.cue_level = level
        ff = self.feedforward
        ff[:] = self.noise.step()
        ff[:, 2] += self.weight_share
        if level > 0.0:
            push = {"left_translation": 1.0, "right_translation": -1.0}.get(label, 0.0) * TRIGGER_PUSH_N * p.cue_strength * level
            # A trained user pushes first and rolls a moment later, so tau_z leads tau_x.
            roll_level = level * (smooth_window(since, TRIGGER_ROLL_DELAY_S, math.inf, CUE_RAMP_S) if push else 1.0)
            dfz = ROLL_SIGN.get(label, 0.0) * ROLL_CUE_NM * p.cue_strength * roll_level / self.handle_y
            ff[0, 2] += dfz * self.flex_share[0]
            ff[1, 2] -= dfz * self.flex_share[1]
            if push:
                heading = float(board.yaw)
                ff[:, 0] += -math.sin(heading) * push / 2.0
                ff[:, 1] += math.cos(heading) * push / 2.0
            self._yield_in_roll(board)
        self._update_done(t, x, y, yaw, vx, vy, wz)

    def _maybe_pulse(self, t: float, seen: FloatArray, moving: bool) -> None:
        """After stopping, correct a settled miss with a short cue towards the goal."""
        if moving or t < self.trigger_pulse_until + 0.8:
            self.settled_wrong_since = None
            return
        goal = self.task.goal
        heading = float(goal[2])
        lateral = -math.sin(heading) * (goal[0] - seen[0]) + math.cos(heading) * (goal[1] - seen[1])
        turn = wrap_angle(goal[2] - seen[2])
        lateral_miss = abs(lateral) / GOAL_POSITION_TOL_M
        turn_miss = abs(turn) / GOAL_ANGLE_TOL_RAD
        if max(lateral_miss, turn_miss) < 0.8:
            self.settled_wrong_since = None
            return
        if self.settled_wrong_since is None:
            self.settled_wrong_since = t
        elif t - self.settled_wrong_since > 0.5:
            if lateral_miss >= turn_miss:
                self.pulse_label = "left_translation" if lateral > 0 else "right_translation"
            else:
                self.pulse_label = "right_rotation" if turn > 0 else "left_rotation"
            self.trigger_pulse_until = t + TRIGGER_PULSE_S
            self.corrections += 1
            self.settled_wrong_since = None

    def _update_done(self, t: float, x: float, y: float, yaw: float, vx: float, vy: float, wz: float) -> None:
        if self.done or self.s < 1.0:
            return
        goal = self.task.goal
        settled = (
            math.hypot(x - goal[0], y - goal[1]) < GOAL_POSITION_TOL_M and abs(wrap_angle(yaw - goal[2])) < GOAL_ANGLE_TOL_RAD and math.hypot(vx, vy) < SETTLE_SPEED_MPS and abs(wz) < SETTLE_RATE_RADPS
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
