"""The human-robot study's planar tasks (section "PHRI Co-Manipulation Study", Fig. trans_and_rot).

Translation: the board moves laterally between two floor arrows; rotation: it turns about its
centre between two crosses. Directions are the leader's: ``left`` is +Y of the board frame,
``right`` -Y; ``ccw`` is +theta_z (seen from above), ``cw`` -theta_z. In Algorithm 1's words a
``cw`` turn is a "left rotation" (the leader walks to its left) and ``ccw`` a "right rotation".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control.errors import ConfigError
from control.types import FloatArray
from control.validate import positive
from control.vocabulary import TASK_DIRECTIONS

# The paper gives no distances. Over the 5%-95% window of a monotonic move the mean speed is
# 0.9 D / (t_c - 0.5 s), so Table avg_std's blind-HHI means imply D = 0.18 * 6.68 / 0.9 = 1.34 m
# for the translation and 0.26 * 6.58 / 0.9 = 1.90 rad for the rotation; we use those.
DEFAULT_DISTANCE_M = {"translation": 1.35, "anterior": 0.8}
DEFAULT_ANGLE_RAD = 1.9
# How far from the tape lines a competency task starts: sideways and turned (the paper gives no
# sizes; about a third of the study's translation and a quarter of its rotation, an assumption).
COMPETENCY_OFFSET_M = 0.45
COMPETENCY_ANGLE_RAD = 0.45


@dataclass(frozen=True)
class Task:
    """A planar task: start and goal pose of the board (x m, y m, theta_z rad) in the world."""

    kind: str
    direction: str
    start: tuple[float, float, float]
    goal: tuple[float, float, float]
    timeout_s: float = 40.0
    # A rotation's pivot on the board's long axis (board-frame x, m): 0 turns the board about its
    # centre (the human-robot study's crosses), +length/2 about the follower's end.
    pivot_x_m: float = 0.0

    def pivot_world(self) -> FloatArray:
        """The pivot in the world (x, y) at the start."""
        x0, y0, th0 = self.start
        return np.array([x0 + math.cos(th0) * self.pivot_x_m, y0 + math.sin(th0) * self.pivot_x_m])

    @property
    def delta(self) -> FloatArray:
        return np.subtract(self.goal, self.start)

    @property
    def sign(self) -> float:
        """+1 when the task's main coordinate (y or theta_z or x) increases."""
        main = self.delta[1 if self.kind == "translation" else 2 if self.kind == "rotation" else 0]
        return 1.0 if main >= 0 else -1.0

    @property
    def algorithm1_label(self) -> str:
        """The intent's name in Algorithm 1 (EVIC)."""
        return {
            ("translation", "left"): "left_translation",
            ("translation", "right"): "right_translation",
            ("rotation", "cw"): "left_rotation",
            ("rotation", "ccw"): "right_rotation",
        }.get((self.kind, self.direction), "stop")


def make_task(
    kind: str,
    direction: str,
    *,
    distance_m: float | None = None,
    angle_rad: float | None = None,
    start: tuple[float, float, float] = (0.0, 0.0, 0.0),
    timeout_s: float = 40.0,
    pivot_x_m: float = 0.0,
) -> Task:
    """Build a task from its kind and direction.

    Raises:
        ConfigError: unknown kind or direction, or a non-positive distance, angle or timeout.
    """
    if kind not in TASK_DIRECTIONS:
        raise ConfigError(f"unknown task {kind!r}; expected one of: {', '.join(TASK_DIRECTIONS)}")
    if direction not in TASK_DIRECTIONS[kind]:
        raise ConfigError(
            f"unknown direction {direction!r} for task {kind!r}; expected one of: {', '.join(TASK_DIRECTIONS[kind])}"
        )
    positive("timeout_s", timeout_s)
    x0, y0, th0 = start
    c, s = math.cos(th0), math.sin(th0)
    if kind == "competency":
        # ``start`` is where the lines are (the goal); the board starts beside them, turned.
        sgn = 1.0 if direction == "left" else -1.0
        dist = positive("distance_m", COMPETENCY_OFFSET_M if distance_m is None else distance_m)
        angle = positive("angle_rad", COMPETENCY_ANGLE_RAD if angle_rad is None else angle_rad)
        begin = (x0 + s * sgn * dist, y0 - c * sgn * dist, th0 - sgn * angle)
        return Task(kind=kind, direction=direction, start=begin, goal=(x0, y0, th0), timeout_s=timeout_s)
    if kind == "rotation":
        angle = positive("angle_rad", DEFAULT_ANGLE_RAD if angle_rad is None else angle_rad)
        sgn = 1.0 if direction == "ccw" else -1.0
        # The centre turns about the pivot (px, py) with the board.
        px, py = x0 + c * pivot_x_m, y0 + s * pivot_x_m
        ca, sa = math.cos(sgn * angle), math.sin(sgn * angle)
        goal = (px + ca * (x0 - px) - sa * (y0 - py), py + sa * (x0 - px) + ca * (y0 - py), th0 + sgn * angle)
    else:
        dist = positive("distance_m", DEFAULT_DISTANCE_M[kind] if distance_m is None else distance_m)
        if kind == "translation":
            sgn = 1.0 if direction == "left" else -1.0
            goal = (x0 - s * sgn * dist, y0 + c * sgn * dist, th0)
        else:
            sgn = 1.0 if direction == "forward" else -1.0
            goal = (x0 + c * sgn * dist, y0 + s * sgn * dist, th0)
    return Task(
        kind=kind,
        direction=direction,
        start=(x0, y0, th0),
        goal=goal,
        timeout_s=timeout_s,
        pivot_x_m=pivot_x_m if kind == "rotation" else 0.0,
    )


def dyad_pivot_x_m(kind: str, board_length_m: float) -> float:
    """Where two people turn the board: about the follower's end. Table avg_std gives the blind
    dyads' rotations an average lateral velocity of 0.17 m/s (board frame), the centre moving at
    omega_z,avg l / 2 = 0.26 x 0.61 = 0.16 m/s: a turn about one end; the blindfolded follower
    turns in place while the leader walks round (an inference from the table: the paper does not
    describe it). The human-robot study turns the board about its centre."""
    return board_length_m / 2.0 if kind == "rotation" else 0.0
