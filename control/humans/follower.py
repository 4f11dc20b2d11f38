"""The simulated human follower: holds the board's +X end by two handles.

A follower copies the lateral motion of the leader's end of the board, with a sign that depends
on what it believes the leader wants: ``+1`` to translate (its end goes the same way), ``-1`` to
rotate about the centre (its end goes the other way), ``0`` while it holds (the board then pivots
about the follower: the translation-versus-rotation confusion the paper describes). On top of
that it yields to the force it feels (an admittance: light sideways once it moves, heavy while it
holds; forwards and backwards always).

* A **blind** follower (forces only) infers the mode from the leader's torques about the board's
  centre, which it feels through the board (Newton-Euler on its own hand forces), with its own
  thresholds and a decision time, in the manner of Algorithm 1.
* A **sighted** follower also knows the task, so it has the right mode from the start and reacts
  sooner (it sees the leader move).
"""

from __future__ import annotations

import math

import numpy as np

from control.config import GRAVITY_MPS2, BoardConfig
from control.controllers.evic import algorithm1
from control.humans.body import BoardHistory, BoardState, OUNoise, TwoHandedBody, moment_sum, rot_z, wrap_angle
from control.humans.params import ParticipantParams
from control.tasks import Task
from control.types import FloatArray

MODE_SIGN = {"hold": 0.0, "translate": 1.0, "rotate": -1.0}
SIGHTED_DELAY_FACTOR = 0.6
RELEASE_AFTER_S = 0.8


def interpret_torques(tau_z: float, tau_x: float, theta_off: float, omega_z: float, mode: str, tz: float, tx: float) -> str | None:
    """What a blind follower makes of the leader's torques: ``translate``, ``rotate`` or ``None``.

    ``None`` means "nothing new: keep doing what I do". ``theta_off`` is how far the board has
    turned since the follower took up its current mode, ``omega_z`` how fast it turns now.

    * Waiting (``hold``): Algorithm 1's rows (a large tau_z against a roll cue of the opposite
      sign: translation; a roll cue with a small tau_z: rotation); a large tau_z of the roll cue's
      own sign: rotation; a large tau_z that *resists* the board's turning: translation (the board
      pivots about the follower and the leader fights it).
    * Rotating: the leader resisting the turn early on (under 0.5 rad) means "not this way", and
      Algorithm 1's translation row means translation; a late resistance is just the slow-down.
    * Translating: only a large tau_z of the roll cue's sign that keeps turning the board further
      means rotation; any other tau_z is the leader straightening the board.
    """
    big_z = abs(tau_z) >= tz
    big_x = abs(tau_x) >= tx
    resisting = big_z and abs(omega_z) > 0.05 and tau_z * omega_z < 0.0
    label = algorithm1(tau_z, tau_x, tz, tx)
    if mode == "translate":
        if big_z and big_x and tau_z * tau_x > 0.0 and tau_z * theta_off > 0.0 and abs(theta_off) > 0.08:
            return "rotate"
        return None
    if mode == "rotate":
        if (resisting and abs(theta_off) < 0.5) or label.endswith("translation"):
            return "translate"
        return None
    if resisting or label.endswith("translation"):
        return "translate"
    if label.endswith("rotation") or (big_z and big_x and tau_z * tau_x > 0.0):
        return "rotate"
    return None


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
        self.noise = OUNoise(rng, params.force_noise_n, 0.12, self.think_dt, (2, 3))
        self.delay = params.reaction_delay_s * (SIGHTED_DELAY_FACTOR if sighted else 1.0)
        self.mode = "hold"
        if sighted and task is not None:
            self.mode = "rotate" if task.kind == "rotation" else "translate"
        self.mode_changes: list[tuple[float, str]] = []
        self.candidate = self.mode
        self.candidate_since = 0.0
        self.quiet_since: float | None = None
        self.yaw_seen = 0.0
        self.mode_yaw = 0.0
        self.end_ref: FloatArray | None = None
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
        wanted = interpret_torques(float(tau[2]), float(tau[0]), theta_off, omega_z, self.mode, p.trigger_tz_nm, p.trigger_tx_nm)
        if wanted is not None and wanted != self.mode:
            if self.candidate != wanted:
                self.candidate, self.candidate_since = wanted, t
            elif t - self.candidate_since >= p.decision_time_s:
                self._set_mode(t, wanted)
        elif wanted is None or wanted == self.mode:
            self.candidate = self.mode
        if self.mode != "hold" and not moving and wanted is None:
            if self.quiet_since is None:
                self.quiet_since = t
            elif t - self.quiet_since >= RELEASE_AFTER_S:
                self._set_mode(t, "hold")
        else:
            self.quiet_since = None

    def _set_mode(self, t: float, mode: str) -> None:
        self.mode = mode
        self.mode_yaw = self.yaw_seen
        self.candidate = mode
        self.mode_changes.append((t, mode))

    def think(self, t: float, board: BoardState, history: BoardHistory) -> None:
        p = self.params
        if self.end_ref is None:
            self.end_ref = board.points_world(self.points_b).mean(axis=0)
            self.end_ref[2] = self.height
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
        lateral_yield = p.lateral_yield_nspm if self.mode == "translate" else p.hold_yield_nspm
        v_ref_b = np.array(
            [
                felt_b[0] / p.anterior_yield_nspm,
                MODE_SIGN[self.mode] * leader_end_vy + felt_b[1] / lateral_yield,
                0.0,
            ]
        )
        np.clip(v_ref_b, -0.8, 0.8, out=v_ref_b)
        board_rot = rot_z(board.yaw)
        v_ref_w = board_rot @ v_ref_b
        offsets = (self.points_b - self.points_b.mean(axis=0)) @ board_rot.T
        self.targets = self.end_ref + offsets
        self.targets[:, 2] = self.height + self.points_b[:, 2]
        self.target_velocity = np.broadcast_to(v_ref_w, (2, 3)).copy()
        self.end_ref += v_ref_w * self.think_dt
        self.feedforward[:] = self.noise.step()
        self.feedforward[:, 2] += self.weight_share

    def intent(self) -> dict[str, float | str | bool]:
        return {"mode": self.mode, "tau_z_est": float(self.tau_est[2]), "tau_x_est": float(self.tau_est[0])}
