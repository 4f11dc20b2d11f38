"""A leader driven by a person at the keyboard or the 3D view's sliders (real-time sim).

The person's hands hold the board's -X end: they carry a quarter of its weight each, keep the
board's height, and add the forces and torques the person sets (lateral and anterior push, roll
and twist), so one can feel how each controller answers. Nothing ends the trial but the
operator.
"""

from __future__ import annotations

import threading

import numpy as np

from control.config import GRAVITY_MPS2, BoardConfig
from control.humans.body import BoardHistory, BoardState, TwoHandedBody
from control.humans.params import ParticipantParams
from control.tasks import Task


class LeaderInput:
    """The person's current input, set from another thread (GUI callbacks)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._values = {"lateral_push_n": 0.0, "anterior_push_n": 0.0, "roll_nm": 0.0, "twist_nm": 0.0}

    def set(self, **values: float) -> None:
        with self._lock:
            for key, value in values.items():
                if key not in self._values:
                    raise KeyError(key)
                self._values[key] = float(value)

    def get(self) -> dict[str, float]:
        with self._lock:
            return dict(self._values)


class InteractiveLeader(TwoHandedBody):
    role = "leader"

    def __init__(self, task: Task, board: BoardConfig, height_m: float, dt: float, inputs: LeaderInput) -> None:
        super().__init__(
            ParticipantParams(tremor_n=0.0, drift_n=0.0, tension_n=0.0, max_hand_force_n=1000.0),
            board.handle_points_b(-1),
            dt,
        )
        self.task = task
        self.inputs = inputs
        self.height = height_m
        self.handle_y = board.handle_y_m
        self.weight_share = board.mass_kg * GRAVITY_MPS2 / 4.0
        self.done = False
        self.done_t: float | None = None
        self.corrections = 0
        self.k = (0.0, 0.0, self.k[2])  # no horizontal spring: the person pushes, the board goes

    def think(self, t: float, board: BoardState, history: BoardHistory) -> None:
        u = self.inputs.get()
        points = board.points_world(self.points_b)
        self.targets = points.copy()
        self.targets[:, 2] = self.height + self.points_b[:, 2]
        self.target_velocity = board.point_velocities(points)
        self.target_velocity[:, 2] = 0.0
        c, s = np.cos(board.yaw), np.sin(board.yaw)
        ff = self.feedforward
        ff[:] = 0.0
        ff[:, 2] = self.weight_share
        lateral, anterior = u["lateral_push_n"] / 2.0, u["anterior_push_n"] / 2.0
        ff[:, 0] += c * anterior - s * lateral
        ff[:, 1] += s * anterior + c * lateral
        dfz = u["roll_nm"] / (2.0 * self.handle_y)
        ff[0, 2] += dfz
        ff[1, 2] -= dfz
        dfx = u["twist_nm"] / (2.0 * self.handle_y)
        ff[0, 0] -= c * dfx
        ff[0, 1] -= s * dfx
        ff[1, 0] += c * dfx
        ff[1, 1] += s * dfx

    def intent(self) -> dict[str, float | str | bool]:
        return {"task": "interactive", **self.inputs.get()}
