"""The words the control process and the server share, each defined once (as a ``Literal``, so
that a type checker finds a misspelt one): the tasks and their directions, who leads and who
follows, the backends, how a trial ends, and why the safety layer stops the robot.

The controllers' names come from their registry (:data:`control.controllers.CONTROLLERS`), and a
recorded mode's meaning from :func:`control.safety.is_stop_mode`; a command stops the robot by its
``Command.stop`` (:data:`StopKind`), never by its mode's name.
"""

from __future__ import annotations

from typing import Literal, get_args

TaskKind = Literal["translation", "rotation", "anterior", "competency"]
Direction = Literal["left", "right", "cw", "ccw", "forward", "backward"]
# Each task's directions. Competency training (the paper: "aligning the board with the tape lines
# on the ground, starting from a translated and rotated position"): the direction is the way the
# board must go sideways to the lines.
TASK_DIRECTIONS: dict[str, tuple[Direction, ...]] = {
    "translation": ("left", "right"),
    "rotation": ("cw", "ccw"),
    "anterior": ("forward", "backward"),
    "competency": ("left", "right"),
}

LeaderKind = Literal["simulated", "interactive"]  # on hardware the participant leads ("simulated" there)
FollowerKind = Literal["robot", "human"]
BackendKind = Literal["sim", "hardware"]

# How a trial ends.
Outcome = Literal["completed", "aborted", "timeout", "stopped"]
# What a stop command is: an E-STOP, or the safety layer's controlled stop.
StopKind = Literal["estop", "safety"]
# Why the safety layer stops the robot (``SafetyEvent.rule``).
StopRule = Literal[
    "estop",
    "device",
    "deadline_budget",
    "non_finite_command",
    "non_finite_sensor",
    "stale_ft",
    "stale_pose",
    "wrench_limit",
]
STOP_RULES: tuple[str, ...] = get_args(StopRule)
OUTCOMES: tuple[str, ...] = get_args(Outcome)

assert set(TASK_DIRECTIONS) == set(get_args(TaskKind))
