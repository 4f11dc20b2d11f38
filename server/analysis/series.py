"""One trial as the analysis sees it: the board's planar pose over time and the measured wrench
at the board centre, on one time base.

Two sources: a recorded trial file (the control process's Arrow stream: motion capture at 200 Hz,
the two F/T sensors at 100 Hz) and a plain CSV with the columns ``t`` (s), ``x``, ``y`` (m),
``theta_z`` (rad) of the board in the world frame and ``fx``, ``fy``, ``fz`` (N), ``tx``, ``ty``,
``tz`` (N·m) at the board centre in the board frame. The wrench is interpolated onto the pose's
time base (the paper's analysis works at the motion-capture rate).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from control.config import BoardConfig
from control.geometry import yaws_of_quats

FloatArray = NDArray[np.float64]
CSV_COLUMNS = ("t", "x", "y", "theta_z", "fx", "fy", "fz", "tx", "ty", "tz")
TASKS = ("translation", "rotation")
MIN_SAMPLES = 20


class AnalysisError(ValueError):
    """Data that cannot be analysed (missing columns, too short, not finite); says why."""


@dataclass
class TrialSeries:
    """``pose``: (n, 3) x, y (m), theta_z (rad, unwrapped), world frame; ``wrench``: (n, 6) at the
    board centre, board frame, or ``None`` when the trial has no force data."""

    task: str
    t: FloatArray
    pose: FloatArray
    wrench: FloatArray | None
    board_mass_kg: float = BoardConfig().mass_kg
    source: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise AnalysisError(f"task must be one of {', '.join(TASKS)}, not {self.task!r}")
        if self.t.ndim != 1 or self.pose.shape != (self.t.size, 3):
            raise AnalysisError(f"pose must be (n, 3) for n = {self.t.size} samples, got {self.pose.shape}")
        if self.t.size < MIN_SAMPLES:
            raise AnalysisError(f"the trial is too short to analyse: {self.t.size} samples (at least {MIN_SAMPLES})")
        if not np.all(np.isfinite(self.t)) or not np.all(np.isfinite(self.pose)):
            raise AnalysisError("the pose data has non-finite values (NaN or inf)")
        if np.any(np.diff(self.t) <= 0):
            raise AnalysisError("time must increase strictly from sample to sample")
        if self.wrench is not None:
            if self.wrench.shape != (self.t.size, 6):
                raise AnalysisError(f"wrench must be (n, 6), got {self.wrench.shape}")
            if not np.all(np.isfinite(self.wrench)):
                raise AnalysisError("the force data has non-finite values (NaN or inf)")

    @property
    def main(self) -> FloatArray:
        """The task's coordinate: y for a translation, theta_z for a rotation."""
        return self.pose[:, 1] if self.task == "translation" else self.pose[:, 2]


def from_csv(path: str | Path, task: str) -> TrialSeries:
    path = Path(path)
    try:
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            header = [h.strip() for h in (reader.fieldnames or [])]
            missing = [c for c in CSV_COLUMNS if c not in header]
            if missing:
                raise AnalysisError(
                    f"{path}: missing column(s) {', '.join(missing)}; expected {', '.join(CSV_COLUMNS)}"
                )
            rows = [{k.strip(): v for k, v in row.items() if k is not None} for row in reader]
    except OSError as exc:
        raise AnalysisError(f"cannot read {path}: {exc.strerror}") from None
    try:
        data = np.array(
            [[float(row[c]) if row[c] not in (None, "") else math.nan for c in CSV_COLUMNS] for row in rows],
            dtype=float,
        )
    except ValueError as exc:
        raise AnalysisError(f"{path}: a value is not a number ({exc})") from None
    if data.size == 0:
        raise AnalysisError(f"{path}: no data rows")
    pose = data[:, 1:4].copy()
    pose[:, 2] = np.unwrap(pose[:, 2]) if np.all(np.isfinite(pose[:, 2])) else pose[:, 2]
    return TrialSeries(task=task, t=data[:, 0], pose=pose, wrench=data[:, 4:10], source=str(path))


def _yaw(q: FloatArray) -> FloatArray:
    return np.unwrap(yaws_of_quats(q))


def from_trial_file(path: str | Path) -> TrialSeries:
    """A recorded trial: pose from motion capture, wrench of the F/T sensors about the centre."""
    from control.runtime.recorder import load_trial

    try:
        trial = load_trial(path)
    except FileNotFoundError:
        raise AnalysisError(f"no trial file {path}") from None
    except Exception as exc:  # a truncated or foreign file: pyarrow raises several kinds
        raise AnalysisError(f"cannot read trial file {path}: {exc}") from None
    return from_recorded(trial, path)


def from_recorded(trial: Any, path: str | Path) -> TrialSeries:
    """:func:`from_trial_file` of a file already loaded (``control.runtime.recorder.RecordedTrial``)."""
    meta = trial.metadata
    task = str(meta.get("task", ""))
    mocap = trial.channels.get("mocap")
    if mocap is None or mocap["t"].size < MIN_SAMPLES:
        raise AnalysisError(
            f"{path}: too little motion-capture data to analyse ({0 if mocap is None else mocap['t'].size} samples)"
        )
    t = mocap["t"]
    quat = np.column_stack([mocap[k] for k in ("qx", "qy", "qz", "qw")])
    pose = np.column_stack([mocap["x"], mocap["y"], _yaw(quat)])
    board = meta.get("board") or {}
    wrench = _centre_wrench(trial.channels, meta, t, float(board.get("length_m", BoardConfig().length_m)))
    return TrialSeries(
        task=task,
        t=t,
        pose=pose,
        wrench=wrench,
        board_mass_kg=float(board.get("mass_kg", BoardConfig().mass_kg)),
        source=str(path),
        meta=meta,
    )


def _centre_wrench(
    channels: dict[str, dict[str, FloatArray]], meta: dict[str, Any], t: FloatArray, length_m: float
) -> FloatArray | None:
    names = [n for n in ("left", "right") if f"ft_{n}" in channels and channels[f"ft_{n}"]["t"].size >= 2]
    if not names:
        return None
    points = meta.get("sensor_points_b") or {}
    default = {"left": [length_m / 2, 0.184, 0.0], "right": [length_m / 2, -0.184, 0.0]}
    samples = {
        n: (
            channels[f"ft_{n}"]["t"],
            np.column_stack([channels[f"ft_{n}"][k] for k in ("fx", "fy", "fz", "tx", "ty", "tz")]),
        )
        for n in names
    }
    return centre_wrench(samples, {n: np.asarray(points.get(n, default[n]), dtype=float) for n in names}, t)


def centre_wrench(
    samples: dict[str, tuple[FloatArray, FloatArray]], points: dict[str, FloatArray], t: FloatArray
) -> FloatArray:
    """The sensors' wrench about the board centre on the time base ``t``: each sensor's (n, 6)
    samples interpolated, then ``F = sum F_i`` and ``tau = sum (r_i x F_i + tau_i)`` (the same
    physics as ``control.estimation.wrench.wrench_at_centre``, over every sample at once)."""
    names = list(samples)
    p = np.stack([points[n] for n in names])  # (sensors, 3)
    ft = np.stack(
        [np.column_stack([np.interp(t, samples[n][0], samples[n][1][:, k]) for k in range(6)]) for n in names], axis=1
    )
    forces, torques = ft[:, :, :3], ft[:, :, 3:]
    return np.concatenate([forces.sum(axis=1), (np.cross(p[None, :, :], forces) + torques).sum(axis=1)], axis=1)


def from_capture(capture: dict[str, Any], task: str, handle_points_b: FloatArray) -> TrialSeries:
    """A simulated trial's raw samples (``control.trial.run_sim_trial(capture=...)``): the
    leader's two handle sensors (rows of ``handle_points_b``: left, right)."""
    poses = capture["mocap"]
    t = np.array([p.t for p in poses])
    quat = np.array([p.quaternion_xyzw for p in poses])
    pose = np.column_stack([[p.position_m[0] for p in poses], [p.position_m[1] for p in poses], _yaw(quat)])
    samples = {
        n: (np.array([w.t for w in rows]), np.array([np.concatenate([w.force_n, w.torque_nm]) for w in rows]))
        for n, rows in capture["ft"].items()
        if len(rows) >= 2
    }
    points = {"left": np.asarray(handle_points_b[0], dtype=float), "right": np.asarray(handle_points_b[1], dtype=float)}
    wrench = centre_wrench(samples, points, t) if samples else None
    return TrialSeries(task=task, t=t, pose=pose, wrench=wrench, source="simulation")


def load(path: str | Path, task: str | None = None) -> TrialSeries:
    """A trial file (``.arrows``) or, with ``task``, a CSV."""
    path = Path(path)
    if path.suffix.lower() == ".csv":
        if task is None:
            raise AnalysisError("a CSV needs --task translation|rotation")
        return from_csv(path, task)
    series = from_trial_file(path)
    if task is not None and task != series.task:
        raise AnalysisError(f"{path} is a {series.task} trial, not {task}")
    return series


def describe(series: TrialSeries) -> dict[str, Any]:
    return {
        "source": series.source,
        "task": series.task,
        "samples": int(series.t.size),
        "duration_s": float(series.t[-1] - series.t[0]),
        "has_wrench": series.wrench is not None,
        "meta": json.loads(json.dumps(series.meta, default=str)),
    }
