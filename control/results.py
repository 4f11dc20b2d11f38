"""What a trial produced, computed the same way on every path: :func:`pose_summary` from the
motion capture (the simulated lab's and the hardware's); a simulated lab's whole result is
:func:`control.backends.sim.backend.sim_result`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from control.completion import average_speeds, completion_window
from control.geometry import yaws_of_quats
from control.tasks import Task
from control.types import FloatArray


@dataclass
class TrialResult:
    """What one trial produced. ``trajectory`` columns: t, x, y, theta_z (motion capture)."""

    task: Task
    status: str
    sim_time_s: float
    done_time_s: float | None
    completion_time_s: float | None
    final_position_error_m: float
    final_angle_error_rad: float
    avg_lateral_velocity_mps: float
    avg_angular_velocity_radps: float
    samples: dict[str, int]
    leader_corrections: int
    follower_modes: list[tuple[float, str]]
    trajectory: FloatArray = field(repr=False)
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "task": self.task.kind,
            "direction": self.task.direction,
            "status": self.status,
            "completion_time_s": self.completion_time_s,
            "done_time_s": self.done_time_s,
            "sim_time_s": self.sim_time_s,
            "final_position_error_m": self.final_position_error_m,
            "final_angle_error_rad": self.final_angle_error_rad,
            "avg_lateral_velocity_mps": self.avg_lateral_velocity_mps,
            "avg_angular_velocity_radps": self.avg_angular_velocity_radps,
            "leader_corrections": self.leader_corrections,
            "follower_mode_changes": [{"t": round(t, 3), "mode": m} for t, m in self.follower_modes],
            "samples": self.samples,
            **self.extra,
        }


def pose_summary(task: Task, t: FloatArray, xyz: FloatArray, quats: FloatArray) -> dict[str, Any]:
    """What a trial's motion-capture poses say: completion time, final errors (last pose against
    the goal), average speeds, and the trajectory (t, x, y, theta_z). Shared by the simulated and
    the hardware paths, so their numbers mean the same."""
    yaw = np.unwrap(yaws_of_quats(quats))
    main = xyz[:, 1] if task.kind == "translation" else yaw if task.kind == "rotation" else xyz[:, 0]
    window = completion_window(t, main)
    v_lat, w_avg = average_speeds(t, xyz[:, 0], xyz[:, 1], yaw, window)
    goal = task.goal
    final_yaw = float(yaw[-1]) if len(yaw) else math.nan
    return {
        "completion_time_s": None if window is None else window.completion_time_s,
        "final_position_error_m": math.hypot(float(xyz[-1, 0]) - goal[0], float(xyz[-1, 1]) - goal[1])
        if len(xyz)
        else math.nan,
        "final_angle_error_rad": abs((final_yaw - goal[2] + math.pi) % (2 * math.pi) - math.pi),
        "avg_lateral_velocity_mps": v_lat,
        "avg_angular_velocity_radps": w_avg,
        "trajectory": np.column_stack([t, xyz[:, 0], xyz[:, 1], yaw]),
    }
