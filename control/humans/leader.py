"""The simulated human leader: holds the board's -X end by two handles and wants a task done.

One model for every partner: the leader knows the task, never the partner, and what it learned
in practice comes in through three learned parameters (``cue_gain``, ``pace``, ``firmness``;
:mod:`control.humans.adaptation`). The "brain" runs at 100 Hz, the hands' impedance at the
physics rate.

* **Plan** (section minjerk, Fig. cvel). The intended board pose follows the minimum-jerk
  trajectory (Eq. calc_min_jerk) from the start to the goal for a move shorter than the
  person's steady distance, with the peak speed ``v_pref sqrt(D / D_steady)``; a longer move
  accelerates to the preferred steady speed, cruises there and slows down (the plateau of Fig.
  cvel: a 2+ m move at ~0.35 m/s). The plan's phase advances more slowly, and stops, while the
  board lags behind it: people wait for a partner who is not keeping up (how long they tolerate
  a lag: ``hesitancy``, an assumption). In a translation the lag it watches is that of the
  partner's end (a leader who sees its own end move while the far end stays waits; judged by
  the board's centre it would drag its own end twice as far before it noticed).
* **Hands.** Each hand is a Cartesian impedance towards where it would be if the board were on
  the plan, scaled by ``firmness``, with its sideways pull limited to ``max_hand_force_n``;
  plus a quarter of the board's weight, an anterior pull towards the person (``tension_n``
  per hand, each hand fluctuating slowly: the anterior interaction force of section int_force,
  sized by F_i/F_e ~ 20; it lets the pull go when the board comes towards it, as with a partner
  who yields; each hand's share fluctuates slowly and never beyond twice the person's pull,
  ``PULL_MAX``, an assumption) and the band-limited hand noise of :class:`~control.humans.body.HandNoise`.
* **Cues** (section lmsc, Figs. ztorqs/xtorqs). At the start the leader rolls the board (a
  differential vertical force between the hands, an x-torque whose sign the paper's data give:
  + for a left translation or a right (ccw) rotation, - otherwise). For a translation it also
  pushes sideways at once, so the z-torque grows quickly; for a rotation it holds still for about
  a second first, so the z-torque hovers near zero (without a sighted partner).
* **Who drives** (judged from what it feels, never from who the partner is). A board that goes
  ahead of the plan towards the goal while the hands hold it back is a partner who drives: the
  leader goes along (the plan re-anchors to the board's progress and the hands take up its motion,
  Hoff and Arbib's re-planning from the current state; a partner's motion that begins while it
  still waits to begin ends the wait), and once a partner has carried the board the hands move at
  the plan's actual pace, not its nominal one. A partner who lags is dragged (the plan keeps the
  pace at which the board moves on, and waits only for one who holds it). The person sees the board ``reaction_delay_s``
  late and extrapolates it by that much (a forward model of its own delay).
* **Cues as the partner's operating instructions say** (:mod:`control.humans.instructions`; as
  with a person when there are none; the same reading also says whether it waits for a partner
  who lags or keeps its pace, ``lag``): each cue pulsed (the start cue and again while the partner
  lags, as below), held (while the motion is unfinished, and let go once the board would arrive
  within the reaction time and STOP_MARGIN_S, in time to stop) or not given. Cues rise and fall
  as a hand's effort does (a roll is let go over ROLL_RELEASE_S; a change of sign goes through
  zero), and the hands follow the board's roll only as far as the roll cue goes and up to
  ROLL_GIVE_RAD (a tilt with impedance, limited against a compliant partner).
* **Signalling again** (the one rule, for every partner): while it sees the board lag its plan,
  the leader cues again, as at the start. When the board goes the wrong way (yaw in a
  translation, in a rotation a board that moves away from where it aims or a partner's end that
  goes the leader's way) it holds harder and flexes one arm, mostly the dominant one (section
  lmsc: "the leader would flex their arm on one side of the table").
* **Starting over.** A board that has not moved on for a while although the leader signals
  and pulls: it lets go of the cue for a moment and starts over from where the board is.
* **The competency task** (lining the board up with the tape from a shifted and turned start):
  first the turn to the lines' heading, then the move sideways onto them, each with its start cue.
* **Aim and fine adjustment** (the paper's 90 % analysis). The first move aims off the goal by a
  share of the move drawn per trial (``aim_error_translation`` / ``aim_error_rotation``: an
  endpoint error in proportion to the move, as aimed human movements have; an assumption whose
  size is fitted). Once the plan is over, a board that has come to rest off the goal gets a short
  new plan from where it is to the goal, with its cue (the corrective submovement).
* **Done.** Once it has seen the board at rest at the goal for a moment, it says "done", whatever
  its plan still says (a plan stalled on a lagging partner's end does not outlast a board that
  rests at the goal); each fine adjustment it needed widens what it accepts as "at the goal"
  (:func:`tolerance_scale`), and after the last one (``MAX_ADJUSTMENTS``) it settles for the
  board where it comes to rest if that is nearly there (:func:`settles_for`: the task's own
  coordinate within a tenth of the move, the rest of the pose within twice the widest
  tolerance); further off it does not call the task done, and the trial runs out of time. "At
  rest" is judged along the task (lateral motion, the turn), as the completion time judges it,
  not by the give and take of the two pulls.
* **Stuck** is judged by how far the board moved (at least 1 cm or 0.015 rad, or 3 % of the plan),
  so that a short adjustment is not kept alive by the jitter of a still board.
"""

from __future__ import annotations

import math

import numpy as np

from control.config import GRAVITY_MPS2, BoardConfig
from control.humans.body import (
    TENSION_TAU_S,
    BoardHistory,
    BoardState,
    HandNoise,
    SmoothNoise,
    TwoHandedBody,
    smooth_window,
    wrap_angle,
)
from control.humans.instructions import UNINSTRUCTED, Reading
from control.humans.minjerk import PlanProfile
from control.humans.params import ParticipantParams
from control.tasks import Task
from control.types import FloatArray

# A move reaches the person's steady speed only when it is long enough (Fig. cvel: a 2+ m lateral
# move reached 0.35 m/s); shorter moves peak lower, as sqrt(D / D_steady).
STEADY_DISTANCE_M = 2.0
STEADY_ANGLE_RAD = 2.3
# With a partner who sees the task there is nothing to signal first and no confusion to wait
# out: no rotation hold, and a bolder plan (the paper treats sighted dyads as the upper bound).
SIGHTED_SPEEDUP = 1.25
CUE_RAMP_S = 0.3
ROLL_DELAY_S = 0.2
CUE_HOLD_S = 1.75
ROTATION_HOLD_S = 1.0
CORRECTION_GAIN = 1.4
FLEX_NM = 4.0
# Lag of the board behind the plan (a fraction of the task) that the leader tolerates before it
# slows down (x hesitancy), and at which it signals again.
LAG_SLOW = 0.06
LAG_STOP = 0.22
LAG_CUE = 0.12
AHEAD_OK = 0.02
# In the start cue the arms push with give: the share of their impedance along the push they
# give up (a signal, not a pull), fading with the push.
PUSH_COMPLIANCE = 0.8
# The share of the task the board must have moved for the leader to take its push as answered.
ANSWERED_FRACTION = 0.05
GOAL_POSITION_TOL_M = 0.05
GOAL_ANGLE_TOL_RAD = 0.06
SETTLE_SPEED_MPS = 0.03
SETTLE_RATE_RADPS = 0.04
SETTLE_TIME_S = 0.4
ADJUST_AFTER_S = 0.6
MAX_ADJUSTMENTS = 4
ADJUST_MIN_S = 1.2
STUCK_S = 2.0
# The least motion that counts as "moving on" (a fraction of a short plan is within the board's
# jitter: a fine adjustment of 5 cm would never look stuck).
STUCK_MOVE_M = 0.01
STUCK_MOVE_RAD = 0.015
RELAX_S = 0.6
# A new plan's start is reached from the last plan's aim over this long (no step in the hands).
BLEND_S = 0.5
MAX_RESTARTS = 3
# Going along (who drives, judged from what the leader feels): a board ahead of the plan and moving
# on towards the goal is a partner who drives; the plan re-anchors to where the board is (the phase
# follows the board's progress over GO_ALONG_S, the hands' motion takes up the board's), i.e. the
# movement is re-planned from the current state, as in Hoff and Arbib's (1993) model of reaching,
# whose minimum-jerk plan is recomputed from where the hand is. The person sees the board
# ``reaction_delay_s`` late and extrapolates it by that much (a forward model of its own delay,
# Miall and Wolpert 1996). Both are assumptions, the same for every partner.
GO_ALONG_S = 0.15
DRIVE_FELT_N = 1.0
DRIVE_KEEP_N = 3.0
# A cue held until the motion is nearly done is let go when the board would arrive within the
# person's reaction time plus STOP_MARGIN_S (in time to stop); a roll cue is let go over
# ROLL_RELEASE_S, and the hands follow the board's roll only up to ROLL_GIVE_RAD (a tilt with
# impedance: against a compliant partner the cue limits itself). Assumptions.
STOP_MARGIN_S = 0.5
ROLL_RELEASE_S = 0.6
ROLL_GIVE_RAD = 0.05
# While it pushes to signal a translation, the board may turn in the hands by up to YAW_GIVE_RAD
# (x the push's level) about their midpoint: the two hands' anterior springs then do not build a
# couple that cancels the push's z-torque at the board's centre (a partner who holds its end
# turns the board a little). Without it the couple took 1.1-2.3 N m off the translations' mean
# tau_z in the decision window (21 dyads). An assumption; its size was chosen with the population
# (control/humans/population.toml, 2026-12-24).
YAW_GIVE_RAD = 0.04
# A rotation goes the wrong way when the board moves away from the goal: its distance to the goal,
# heading error plus centre error over the board's half length (a metre at the end is a radian),
# grown WRONG_TOL beyond the least it has been (against the goal, not one path's shape).
WRONG_TOL = 0.12
ROLL_SIGN = {"left_translation": 1.0, "right_rotation": 1.0, "left_rotation": -1.0, "right_translation": -1.0}


# After its last fine adjustment a person settles for a board that is nearly there: the task's own
# coordinate (the heading of a turn; otherwise the position along the move) within
# NEARLY_THERE_SHARE of the move (the paper's 90 % analysis, its measure of a task nearly done),
# the rest of the pose within SETTLE_SLACK times the widest tolerance. Before 2026-12-24 it took the
# board wherever it rested: in the 16-participant study 9 of NNPC's 52 completed rotations ended
# 0.5-1.6 rad short of the goal, "done" in name only. An assumption, the same for every partner.
NEARLY_THERE_SHARE = 0.1
SETTLE_SLACK = 2.0


def _settle_slack() -> tuple[float, float]:
    widest = SETTLE_SLACK * tolerance_scale(MAX_ADJUSTMENTS)
    return widest * GOAL_POSITION_TOL_M, widest * GOAL_ANGLE_TOL_RAD


def settle_bounds(task: Task) -> tuple[float, float]:
    """The largest final position error (m, the centre's) and heading error (rad) of a board the
    leader settles for after its last fine adjustment (:func:`settles_for`)."""
    slack_m, slack_rad = _settle_slack()
    dx, dy, dyaw = (float(v) for v in task.delta)
    if task.kind == "rotation":
        return slack_m, NEARLY_THERE_SHARE * abs(dyaw)
    return math.hypot(NEARLY_THERE_SHARE * math.hypot(dx, dy), slack_m), slack_rad


def settles_for(task: Task, x: float, y: float, yaw: float) -> bool:
    """Whether a leader past its last fine adjustment takes the board at rest at (x, y, yaw) as
    done: nearly there (NEARLY_THERE_SHARE, SETTLE_SLACK)."""
    slack_m, slack_rad = _settle_slack()
    gx, gy, gyaw = task.goal
    dx, dy, dyaw = (float(v) for v in task.delta)
    heading = abs(wrap_angle(yaw - gyaw))
    if task.kind == "rotation":
        return heading <= NEARLY_THERE_SHARE * abs(dyaw) and math.hypot(x - gx, y - gy) <= slack_m
    move = math.hypot(dx, dy)
    ux, uy = (dx / move, dy / move) if move > 1e-9 else (1.0, 0.0)
    along, across = (x - gx) * ux + (y - gy) * uy, -(x - gx) * uy + (y - gy) * ux
    return abs(along) <= NEARLY_THERE_SHARE * move and abs(across) <= slack_m and heading <= slack_rad


def tolerance_scale(adjustments: int) -> float:
    """How close to the goal is close enough: each fine adjustment that was needed widens it by
    half (up to 3x). People settle for "good enough" when the last bit keeps failing, with any
    partner; the rule and its size are an assumption (the paper's participants simply said when
    they were done)."""
    return min(3.0, 1.0 + 0.5 * adjustments)


class HumanLeader(TwoHandedBody):
    """A leader who knows the task, not its partner; see the module docstring for the model."""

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
        instructions: Reading = UNINSTRUCTED,
    ) -> None:
        super().__init__(params, board.handle_points_b(-1), dt)
        self.partner_sighted = partner_sighted
        self.task = task
        # How it gives its cues: the partner's operating instructions as the person read them
        # (control/humans/instructions.py), as with a human partner when it has none; for each
        # plan, those of moving or of turning (:meth:`_new_plan`).
        self.reading = instructions
        self.cues = instructions.for_task(task.kind)
        self.handle_y = board.handle_y_m
        self.half_length = board.length_m / 2.0
        self.height = height_m
        self.weight_share = board.mass_kg * GRAVITY_MPS2 / 4.0
        self.noise = HandNoise(rng, params.tremor_n, params.drift_n, self.think_dt, (2, 3))
        self.tension = SmoothNoise(rng, params.tension_variability, TENSION_TAU_S, self.think_dt, (2,))
        self.goal = np.array(task.goal)
        self.t_cue = self.first_cue_t = params.start_delay_s
        self.now = 0.0
        self.blend, self.blend_v, self.blend_t = np.zeros(3), np.zeros(3), -math.inf
        # A competency task (lining the board up with the tape from a turned and shifted start) is
        # done one motion at a time: first the turn to the lines' heading, then the move sideways
        # onto them (an assumption: one motion at a time is what either controller reads best, and
        # the paper does not say how its participants did it).
        turns_first = task.kind in ("rotation", "competency")
        self.stage_goal: FloatArray | None = (
            np.array([task.start[0], task.start[1], task.goal[2]]) if task.kind == "competency" else None
        )
        hold = ROTATION_HOLD_S if turns_first and not partner_sighted else 0.0
        # The first move's aim: its end point off the goal by a share of the move (the
        # corrective move that follows is the fine adjustment, :meth:`_maybe_adjust`).
        sd = params.aim_error_rotation if turns_first else params.aim_error_translation
        self.aim = float(np.clip(1.0 + rng.normal(0.0, sd), 1.0 - 3 * sd, 1.0 + 3 * sd)) if sd > 0 else 1.0
        self._new_plan(np.array(task.start), self.t_cue + hold, first=True, aim=self.aim, target=self.stage_goal)
        # How long its own first plan takes from 5 % to 95 % of the move (against what the partner
        # achieved: the pace it learns, control/humans/adaptation.py).
        self.planned_5_95_s = (
            self.profile.phase_of(0.95) - self.profile.phase_of(ANSWERED_FRACTION)
        ) * self.profile.duration_s
        self.roll_sign = ROLL_SIGN.get(task.algorithm1_label, 0.0)
        # The dominant hand does most of the flexing: row 0 is the left hand (+Y), row 1 the right.
        self.flex_share = np.array([0.35, 0.65]) if params.handedness == "right" else np.array([0.65, 0.35])
        self.correcting = False
        self.corrections = 0
        self.adjustments = 0
        self.restarts = 0
        self.stuck_progress, self.stuck_since = 0.0, self.t_plan
        self.settled_since: float | None = None
        self.settled_off_since: float | None = None
        self.done = False
        self.done_t: float | None = None
        self.cue_level = 0.0
        self.roll_level = 0.0
        self.push_level = 0.0
        self.follow_rate = 0.0
        self.driving = False
        self.anchor_gap = 0.0
        self.gives_along = False
        # The cues as signed efforts (their sign is the direction asked for), so that a sign that
        # changes (a fine adjustment the other way) goes through zero instead of stepping.
        self.roll_effort = 0.0
        self.push_effort = 0.0
        self.flex_effort = 0.0
        self.driven_time_s = 0.0
        self.t95: float | None = None
        self.flex_level = 0.0
        self.cue_since = self.t_cue
        # What the person experiences, for its adaptation (control/humans/adaptation.py).
        self.first_motion_t: float | None = None
        self.lag_time_s = 0.0
        self.ahead_time_s = 0.0
        self.cue_time_s = 0.0
        self.targets = self.points_b + np.array([task.start[0], task.start[1], height_m])
        self.feedforward[:, 2] = self.weight_share

    def _new_plan(
        self,
        start: FloatArray,
        t_plan: float,
        *,
        first: bool = False,
        aim: float = 1.0,
        target: FloatArray | None = None,
    ) -> None:
        """A plan from ``start`` to the goal (or ``target``; ``aim`` times the way there),
        beginning at ``t_plan``; a ``first`` plan is a move of the task's own kind."""
        p = self.params
        self.start = start.copy()
        self.delta = (self.goal if target is None else target) - self.start
        self.delta[2] = wrap_angle(float(self.delta[2]))
        self.delta *= aim
        kind = self.task.kind
        first = first and kind in ("translation", "rotation", "anterior")
        if kind == "rotation" or (not first and abs(self.delta[2]) > 0.5 * math.hypot(self.delta[0], self.delta[1])):
            self.extent = max(abs(float(self.delta[2])), 1e-6)
            steady, speed = STEADY_ANGLE_RAD, p.preferred_angular_speed_radps
        else:
            self.extent = max(float(np.hypot(self.delta[0], self.delta[1])), 1e-6)
            steady, speed = STEADY_DISTANCE_M, p.preferred_speed_mps
        speed *= p.pace * (SIGHTED_SPEEDUP if self.partner_sighted else 1.0)
        self.profile = PlanProfile(self.extent, speed, steady, min_duration_s=0.0 if first else ADJUST_MIN_S)
        self.rotation_plan = kind == "rotation" if first else self.extent == abs(float(self.delta[2]))
        self.cues = self.reading.for_task("rotation" if self.rotation_plan else "translation")
        # The task's own turn is about its pivot (a dyad's: the follower's end); a short plan of
        # a fine adjustment or a new start goes straight from where the board is.
        self.pivot = (
            self.task.pivot_world()
            if (self.rotation_plan and self.task.pivot_x_m != 0.0 and np.allclose(self.start, self.task.start))
            else None
        )
        self.t_plan = t_plan
        self.s = 0.0
        # How fast the phase goes now (1: the plan's own pace; less while it waits for a partner).
        self.plan_speed = 1.0
        self.partner_led = False
        # Where this plan goes (the person's aim: it judges a wrong way against it, not the true
        # goal it does not see it misses until the move is over).
        self.aim_pose, _ = self.pose_at(1.0)
        self.goal_distance_min = math.inf
        # The direction the leader's own end goes in this plan (a partner's end that goes the same
        # way in a turn makes a translation of it).
        h = self.half_length
        end, _ = self.pose_at(1.0)
        chord = (
            (end[0] - h * math.cos(end[2])) - (self.start[0] - h * math.cos(self.start[2])),
            (end[1] - h * math.sin(end[2])) - (self.start[1] - h * math.sin(self.start[2])),
        )
        norm = math.hypot(*chord)
        self.leader_chord = (chord[0] / norm, chord[1] / norm) if norm > 1e-6 else (0.0, 0.0)

    def _ease_from_aim(self, start: FloatArray | None) -> None:
        """Before a plan that replaces the current one during the trial (a new start, a fine
        adjustment; ``None``: one given up, which stays where the hands aim): its start is reached
        from where the hands aim now over BLEND_S, and their motion eases from the old plan's
        into the new one's, not in a step."""
        pose, rate = self.reference()
        velocity, offset = rate + self._blend_rate(), self.blend_offset()
        if start is None:
            self.blend = offset
        else:
            self.blend = pose + offset - start
            self.blend[2] = wrap_angle(float(self.blend[2]))
        self.blend_v = velocity
        self.blend_t = self.now

    def blend_offset(self) -> FloatArray:
        """What is left of the step from the last plan's aim to the new plan's start."""
        u = (self.now - self.blend_t) / BLEND_S
        return self.blend * (0.5 + 0.5 * math.cos(math.pi * u)) if u < 1.0 else np.zeros(3)

    def _blend_rate(self) -> FloatArray:
        u = (self.now - self.blend_t) / BLEND_S
        if not 0.0 <= u < 1.0:
            return np.zeros(3)
        w = 0.5 + 0.5 * math.cos(math.pi * u)
        return self.blend * (-0.5 * math.pi * math.sin(math.pi * u) / BLEND_S) + self.blend_v * w

    # -- plan -------------------------------------------------------------------------------
    def reference(self) -> tuple[FloatArray, FloatArray]:
        """Planned board pose (x, y, theta) and its rate at the current phase (the board's own
        rate while the partner drives and is faster than the plan: :data:`GO_ALONG_S`)."""
        # The hands move at the plan's own pace, also while its phase waits for a lagging partner
        # (they drag it), but at the pace the board goes once the partner has carried it.
        pace = self.plan_speed if self.partner_led else 1.0
        return self.pose_at(
            self.profile.position(self.s),
            max(pace * self.profile.rate(self.s) / self.profile.duration_s, self.follow_rate),
        )

    def pose_at(self, fraction: float, fraction_rate: float = 0.0) -> tuple[FloatArray, FloatArray]:
        """The plan's pose when ``fraction`` of it is done, and its rate for ``fraction_rate``."""
        if self.pivot is None:
            return self.start + self.delta * fraction, self.delta * fraction_rate
        angle = float(self.delta[2]) * fraction
        c, s = math.cos(angle), math.sin(angle)
        r0 = self.start[:2] - self.pivot
        r = np.array([c * r0[0] - s * r0[1], s * r0[0] + c * r0[1]])
        w = float(self.delta[2]) * fraction_rate
        return np.array([self.pivot[0] + r[0], self.pivot[1] + r[1], self.start[2] + angle]), np.array(
            [-w * r[1], w * r[0], w]
        )

    def progress(self, x: float, y: float, yaw: float) -> float:
        """How far along the current plan the board is, 0 at its start and 1 at the goal."""
        if self.rotation_plan:
            return wrap_angle(yaw - self.start[2]) / float(self.delta[2]) if abs(self.delta[2]) > 1e-9 else 1.0
        (sx, sy, _), (dx, dy, _) = self.start.tolist(), self.delta.tolist()
        return ((x - sx) * dx + (y - sy) * dy) / (self.extent * self.extent)

    def partner_progress(self, x: float, y: float, yaw: float) -> float:
        """How far along a translation plan the partner's end of the board is (the leader sees
        it; for a turn, the board's heading is what it watches: :meth:`progress`)."""
        if self.rotation_plan:
            return self.progress(x, y, yaw)
        h = self.half_length
        (sx, sy, syaw), (dx, dy, _) = self.start.tolist(), self.delta.tolist()
        ex, ey = (
            (x + h * math.cos(yaw)) - (sx + h * math.cos(syaw)),
            (y + h * math.sin(yaw)) - (sy + h * math.sin(syaw)),
        )
        return (ex * dx + ey * dy) / (self.extent * self.extent)

    def _felt_along(self, fraction: float) -> float:
        """The force (N) the hands put on the board along the plan's motion at ``fraction`` in
        the last physics step (their impedance, cues and noise; the anterior pull and the weight
        lie across that motion): positive while the person pushes or pulls the board along,
        negative while the board goes ahead pulling its hands."""
        _, unit = self.pose_at(fraction, 1.0)
        ux, uy, uw = unit.tolist()
        felt = 0.0
        yaw = (
            float(self.start[2]) + float(self.delta[2]) * fraction
            if self.pivot is not None or self.rotation_plan
            else float(self.start[2])
        )
        c, s_ = math.cos(yaw), math.sin(yaw)
        for (bx, by, _), force in zip(self._points_b, self.last_forces.tolist(), strict=True):
            ox, oy = c * bx - s_ * by, s_ * bx + c * by
            hx, hy = ux - uw * oy, uy + uw * ox
            norm = math.hypot(hx, hy)
            if norm > 1e-9:
                felt += (force[0] * hx + force[1] * hy) / norm
        return felt

    def progress_rate(self, vx: float, vy: float, wz: float) -> float:
        """How fast the board goes along the current plan (fraction of it per second)."""
        if self.rotation_plan:
            return wz / float(self.delta[2]) if abs(self.delta[2]) > 1e-9 else 0.0
        dx, dy = float(self.delta[0]), float(self.delta[1])
        return (vx * dx + vy * dy) / (self.extent * self.extent)

    def off_axis(self, x: float, y: float, yaw: float) -> float:
        """Wrong-way motion relative to its tolerance, judged against the goal (will the board
        get there), not against one path's shape. A translation: the heading turned off the
        goal's (0.07 rad). A rotation: the board moved away from the goal (its goal distance,
        heading error plus centre error over the half length, WRONG_TOL beyond the least it has
        been: a turn the wrong way; the goal as it aims for it in this plan), or, in the task's
        own turn, the partner's end went 8 cm the way the leader's own end goes (a translation,
        not a turn; a partner's end that stays, a turn about it, is a partner that lags, and the
        board still gets there)."""
        if self.task.kind == "competency" and not self.rotation_plan:
            return abs(wrap_angle(yaw - float(self.aim_pose[2]))) / 0.07
        if self.task.kind != "rotation" and not (self.task.kind == "competency" and self.rotation_plan):
            return abs(wrap_angle(yaw - self.task.start[2])) / 0.07
        goal = self.aim_pose
        distance = (
            abs(wrap_angle(yaw - float(goal[2])))
            + math.hypot(x - float(goal[0]), y - float(goal[1])) / self.half_length
        )
        self.goal_distance_min = min(self.goal_distance_min, distance)
        away = (distance - self.goal_distance_min) / WRONG_TOL
        h = self.half_length
        sx, sy, syaw = self.start.tolist()
        ex, ey = (
            (x + h * math.cos(yaw)) - (sx + h * math.cos(syaw)),
            (y + h * math.sin(yaw)) - (sy + h * math.sin(syaw)),
        )
        along = (ex * self.leader_chord[0] + ey * self.leader_chord[1]) / 0.08
        # (A fine adjustment, a few centimetres, is judged against its goal only.)
        return away if self.adjustments > 0 else max(away, along)

    # -- brain --------------------------------------------------------------------------------
    def think(self, t: float, board: BoardState, history: BoardHistory) -> None:
        self.now = t
        p = self.params
        delay = p.reaction_delay_s
        _, x, y, yaw, vx, vy, wz = history.delayed(delay)
        dt = self.think_dt
        progress = self.progress(x, y, yaw)
        # Where the board is now, by the person's forward model of its own delay.
        rate_now = self.progress_rate(vx, vy, wz)
        xn, yn, yawn = x + vx * delay, y + vy * delay, yaw + wz * delay
        seen = min(self.progress(xn, yn, yawn), self.partner_progress(xn, yn, yawn))
        lag = 0.0
        follow = 0.0
        # A partner who moves the board the intended way (beyond the jitter of a still board)
        # while the person waits to begin: no need to wait.
        least = (STUCK_MOVE_RAD if self.rotation_plan else STUCK_MOVE_M) / self.extent
        if t < self.t_plan and not self.done and t >= self.t_cue and seen > least and rate_now > 0.0:
            self.t_plan = t
        if t >= self.t_plan and self.s < 1.0:
            planned = self.profile.position(self.s)
            # The leader waits for its partner: the lag it sees is that of the partner's end.
            lag = max(0.0, planned - min(progress, self.partner_progress(x, y, yaw)))
            slow, stop = LAG_SLOW * p.hesitancy, LAG_STOP * p.hesitancy
            # (Told that the partner picks the motion up, the person keeps its pace: lag "go_on".)
            waits = self.cues.lag == "wait"
            speed = 1.0 if lag <= slow or not waits else max(0.0, 1.0 - (lag - slow) / max(stop - slow, 1e-6))
            # It waits for a partner who holds the board, not for one who comes along slowly: the
            # plan keeps the pace at which the board moves on (the hands go on dragging it).
            plan_rate = self.profile.rate(self.s) / self.profile.duration_s
            if rate_now > 0.0 and speed < 1.0:
                speed = max(speed, min(1.0, rate_now / max(plan_rate, 1e-6)))
            # Who drives is felt: the hands' force along the plan's motion (its cues included). A
            # person who does not push its end round (its hands give along the turn) takes any turn
            # the intended way for its partner's doing.
            felt = -math.inf if self.gives_along else self._felt_along(planned)
            # (The hands' motion follows the phase's pace over GO_ALONG_S: an effort does not step.)
            self.plan_speed += (speed - self.plan_speed) * min(1.0, dt / GO_ALONG_S)
            # A partner who moves the board on towards the goal, ahead of the plan, drives: the
            # plan re-anchors to where the board is (its phase becomes the board's, not its own
            # pace's: the gap between them closes over GO_ALONG_S, then the phase moves with the
            # board) and the hands take up the board's motion. The partner drives when the board
            # goes ahead of the plan while the hands hold it back (not a board that its own push
            # sent ahead); the leader goes along while the board stays up with the plan and it
            # does not have to pull it.
            if self.driving:
                self.driving = seen < 1.0 and rate_now > 0.0 and seen > planned - AHEAD_OK and felt < DRIVE_KEEP_N
                self.anchor_gap *= math.exp(-dt / GO_ALONG_S)
            else:
                self.driving = seen < 1.0 and rate_now > 0.0 and seen > planned + AHEAD_OK and felt < -DRIVE_FELT_N
                self.anchor_gap = seen - planned
            if self.driving:
                self.partner_led = True
                self.s = max(self.s, self.profile.phase_of(seen - self.anchor_gap, 16))
                follow = rate_now
                self.driven_time_s += dt
            else:
                self.s = min(1.0, self.s + speed * dt / self.profile.duration_s)
            if lag > LAG_CUE:
                self.lag_time_s += dt
            if progress > planned + LAG_CUE:
                self.ahead_time_s += dt
        else:
            self.driving = False
            if self.s >= 1.0 and not self.done and progress > 1.0 + LAG_CUE:
                self.ahead_time_s += dt  # the board goes on past the goal
        # The hands take up the board's motion, and give it up, over GO_ALONG_S (no step).
        self.follow_rate += (follow - self.follow_rate) * min(1.0, dt / GO_ALONG_S)
        if self.first_motion_t is None and t >= self.first_cue_t and abs(progress) > ANSWERED_FRACTION:
            self.first_motion_t = t
        if self.t95 is None and self.adjustments == 0 and self.restarts == 0 and progress > 0.95:
            self.t95 = t
        # A wrong way is judged once the start cue has had its effect: during it the board pivots
        # about a partner who has not moved yet, which the leader expects.
        off = self.off_axis(x, y, yaw) if t >= self.t_cue + CUE_HOLD_S / 2 else 0.0
        if not self.correcting and off > 1.0 and not self.done:
            self.correcting = True
            self.corrections += 1
        elif self.correcting and off < 0.45:
            self.correcting = False
        if self.s >= 1.0 and not self.done and self.stage_goal is not None:
            self._maybe_next_stage(t, x, y, yaw, vx, vy, wz)
        elif self.s >= 1.0 and not self.done:
            self._maybe_adjust(t, x, y, yaw, vx, vy, wz)
        elif not self.done and t >= self.t_plan:
            self._maybe_restart(t, progress, x, y, yaw)

        pose, rate = self.reference()
        if self.now - self.blend_t < BLEND_S:
            pose, rate = pose + self.blend_offset(), rate + self._blend_rate()
        start_window = smooth_window(t, self.t_cue, self.t_cue + CUE_HOLD_S, CUE_RAMP_S)
        # The hands hold the plan's heading, also while they push to signal a translation, but
        # give to the board's turn by up to YAW_GIVE_RAD there (a leader who let the board turn in
        # its hands up to 0.15 rad turned it about the partner's end before it moved: Table
        # avg_std's omega_z,avg of translations 1.4x; one that gave nothing cancelled much of its
        # push's z-torque with the couple of its two hands).
        # (Plain floats from here on: a hand's 3-vectors are too small for numpy's per-call cost.)
        (px, py, pyaw), (vx_plan, vy_plan, wz_plan) = pose.tolist(), rate.tolist()
        cp, sp = math.cos(pyaw), math.sin(pyaw)
        give = self.push_level * max(-YAW_GIVE_RAD, min(YAW_GIVE_RAD, wrap_angle(board.yaw - pyaw)))
        cg, sg = math.cos(pyaw + give), math.sin(pyaw + give)
        end_x = self._points_b[0][0]
        mx, my = px + cp * end_x, py + sp * end_x
        targets, velocity = [], []
        for bx, by, bz in self._points_b:
            ox, oy = cp * bx - sp * by, sp * bx + cp * by
            gx, gy = cg * (bx - end_x) - sg * by, sg * (bx - end_x) + cg * by
            targets.append([mx + gx, my + gy, self.height + bz])
            velocity.append([vx_plan - wz_plan * oy, vy_plan + wz_plan * ox, 0.0])
        self.targets = np.array(targets)
        self.target_velocity = np.array(velocity)

        noise = self.noise.values()
        ff = [noise[:3], noise[3:]]
        share = self.weight_share
        ff[0][2] += share
        ff[1][2] += share
        self.compliance = 0.0
        # The anterior pull towards the person (board -X at the leader's end), per hand.
        c, s_ = math.cos(board.yaw), math.sin(board.yaw)
        # The pull holds the board taut against a partner who holds it; a board that comes towards
        # the leader when it pulls (a yielding partner) makes it let go of the pull (feedback on what
        # it feels, the same with any partner).
        bp = board.p
        towards = max(0.0, -((bp[0] - px) * c + (bp[1] - py) * s_))
        for hand, pull in zip(ff, self.anterior_pull(t, towards, self.tension), strict=True):
            hand[0] -= c * pull
            hand[1] -= s_ * pull
        # Signal again only while the partner lags (not past the goal); a wrong way is corrected by
        # flexing an arm (below), not by repeating the task's cue.
        again = 1.0 if (lag > LAG_CUE and progress < 1.0) else 0.0
        pulse = max(start_window, again)
        # A held cue lasts while the intended motion is unfinished: until the board, at the rate it
        # goes, would arrive within the person's reaction time plus STOP_MARGIN_S (let go in time
        # to stop, with any partner).
        unfinished = (
            t >= self.t_cue
            and self.s < 1.0
            and seen < 1.0
            and (rate_now <= 0.0 or (1.0 - seen) / rate_now > delay + STOP_MARGIN_S)
        )
        held = max(pulse, 1.0 if unfinished else 0.0)
        cues = self.cues
        roll_want = 0.0 if self.done or cues.roll == "none" else held if cues.roll == "held" else pulse
        # A roll rises as a hand's effort does (CUE_RAMP_S) and is let go over ROLL_RELEASE_S.
        step = dt / CUE_RAMP_S
        self.roll_effort = _effort(self.roll_effort, roll_want * self._cue_sign(yaw), step, dt / ROLL_RELEASE_S)
        self.roll_level = abs(self.roll_effort)
        # The sideways push (translations): pulsed, it ends once the partner moves the board along
        # (and comes back with a new cue while the partner lags); held, it lasts as a held roll
        # does; never while the board is ahead of the plan.
        answered = start_window > 0.0 and again == 0.0 and progress > ANSWERED_FRACTION
        if (
            self.done
            or self.rotation_plan
            or cues.push == "none"
            or progress > self.profile.position(self.s) + LAG_CUE / 2
        ):
            push_want = 0.0
        elif cues.push == "held":
            push_want = held
        else:
            push_want = 0.0 if answered else pulse
        self.push_effort = _effort(self.push_effort, push_want * self._lateral_sign(pose), step, step)
        self.push_level = abs(self.push_effort)
        self.cue_level = max(self.roll_level, self.push_level)
        if self.cue_level <= 0.0:
            self.cue_since = t
        else:
            self.cue_time_s += dt
        gain = p.cue_gain * cues.strength
        if self.roll_level > 0.0:
            # A translation's push comes first and its roll a moment later (Figs. ztorqs/xtorqs:
            # the z-torque of translations rises at once; the x-torques divide later).
            roll = 1.0 if self.rotation_plan else smooth_window(t - self.cue_since, ROLL_DELAY_S, math.inf, CUE_RAMP_S)
            # tau_x = h (F_left,z - F_right,z): each hand takes its share of the differential.
            dfz = p.roll_cue_nm * gain * self.roll_effort * roll / self.handle_y
            ff[0][2] += dfz * self.flex_share[0]
            ff[1][2] -= dfz * self.flex_share[1]
        if self.push_level > 0.0:
            push = p.push_cue_n * gain * self.push_effort / 2.0
            nx_, ny_ = -math.sin(pyaw), math.cos(pyaw)
            for hand in ff:
                hand[0] += nx_ * push
                hand[1] += ny_ * push
            # In the start cue the arms yield behind the push (a signal, not a pull).
            if self.adjustments == 0:
                self.compliance = PUSH_COMPLIANCE * start_window * self.push_level
                self.compliant_axis = np.array([nx_, ny_, 0.0])
        self.gives_along = self.rotation_plan and cues.push == "none" and not self.done
        if self.gives_along:
            # Told not to push its end round (only to tilt), it lets the partner turn the board:
            # its hands give sideways along the board's end, as while it pushes to signal.
            self.compliance = PUSH_COMPLIANCE
            self.compliant_axis = np.array([-math.sin(board.yaw), math.cos(board.yaw), 0.0])
        self._yield_in_roll(board)
        flex_target = 0.0
        if self.correcting and not self.done:
            # A z-torque from the anterior forces of the hands, against the wrong yaw of a
            # translation, or towards the goal's heading in a turn (the turn it wants, or back
            # from one that went too far). tau_z = h (F_right,x - F_left,x).
            square = float(self.aim_pose[2]) if self.task.kind == "competency" else self.task.start[2]
            flex_target = (
                float(np.sign(wrap_angle(float(self.aim_pose[2]) - yaw)))
                if self.rotation_plan
                else -float(np.sign(wrap_angle(yaw - square)))
            )
        self.flex_effort = _effort(self.flex_effort, flex_target, step, step)
        self.flex_level = abs(self.flex_effort)
        self.stiffness_scale = (1.0 + (CORRECTION_GAIN - 1.0) * self.flex_level) * p.firmness
        if self.flex_level > 0.0:
            dfx = FLEX_NM * p.cue_strength * p.cue_gain * self.flex_effort / self.handle_y
            fx_left, fx_right = -dfx * self.flex_share[0], dfx * self.flex_share[1]
            ff[0][0] += c * fx_left
            ff[0][1] += s_ * fx_left
            ff[1][0] += c * fx_right
            ff[1][1] += s_ * fx_right
        self.feedforward[:] = ff
        self._update_done(t, x, y, yaw, vx, vy, wz)

    def _cue_sign(self, yaw: float) -> float:
        """The roll's sign: the task's (Algorithm 1's observation); for a fine adjustment, that of
        the small move it asks for."""
        if self.adjustments == 0 and self.roll_sign != 0.0:
            return self.roll_sign
        if self.rotation_plan:
            return 1.0 if self.delta[2] > 0 else -1.0  # ccw = "right rotation" = +
        return 1.0 if self._lateral_sign(self.start) > 0 else -1.0

    def _lateral_sign(self, pose: FloatArray) -> float:
        """+1 when the plan's sideways motion is to the board's left (+Y of the board)."""
        heading = float(pose[2])
        lateral = -math.sin(heading) * float(self.delta[0]) + math.cos(heading) * float(self.delta[1])
        return 1.0 if lateral > 0 else -1.0 if lateral < 0 else 0.0

    def _yield_in_roll(self, board: BoardState) -> None:
        """While it rolls the board to cue, the hands follow the board's roll instead of resisting
        it, so the cue torque reaches the partner whole (the hands keep the mean height), as far as
        the roll cue goes (its level: no snap when it is let go) and only up to ROLL_GIVE_RAD of
        roll (beyond it the hands hold: against a compliant partner the cue limits itself)."""
        w = self.roll_level
        if w <= 0.0:
            return
        m, pz = board.m, board.p[2]
        (ax, ay, az), (bx, by, bz) = self._points_b
        z0, z1 = pz + (ax * m[6] + ay * m[7] + az * m[8]), pz + (bx * m[6] + by * m[7] + bz * m[8])
        targets = self.targets
        mean, half = (float(targets[0, 2]) + float(targets[1, 2])) / 2.0, (z0 - z1) / 2.0
        give = ROLL_GIVE_RAD * abs(ay - by) / 2.0
        half = w * max(-give, min(give, half))
        targets[0, 2] = mean + half
        targets[1, 2] = mean - half

    def _maybe_restart(self, t: float, progress: float, x: float, y: float, yaw: float) -> None:
        """A board that has not moved on for STUCK_S while the leader signals and pulls: the leader
        lets go of its cue and push for a moment and starts over from where the board is, with
        the start cue (people try something else when more effort does not work, whoever the
        partner; an assumption, as is its timing)."""
        least = max(0.03 * self.extent, STUCK_MOVE_RAD if self.rotation_plan else STUCK_MOVE_M)
        if abs(progress - self.stuck_progress) * self.extent > least:
            self.stuck_progress, self.stuck_since = progress, t
            return
        if t - self.stuck_since < STUCK_S:
            return
        if self.adjustments > 0:
            # A fine adjustment that does not move the board is given up (the next one, if any,
            # accepts a little more): the hands stay where they aim now (ending the plan at its
            # goal would be a step in force).
            pose, _ = self.reference()
            self._ease_from_aim(None)
            self.start, self.delta, self.pivot = pose.copy(), np.zeros(3), None
            self.s = 1.0
            self.stuck_progress, self.stuck_since = 0.0, t
            return
        if self.restarts >= MAX_RESTARTS:
            return
        self.restarts += 1
        self.correcting = False
        self.t_cue = t + RELAX_S
        hold = (
            ROTATION_HOLD_S
            if self.rotation_plan and self.task.kind != "translation" and not self.partner_sighted
            else 0.0
        )
        self._ease_from_aim(np.array([x, y, yaw]))
        self._new_plan(np.array([x, y, yaw]), self.t_cue + hold, first=True, target=self.stage_goal)
        self.stuck_progress, self.stuck_since = 0.0, self.t_cue

    def _maybe_next_stage(self, t: float, x: float, y: float, yaw: float, vx: float, vy: float, wz: float) -> None:
        """A competency task's turn is over and the board at rest: the move sideways onto the
        lines follows, with its own start cue (a new first move, not a fine adjustment)."""
        if not self._still(vx, vy, wz):
            self.settled_off_since = None
            return
        if self.settled_off_since is None:
            self.settled_off_since = t
        elif t - self.settled_off_since >= ADJUST_AFTER_S:
            self.settled_off_since = None
            self.stage_goal = None
            self.t_cue = t
            self._ease_from_aim(np.array([x, y, yaw]))
            self._new_plan(np.array([x, y, yaw]), t)
            self.stuck_progress, self.stuck_since = 0.0, t

    def _maybe_adjust(self, t: float, x: float, y: float, yaw: float, vx: float, vy: float, wz: float) -> None:
        """A settled board off the goal gets a short plan to it (the end-of-task fine adjustment)."""
        moving = not self._still(vx, vy, wz)
        if moving or self._at_goal(x, y, yaw) or self.adjustments >= MAX_ADJUSTMENTS:
            self.settled_off_since = None
            return
        if self.settled_off_since is None:
            self.settled_off_since = t
        elif t - self.settled_off_since >= ADJUST_AFTER_S:
            self.adjustments += 1
            self.settled_off_since = None
            self._ease_from_aim(np.array([x, y, yaw]))
            self._new_plan(np.array([x, y, yaw]), t)

    def _still(self, vx: float, vy: float, wz: float) -> bool:
        """The board at rest along the task (its lateral motion for a translation, its turn for a
        rotation, as the completion time judges it); the two people's anterior give and take
        while they hold it taut is not motion along the task, up to a walking pace."""
        turning = self.rotation_plan if self.task.kind == "competency" else self.task.kind != "translation"
        along = abs(wz) * self.half_length if turning else abs(vy)
        return along < SETTLE_SPEED_MPS and abs(wz) < SETTLE_RATE_RADPS and math.hypot(vx, vy) < 4.0 * SETTLE_SPEED_MPS

    def _at_goal(self, x: float, y: float, yaw: float) -> bool:
        """The board within what the leader accepts as at the goal, after this trial's fine
        adjustments (:func:`tolerance_scale`)."""
        widen = tolerance_scale(self.adjustments)
        goal = self.goal
        return (
            math.hypot(x - goal[0], y - goal[1]) < GOAL_POSITION_TOL_M * widen
            and abs(wrap_angle(yaw - goal[2])) < GOAL_ANGLE_TOL_RAD * widen
        )

    def _update_done(self, t: float, x: float, y: float, yaw: float, vx: float, vy: float, wz: float) -> None:
        # A board settled at the goal is done whatever the plan still says (a fine adjustment
        # whose plan stalled on the partner's end while the board came to rest at the goal).
        if self.done or t < self.t_plan:
            return
        at_goal = self._at_goal(x, y, yaw)
        # After its last fine adjustment the person settles for the board where it rests if it is
        # nearly there (the trial's final error says how far off that was); further off, not.
        given_up = self.adjustments >= MAX_ADJUSTMENTS and self.s >= 1.0 and settles_for(self.task, x, y, yaw)
        settled = (at_goal or given_up) and self._still(vx, vy, wz)
        if not settled:
            self.settled_since = None
        elif self.settled_since is None:
            self.settled_since = t
        elif t - self.settled_since >= SETTLE_TIME_S:
            self.done = True
            self.done_t = t

    def experience(self) -> dict[str, float | int | None]:
        """What the person felt and saw in this trial (the inputs of its adaptation)."""
        return {
            "response_latency_s": None if self.first_motion_t is None else self.first_motion_t - self.first_cue_t,
            "lag_time_s": self.lag_time_s,
            "ahead_time_s": self.ahead_time_s,
            "cue_time_s": self.cue_time_s,
            "corrections": self.corrections,
            "adjustments": self.adjustments,
            "restarts": self.restarts,
            "driven_time_s": self.driven_time_s,
            "speed_ratio": None
            if self.first_motion_t is None or self.t95 is None
            else self.planned_5_95_s / max(self.t95 - self.first_motion_t, 1e-3),
            "done": self.done,
        }

    def intent(self) -> dict[str, float | str | bool]:
        """The leader's internal state, recorded alongside the trial in the sim."""
        return {
            "task": self.task.algorithm1_label,
            "phase": self.s,
            "cue_level": self.cue_level,
            "correcting": self.correcting,
            "done": self.done,
        }


def _effort(value: float, target: float, rise: float, fall: float) -> float:
    """A signed effort one brain step on towards ``target``: its size grows by at most ``rise``
    and shrinks by at most ``fall`` a step, and a change of sign goes through zero."""
    if value * target < 0.0 or abs(target) < abs(value):
        toward = max(0.0, abs(value) - fall)
        return math.copysign(toward, value) if toward > 0.0 or target == 0.0 else 0.0
    return math.copysign(min(abs(target), abs(value) + rise), target) if target != 0.0 else 0.0
