"""Torque-trigger analysis of human-human trials (section "Lateral and Rotation Movement
Characteristics", Figs. ztorqs and xtorqs), and EVIC's thresholds derived from the data.

Each trial contributes its leader's z- and x-torque at the board centre over its first 4 s (from
the trial's start), resampled on a common 100 Hz grid. Per group (translation left/right,
rotation CW = "left rotation", CCW = "right rotation") the mean and std over trials are taken,
and unpaired t-tests compare groups window by window (the paper: tau_x of left vs right rotations
over 0.75-1.75 s, and of translations vs rotations going the same way).

Thresholds (the paper's future work, "determined from data"): over the decision window
(0.75-1.75 s by default) Algorithm 1 needs |tau_z| above its threshold for a translation and
below it for a rotation, and |tau_x| above its threshold for every intent. So the tau_z
threshold is placed halfway between the largest rotation-group mean |tau_z| and the smallest
translation-group mean |tau_z|, and the tau_x threshold at half the smallest group mean |tau_x|.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from server.analysis import stats
from server.analysis.series import AnalysisError, FloatArray, TrialSeries

GROUPS = ("left_translation", "right_translation", "left_rotation", "right_rotation")
DIRECTION_GROUP = {
    ("translation", "left"): "left_translation",
    ("translation", "right"): "right_translation",
    ("rotation", "cw"): "left_rotation",
    ("rotation", "ccw"): "right_rotation",
}
COMPARISONS = (
    ("left_rotation", "right_rotation", "tau_x"),
    ("left_translation", "left_rotation", "tau_x"),
    ("right_translation", "right_rotation", "tau_x"),
    ("left_translation", "right_translation", "tau_z"),
)
GRID_HZ = 100.0


@dataclass(frozen=True)
class TorqueTrace:
    group: str
    tau_z: FloatArray
    tau_x: FloatArray
    trial: str = ""


def trace(series: TrialSeries, direction: str, horizon_s: float = 4.0, trial: str = "") -> TorqueTrace:
    if series.wrench is None:
        raise AnalysisError(f"{series.source or trial}: no force data for the torque analysis")
    group = DIRECTION_GROUP.get((series.task, direction))
    if group is None:
        raise AnalysisError(f"no torque group for a {series.task} {direction!r}")
    grid = np.arange(0.0, horizon_s + 1e-9, 1.0 / GRID_HZ)
    t = series.t - series.t[0]
    if t[-1] < horizon_s:
        raise AnalysisError(f"{series.source or trial}: shorter than {horizon_s} s")
    return TorqueTrace(group, np.interp(grid, t, series.wrench[:, 5]), np.interp(grid, t, series.wrench[:, 3]), trial)


def analyse(
    traces: Sequence[TorqueTrace],
    *,
    horizon_s: float = 4.0,
    window_s: float = 0.25,
    decision: tuple[float, float] = (0.75, 1.75),
) -> dict[str, Any]:
    grid = np.arange(0.0, horizon_s + 1e-9, 1.0 / GRID_HZ)
    groups: dict[str, dict[str, Any]] = {}
    for g in GROUPS:
        members = [tr for tr in traces if tr.group == g]
        if not members:
            continue
        z = np.stack([tr.tau_z for tr in members])
        x = np.stack([tr.tau_x for tr in members])
        groups[g] = {
            "n": len(members),
            "tau_z_mean": z.mean(axis=0),
            "tau_x_mean": x.mean(axis=0),
            "tau_z_std": z.std(axis=0, ddof=1) if len(members) > 1 else np.zeros(grid.size),
            "tau_x_std": x.std(axis=0, ddof=1) if len(members) > 1 else np.zeros(grid.size),
        }
    windows = []
    for start in np.arange(0.0, horizon_s - 1e-9, window_s):
        sel = (grid >= start) & (grid < start + window_s)
        for a, b, channel in COMPARISONS:
            xa = [float(np.mean(getattr(tr, channel)[sel])) for tr in traces if tr.group == a]
            xb = [float(np.mean(getattr(tr, channel)[sel])) for tr in traces if tr.group == b]
            if xa and xb:
                windows.append(
                    {
                        "t0_s": float(start),
                        "t1_s": float(start + window_s),
                        "a": a,
                        "b": b,
                        "channel": channel,
                        **stats.ttest(xa, xb),
                    }
                )
    return {
        "grid_s": grid,
        "groups": groups,
        "windows": windows,
        "thresholds": thresholds(groups, grid, decision),
        "decision_window_s": list(decision),
    }


def thresholds(groups: dict[str, dict[str, Any]], grid: FloatArray, decision: tuple[float, float]) -> dict[str, Any]:
    sel = (grid >= decision[0]) & (grid <= decision[1])
    level = {
        g: {
            "tau_z": float(np.mean(np.abs(v["tau_z_mean"][sel]))),
            "tau_x": float(np.mean(np.abs(v["tau_x_mean"][sel]))),
        }
        for g, v in groups.items()
    }
    trans = [level[g]["tau_z"] for g in ("left_translation", "right_translation") if g in level]
    rot = [level[g]["tau_z"] for g in ("left_rotation", "right_rotation") if g in level]
    out: dict[str, Any] = {"levels": level}
    if trans and rot:
        out["tau_z_threshold_nm"] = (max(rot) + min(trans)) / 2.0
        out["tau_z_separates"] = min(trans) > max(rot)
    if level:
        out["tau_x_threshold_nm"] = min(v["tau_x"] for v in level.values()) / 2.0
    return out


def evic_config_toml(found: dict[str, Any], source: str) -> str:
    """The derived thresholds as EVIC's configuration (``EVICConfig`` field names)."""
    from control.controllers.evic import EVICConfig

    th = found["thresholds"]
    if "tau_z_threshold_nm" not in th or "tau_x_threshold_nm" not in th:
        raise AnalysisError("thresholds need trials of both task types")
    EVICConfig(tau_z_threshold_nm=th["tau_z_threshold_nm"], tau_x_threshold_nm=th["tau_x_threshold_nm"])  # validates
    return (
        f"# EVIC thresholds derived from {source} (comanip triggers): Algorithm 1's tau_z and tau_x\n"
        f"# thresholds from the group means over {found['decision_window_s'][0]}-{found['decision_window_s'][1]} s.\n"
        "[evic]\n"
        f"tau_z_threshold_nm = {th['tau_z_threshold_nm']:.4f}\n"
        f"tau_x_threshold_nm = {th['tau_x_threshold_nm']:.4f}\n"
    )


def plot(found: dict[str, Any], traces: Sequence[TorqueTrace], path: str | Path) -> None:
    """Figs. ztorqs / xtorqs: dashed lines per trial, bold lines the group means."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {
        "left_translation": "#1f5fa8",
        "right_translation": "#6aa0e0",
        "left_rotation": "#b42318",
        "right_rotation": "#f08c28",
    }
    grid = found["grid_s"]
    fig, axes = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for ax, channel, title in ((axes[0], "tau_z", "z-axis torque"), (axes[1], "tau_x", "x-axis torque")):
        for tr in traces:
            ax.plot(grid, getattr(tr, channel), "--", color=colours[tr.group], alpha=0.25, linewidth=0.7)
        for g, v in found["groups"].items():
            ax.plot(
                grid, v[f"{channel}_mean"], color=colours[g], linewidth=2.4, label=f"{g.replace('_', ' ')} (n={v['n']})"
            )
        th = found["thresholds"].get(f"{channel}_threshold_nm")
        if th is not None:
            for sign in (1, -1):
                ax.axhline(sign * th, color="#555", linestyle=":", linewidth=1)
        ax.set_ylabel(f"{title} (N·m)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=2)
    axes[1].set_xlabel("time from the start of the trial (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def to_json(found: dict[str, Any]) -> dict[str, Any]:
    """The analysis without its arrays (group means summarised at 0.25 s steps)."""
    grid = found["grid_s"]
    steps = np.arange(0, grid.size, int(GRID_HZ / 4))
    return {
        "decision_window_s": found["decision_window_s"],
        "thresholds": found["thresholds"],
        "groups": {
            g: {
                "n": v["n"],
                "t_s": grid[steps].round(2).tolist(),
                "tau_z_mean": v["tau_z_mean"][steps].round(4).tolist(),
                "tau_x_mean": v["tau_x_mean"][steps].round(4).tolist(),
            }
            for g, v in found["groups"].items()
        },
        "windows": found["windows"],
    }


def simulate(dyads: int, *, first_seed: int = 5000, sighted: bool = False) -> list[TorqueTrace]:
    """Blind (or sighted) human-human trials in the lab, ``dyads`` per group: the leader's wrench
    at the board centre from the two handle sensors. Each dyad does every task direction once
    (the same two people, new hand noise each trial: ``control.trial.repeat_seed``)."""
    from control.config import BoardConfig
    from control.trial import dyad, repeat_seed, run_sim_trial
    from server.analysis.series import from_capture

    out = []
    board = BoardConfig()
    for i in range(dyads):
        leader, follower = dyad(first_seed + i)
        for k, (task, direction) in enumerate(DIRECTION_GROUP):
            capture: dict[str, Any] = {}
            seed = repeat_seed(first_seed + i, k)
            run_sim_trial(
                task,
                direction,
                seed=seed,
                sighted=sighted,
                capture=capture,
                timeout_s=8.0,
                leader_params=leader,
                follower_params=follower,
            )
            series = from_capture(capture, task, board.handle_points_b(-1))
            out.append(trace(series, direction, trial=f"sim-{task}-{direction}-{seed}"))
    return out
