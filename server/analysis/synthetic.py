"""Synthetic trials with known answers, for the tests and ``comanip bench analysis``.

A trial is a minimum-jerk movement of the task's coordinate (Eq. calc_min_jerk) from ``t0`` for
``duration`` seconds, held still before and after, with optional measurement noise; the wrench
at the board centre is the force that accelerates the board (``F = m a`` along the movement) plus
a constant anterior interaction force and a z-torque pattern like the paper's cues.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from control.config import BoardConfig
from control.types import PoseSample
from server.analysis.series import TrialSeries

RATE_HZ = 200.0


def mj_trial(
    task: str = "translation",
    *,
    distance: float = 1.5,
    t0: float = 1.0,
    duration: float = 6.0,
    tail_s: float = 2.0,
    rate_hz: float = RATE_HZ,
    interaction_x_n: float = 0.0,
    tau_z: tuple[float, float] = (0.0, 0.0),
    noise: float = 0.0,
    rng: np.random.Generator | None = None,
) -> TrialSeries:
    """``tau_z = (a, b)``: the z-torque is ``a + b t``."""
    t = np.arange(0.0, t0 + duration + tail_s, 1.0 / rate_hz)
    s = np.clip((t - t0) / duration, 0.0, 1.0)
    shape = 10 * s**3 - 15 * s**4 + 6 * s**5
    accel = distance * (60 * s - 180 * s**2 + 120 * s**3) / duration**2 * ((t >= t0) & (t <= t0 + duration))
    pose = np.zeros((t.size, 3))
    main = 1 if task == "translation" else 2
    pose[:, main] = distance * shape
    mass = BoardConfig().mass_kg
    wrench = np.zeros((t.size, 6))
    wrench[:, 0] = interaction_x_n
    if task == "translation":
        wrench[:, 1] = mass * accel
    wrench[:, 5] = tau_z[0] + tau_z[1] * t
    if noise > 0.0:
        rng = rng or np.random.default_rng(0)
        pose += rng.normal(0.0, noise, pose.shape) * np.array([1.0, 1.0, 0.5])
        wrench += rng.normal(0.0, 100 * noise, wrench.shape)
    return TrialSeries(task=task, t=t, pose=pose, wrench=wrench, board_mass_kg=mass, source="synthetic")


def study_rows(trials: int, seed: int = 0) -> list[tuple[dict[str, Any], TrialSeries]]:
    """A synthetic study: two controllers x two tasks, participant-to-participant variation."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(trials):
        controller = ("evic", "nnpc")[i % 2]
        task = ("translation", "rotation")[(i // 2) % 2]
        distance = 1.5 if task == "translation" else 1.9
        slow = 1.0 if controller == "evic" else 1.15
        series = mj_trial(
            task,
            distance=distance,
            t0=rng.uniform(0.5, 1.5),
            duration=rng.uniform(5.0, 8.0) * slow,
            tau_z=(rng.normal(0, 2), rng.normal(0, 0.3)),
            interaction_x_n=rng.normal(-3, 1),
            noise=0.0005,
            rng=rng,
        )
        out.append(
            (
                {
                    "trial_key": f"synthetic-{i:04d}",
                    "participant": f"P-{i // 8:04d}",
                    "controller": controller,
                    "condition": controller,
                    "label": "AB"[i % 2],
                    "task": task,
                },
                series,
            )
        )
    return out


def write_trial_file(path: str | Path, series: TrialSeries, metadata: dict[str, Any]) -> str:
    """Record ``series`` as a trial file (motion capture at its rate, one F/T sensor at the board
    centre carrying the whole wrench); returns the file's SHA-256."""
    from control.runtime.recorder import TrialRecorder, write_checksum

    half = np.zeros(3)
    meta = {
        **metadata,
        "task": series.task,
        "sensor_points_b": {"left": half.tolist()},
        "board": {"mass_kg": series.board_mass_kg, "length_m": BoardConfig().length_m},
    }
    recorder = TrialRecorder(path, meta)
    yaw = series.pose[:, 2]
    for i, t in enumerate(series.t):
        q = np.array([0.0, 0.0, np.sin(yaw[i] / 2), np.cos(yaw[i] / 2)])
        recorder.take(PoseSample(float(t), np.array([series.pose[i, 0], series.pose[i, 1], 0.85]), q, i))
        if series.wrench is not None and i % 2 == 0:
            recorder.record("ft_left", float(t), series.wrench[i], i // 2)
        recorder.maybe_flush()
    recorder.close()
    return write_checksum(path)
