"""The simulated human follower: holds the board's +X end by two handles.

A **blind** follower moves its end only as the board's forces move it: an admittance that is
heavy sideways while it holds or turns (its end stays) and light once it believes the leader
wants a translation (``lateral_yield_nspm``; forwards and backwards always light). It does not
copy the leader's motion: it is dragged along, so the leader feels its partner's lag as a
sideways force, which is the z-torque of Fig. ztorqs (a left translation's push at the -X end
is a negative tau_z about the centre). Like the leader it pulls the board towards itself (the
anterior interaction force of section int_force).

* **Deciding** (blind: forces only). It feels the leader's torques about the board's centre
  through the board (Newton-Euler on its own hand forces) and *accumulates evidence* for each
  reading of them (:func:`evidence`), deciding when one reading's evidence reaches its bound
  (``decision_bound_s``): a strong cue decides fast, a faint one slowly, a brief one not at all.
  The evidence is noisy in proportion to its strength: without a cue there is nothing to
  decide on. What counts as evidence is what the paper found human leaders do (section lmsc): a
  sideways push that agrees with the roll means "translate", a roll with little push, or a push
  against the roll, "rotate"; a leader who resists the board's turning means "not a turn".
  Once it moves, what counts is evidence against its mode: translating, a twist beyond its
  scale that keeps turning the board away from the heading it translates at (unless a roll
  that agrees with the translation explains it); turning, the leader resisting the turn, or
  flexing the board back early in it (section lmsc: the follower who began to rotate in a
  lateral move "would then commence moving in the correct manner" once the leader flexed an
  arm). How strongly each counts is the person's own scale (``torque_scale_nm``, ``roll_scale_nm``,
  fitted to the human-human data). This is not Algorithm 1: no threshold test on the
  instantaneous torques, and no parameter of EVIC's. The evidence-accumulation form is an
  assumption (drift-diffusion models of human choice), not something the paper reports.
* **Heading (bracing).** While it holds and while it translates, a follower keeps the board
  square: its hands hold their heading and its body adds a z-torque towards it
  (``BRACE_NM_PER_RAD``, at most ``BRACE_MAX_NM``), so a leader's sideways push turns the board
  only a little and is felt as a torque. One who rotates lets the board turn in its hands; after
  a turn it keeps the heading the board has then (the leader's flexing squares it), moving the
  heading it holds on at most ``HEADING_RATE_RADPS``. Bracing and its size are assumptions,
  chosen so that the leader's z-torque in the first seconds of a translation is of Fig.
  ztorqs' size and the translations' net turn is Table avg_std's (omega_z,avg 0.004 rad/s).
  (The earlier model, a follower that copied the leader end's sideways velocity and let the
  board pivot in its hands while it held, gave a tau_z that did not separate the tasks and an
  objective of 4.99 against 3.62 for this one over 16 dyads, both with the MJE of before
  2026-12-20; with the MJE as the paper states it, 1.82.) Since 2026-12-22: 250 N m/rad up to
  10 N m (was 150 up to 6), with a leader that holds the heading in its hands while it pushes:
  the board turned less about a follower who had not yet moved, and the translations'
  omega_z,avg went from 1.4x the table's to 0.85-1.06x (32 dyads, two seed sets). What decides
  that cell is the heading at the 5 % crossing against the heading at the end (a pivot kept to
  the end costs nothing); a follower who undid a short mistaken turn (back to the heading it
  held before) squared the board better at the end and raised it to 1.6-2.1x over 16 dyads, so
  it does not.
* **Pull** (section int_force). It pulls the board towards itself (``tension_n`` per hand,
  fluctuating as the leader's does) and, as the leader does, lets the pull go while the board
  comes towards it (by how far its end came within ``STANCE_TAU_S``; all of it at
  ``TENSION_GIVE_M``): a partner who pulls less is yielded to, not walked away with. Without
  it a follower pulling 30 N a hand against a leader's 10 N walked backwards with the board
  for 2 m in a lateral task (dyad 1020, a timeout). The rule and its sizes are an assumption.
* A **sighted** follower also knows the task, so it has the right mode from the start, reacts
  sooner and, seeing the leader move, also goes with the leader's end (its sideways velocity,
  delayed), not only with the force.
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
    moment_sum,
    rot_z,
    wrap_angle,
)
from control.humans.params import ParticipantParams
from control.tasks import Task
from control.types import FloatArray

# A follower who takes the leader to want a turn turns in place (its end stays; the leader walks
# round: control.tasks.dyad_pivot_x_m); one who takes it to want a translation yields sideways
# (and, sighted, goes with the leader's end); one who waits holds its end too. The sign blends
# the sideways yield between heavy (0) and light (1).
MODE_SIGN = {"hold": 0.0, "translate": 1.0, "rotate": 0.0}
SIGHTED_DELAY_FACTOR = 0.6
RELEASE_AFTER_S = 0.8
MODE_RAMP_S = 0.3
EVIDENCE_LEAK_S = 1.0
EVIDENCE_NOISE = 0.35
# The pull lets go as the board comes towards the person (the leader's rule too; see the module
# docstring): by how far its end came towards it within about STANCE_TAU_S
# (control.humans.body.TENSION_GIVE_M).
STANCE_TAU_S = 1.5
# Bracing (see the module docstring): how stiffly a follower who holds or translates keeps the
# board at its heading with its body, the most torque it puts into that, and how fast the heading
# it holds moves on to a new one.
BRACE_NM_PER_RAD = 250.0
BRACE_MAX_NM = 10.0
HEADING_RATE_RADPS = 0.25


def evidence(
    tau_z: float, tau_x: float, omega_z: float, theta_off: float, mode: str, z_scale: float, x_scale: float
) -> tuple[float, float]:
    """Evidence per second for (translate, rotate) from the leader's felt torques (board frame).

    ``theta_off`` is how far the board has turned since the follower took up its mode, ``omega_z``
    how fast it turns now. Holding, both readings compete; once moving, only evidence against
    the current mode counts (a rotating follower that feels the leader resist the turn early on;
    a translating one that feels a strong twist with the roll that keeps turning the board).
    """
    roll = min(1.0, abs(tau_x) / x_scale)
    s_x = 1.0 if tau_x > 0 else -1.0
    agree = -tau_z * s_x / z_scale  # > 0: the push goes the way of the roll (a translation)
    resist = max(0.0, -tau_z * omega_z) / (z_scale * 0.1) if abs(omega_z) > 0.05 else 0.0
    if mode == "translate":
        # A twist beyond the person's scale that keeps turning the board away from the heading
        # it translates at means a turn, unless a roll that agrees with the translation explains
        # it (a translation's push pivots the board, with its roll). Without a roll the sign of
        # tau_x is noise: the twist counts whole.
        twist = 0.0
        if tau_z * theta_off > 0.0 and abs(theta_off) > 0.08:
            twist = max(0.0, abs(tau_z) / z_scale - 1.0) * ((1.0 - roll) if agree > 0.0 else 1.0)
        return 0.0, twist
    if mode == "rotate":
        # A leader who flexes against the turn the board has begun means "not a turn" (section
        # lmsc: a follower who began to rotate in a lateral move, the leader flexed an arm, and
        # the follower then moved the right way), whether or not the board still turns; late in a
        # turn the same torque is the leader slowing down.
        early = 0.08 < abs(theta_off) < 0.5
        unturn = max(0.0, abs(tau_z) / z_scale - 1.0) if early and -tau_z * theta_off > 0.0 else 0.0
        return (min(3.0, resist) if abs(theta_off) < 0.5 else 0.0) + roll * max(0.0, agree - 1.0) + unturn, 0.0
    return roll * max(0.0, agree) + min(3.0, resist), roll * (max(0.0, 1.0 - abs(agree)) + max(0.0, -agree))


class HumanFollower(TwoHandedBody):
    """A blind or sighted follower; see the module docstring."""

    role = "follower"

    def __init__(
        self,
        params: ParticipantParams,
        board: BoardConfig,
        height_m: float,
        rng: np.random.Generator,
        dt: float,
        *,
        sighted: bool,
        task: Task | None = None,
    ) -> None:
        if sighted and task is None:
            raise ValueError("a sighted follower needs the task")
        super().__init__(params, board.handle_points_b(+1), dt)
        self.sighted = sighted
        self.half_length = board.length_m / 2
        self.inertia = board.inertia_diag_kgm2()
        self.height = height_m
        self.weight_share = board.mass_kg * GRAVITY_MPS2 / 4.0
        self.noise = HandNoise(rng, params.tremor_n, params.drift_n, self.think_dt, (2, 3))
        self.tension = SmoothNoise(rng, params.tension_variability, TENSION_TAU_S, self.think_dt, (2,))
        self.rng = rng
        self.acc = np.zeros(2)  # accumulated evidence: translate, rotate
        self.leak = math.exp(-self.think_dt / EVIDENCE_LEAK_S)
        self.delay = params.reaction_delay_s * (SIGHTED_DELAY_FACTOR if sighted else 1.0)
        self.mode = "hold"
        if sighted and task is not None:
            self.mode = "rotate" if task.kind == "rotation" else "translate"
        self.sign = MODE_SIGN[self.mode]
        self.heading_hold = 0.0 if self.mode == "rotate" else 1.0
        self.mode_changes: list[tuple[float, str]] = []
        self.quiet_since: float | None = None
        self.yaw_seen = 0.0
        self.mode_yaw = 0.0
        self.end_ref: FloatArray | None = None
        self.torso_yaw: float | None = None
        self.held_yaw = 0.0
        self.stance: FloatArray | None = None
        self.last_omega = np.zeros(3)
        self.felt = np.zeros(3)
        self.felt_lp = 1.0 - math.exp(-self.think_dt * 2.0 * math.pi * 8.0)
        # Filtered estimate of the leader's torque about the centre (board frame), and its history.
        self.tau_est = np.zeros(3)
        self.tau_lp = 1.0 - math.exp(-self.think_dt * 2.0 * math.pi * 4.0)
        self.tau_hist = np.zeros((int(2.0 / self.think_dt) + 2, 3))
        self.tau_count = 0
        self.feedforward[:, 2] = self.weight_share

    def _perceive_leader_torque(self, board: BoardState) -> FloatArray:
        """Leader's torque about the centre: I alpha - tau_own (board frame), low-passed, delayed."""
        rt = board.rotation.T
        alpha = rt @ (board.angular_velocity - self.last_omega) / self.think_dt
        self.last_omega = board.angular_velocity.copy()
        tau_own = moment_sum(self.points_b, self.last_forces @ board.rotation)
        self.tau_est += self.tau_lp * (self.inertia * alpha - tau_own - self.tau_est)
        n = self.tau_hist.shape[0]
        self.tau_hist[self.tau_count % n] = self.tau_est
        self.tau_count += 1
        back = min(round(self.delay / self.think_dt), self.tau_count - 1, n - 1)
        return self.tau_hist[(self.tau_count - 1 - back) % n]

    def _decide(self, t: float, tau: FloatArray, yaw: float, omega_z: float, moving: bool) -> None:
        p = self.params
        theta_off = wrap_angle(yaw - self.mode_yaw)
        e = evidence(float(tau[2]), float(tau[0]), omega_z, theta_off, self.mode, p.torque_scale_nm, p.roll_scale_nm)
        dt = self.think_dt
        ev = np.asarray(e)
        # The noise of a reading grows with its evidence (none without a cue): no random decision
        # on a still board, and a faint cue is read less reliably than a clear one is read fast.
        self.acc = (
            self.acc * self.leak
            + ev * dt
            + EVIDENCE_NOISE * math.sqrt(dt) * self.rng.standard_normal(2) * np.sqrt(np.minimum(ev, 1.0))
        )
        np.maximum(self.acc, 0.0, out=self.acc)
        wanted = None
        if self.acc.max() >= p.decision_bound_s:
            wanted = "translate" if self.acc[0] >= self.acc[1] else "rotate"
        if wanted is not None and wanted != self.mode:
            self._set_mode(t, wanted)
        quiet = e[0] < 0.05 and e[1] < 0.05
        if self.mode != "hold" and not moving and quiet:
            if self.quiet_since is None:
                self.quiet_since = t
            elif t - self.quiet_since >= RELEASE_AFTER_S:
                self._set_mode(t, "hold")
        else:
            self.quiet_since = None

    def _set_mode(self, t: float, mode: str) -> None:
        self.acc[:] = 0.0
        if mode == "translate" and self.mode == "rotate":
            # After a turn it keeps the heading the board has now (the leader's flexing squares it).
            self.torso_yaw = self.yaw_seen
        self.mode = mode
        self.mode_yaw = self.yaw_seen
        self.mode_changes.append((t, mode))

    def think(self, t: float, board: BoardState, history: BoardHistory) -> None:
        p = self.params
        if self.end_ref is None:
            self.end_ref = board.points_world(self.points_b).mean(axis=0)
            self.end_ref[2] = self.height
            self.torso_yaw = float(board.yaw)
            self.held_yaw = float(board.yaw)
        _, _, _, yaw, vx, vy, wz = history.delayed(self.delay)
        # Lateral (board Y) velocity of the leader's end as the follower perceives it.
        v_board = rot_z(yaw).T @ np.array([vx, vy, 0.0])
        leader_end_vy = float(v_board[1]) - self.half_length * float(wz)
        moving = math.hypot(vx, vy) > 0.04 or abs(wz) > 0.06
        if not self.sighted:
            self.yaw_seen = float(yaw)
            self._decide(t, self._perceive_leader_torque(board), float(yaw), float(wz), moving)
        # What the person feels is the deflection of its hands, not its own damping effort.
        self.felt += self.felt_lp * (-self.last_spring.sum(axis=0) - self.felt)
        felt_b = self.felt @ board.rotation
        # A person changes what it does over a moment, not in a step (MODE_RAMP_S).
        target = MODE_SIGN[self.mode]
        ramp = self.think_dt / MODE_RAMP_S
        self.sign = min(target, self.sign + ramp) if target > self.sign else max(target, self.sign - ramp)
        lateral_yield = p.hold_yield_nspm + (p.lateral_yield_nspm - p.hold_yield_nspm) * max(0.0, self.sign)
        v_ref_b = np.array(
            [
                felt_b[0] / p.anterior_yield_nspm,
                (self.sign * leader_end_vy if self.sighted else 0.0) + felt_b[1] / lateral_yield,
                0.0,
            ]
        )
        np.clip(v_ref_b, -0.8, 0.8, out=v_ref_b)
        board_rot = rot_z(board.yaw)
        v_ref_w = board_rot @ v_ref_b
        # Translating, the hands keep the board at the heading it had when the translation was
        # taken up (see the module docstring), fading in with the mode; turning, with the board.
        assert self.torso_yaw is not None
        if self.mode == "rotate":
            self.torso_yaw = float(board.yaw)
            # The heading it held lets go as the hold fades (MODE_RAMP_S), not in a step.
            if self.heading_hold <= 0.0:
                self.held_yaw = float(board.yaw)
        else:
            turn = HEADING_RATE_RADPS * self.think_dt
            self.held_yaw += max(-turn, min(turn, wrap_angle(self.torso_yaw - self.held_yaw)))
        held = 0.0 if self.mode == "rotate" else 1.0
        self.heading_hold = (
            min(held, self.heading_hold + ramp) if held > self.heading_hold else max(held, self.heading_hold - ramp)
        )
        square = self.heading_hold * wrap_angle(self.held_yaw - float(board.yaw))
        offsets = (self.points_b - self.points_b.mean(axis=0)) @ rot_z(float(board.yaw) + square).T
        self.targets = self.end_ref + offsets
        self.targets[:, 2] = self.height + self.points_b[:, 2]
        self.target_velocity = np.broadcast_to(v_ref_w, (2, 3)).copy()
        self.end_ref += v_ref_w * self.think_dt
        ff = self.feedforward
        ff[:] = self.noise.step()
        ff[:, 2] += self.weight_share
        # Bracing: a z-torque towards the heading it holds, from the anterior forces of its hands
        # (tau_z = h (F_right,x - F_left,x)), limited to what a person puts into it.
        brace = max(-BRACE_MAX_NM, min(BRACE_MAX_NM, BRACE_NM_PER_RAD * square)) / (2.0 * self.points_b[0, 1])
        ff[0, 0] -= board_rot[0, 0] * brace
        ff[0, 1] -= board_rot[1, 0] * brace
        ff[1, 0] += board_rot[0, 0] * brace
        ff[1, 1] += board_rot[1, 0] * brace
        # The follower's own anterior pull towards itself (board +X at its end), let go while the
        # board comes towards it (a leader who pulls less is not dragged away).
        end = board.points_world(self.points_b).mean(axis=0)[:2]
        if self.stance is None:
            self.stance = end.copy()
        self.stance += (self.think_dt / STANCE_TAU_S) * (end - self.stance)
        towards = max(0.0, float((end - self.stance) @ board_rot[:2, 0]))
        pull = np.array(self.anterior_pull(t, towards, self.tension))
        ff[:, 0] += board_rot[0, 0] * pull
        ff[:, 1] += board_rot[1, 0] * pull

    def intent(self) -> dict[str, float | str | bool]:
        return {"mode": self.mode, "tau_z_est": float(self.tau_est[2]), "tau_x_est": float(self.tau_est[0])}
