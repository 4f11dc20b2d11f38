"""The simulated people against the paper's blind human-human data, and the fit of their population.

    comanip calibrate --json                       # every cell: the paper's value, the simulation's, the ratio
    comanip calibrate --fit --json                 # search the population's fitted parameters, then check
    comanip calibrate --dyads 16 --json

**The check** runs ``--dyads`` blind human-human trials of each task direction (the paper's
tasks 3 and 4, blind follower) from the population in ``control/humans/population.toml``: each
dyad (two people drawn from its seed) does each of the four task directions once, with new hand
and sensor noise each trial (``control.trial.repeat_seed``; one noise realisation shared by the
four made the groups' torque means move together, up to 1 N·m at 8 dyads). It computes
each trial's metrics exactly as a recorded study does (:func:`server.analysis.metrics.trial_metrics`
on the leader's two handle sensors and the motion capture), and compares, cell by cell:

* Table avg_std: mean and std of MJE, completion time, average lateral and angular velocity and
  MTM (the table's Delta tau_z'), per task type, over the *completed* trials (how many did not
  complete is reported beside them);
* Fig. cvel: the steady lateral speed of a long (3 m) translation, the median |v_y| over its
  middle third (twelve such moves, the median over the completed ones);
* section int_force: F_i,avg / F_e,avg averaged over all trials;
* Figs. ztorqs/xtorqs: the tau_z and tau_x thresholds ``comanip triggers`` derives from the
  trials' first 4 s (and whether tau_z separates translations from rotations);
* the still-board share of the MTM: the torque rate while nobody has moved yet (the first
  0.25 s), as a share of the trial's mean per-sample MTM: the hands' noise, not the task.

A mean is "within" when it is within 25 % of the paper's, a std when within a factor of 2; each
cell also gives ``ratio_mean_se``, the standard error of the simulated mean on the ratio's scale
(its own sampling error: with 32 dyads, 0.03-0.1 for most cells).

**The fit** (``--fit``) searches a few population-level parameters (:data:`FIT_KNOBS`: medians
or means of the distributions in the population file) to minimise the objective

    J = sum over Table avg_std cells of  log(sim mean / paper mean)^2 + 0.5 log(sim std / paper std)^2
        + log(steady speed ratio)^2 + log(F_i/F_e ratio)^2 + log(tau_z threshold ratio)^2 + log(tau_x threshold ratio)^2
        + 2 (share of trials not completed)

with common random numbers (the same seeds for every candidate) and a coordinate search: each
knob in turn is multiplied by 1.25 and by 0.8; a change that lowers J is kept; after a sweep
without improvement the step shrinks (1.25 -> 1.1); it stops after ``--budget-s``. The fitted
values are written back to the population file (``--write``), and the report states J before
and after.
"""

from __future__ import annotations

import concurrent.futures
import copy
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from control.errors import ConfigError
from control.validate import read_toml

TARGETS_FILE = Path(__file__).with_name("calibration_targets.toml")
TABLE_CELLS = ("mje", "completion_time_s", "avg_lateral_velocity", "avg_angular_velocity", "mtm")
BEHAVIOUR = ("steady_lateral_speed_mps", "interaction_ratio", "tau_z_threshold_nm", "tau_x_threshold_nm")
GROUPS = (("translation", "left"), ("translation", "right"), ("rotation", "cw"), ("rotation", "ccw"))
MEAN_TOLERANCE = 0.25
STD_FACTOR = 2.0
STILL_S = 0.25
LONG_MOVE_M = 3.0
TIMEOUT_S = 30.0
# (field, key of its distribution) the fit may move.
FIT_KNOBS = (
    ("hesitancy", "median"),
    ("cue_strength", "median"),
    ("roll_cue_nm", "median"),
    ("push_cue_n", "median"),
    ("tension_n", "median"),
    ("tension_variability", "median"),
    ("decision_bound_s", "median"),
    ("preferred_speed_mps", "mean"),
    ("preferred_angular_speed_radps", "mean"),
    ("torque_scale_nm", "hi"),
    ("aim_error_translation", "median"),
    ("aim_error_rotation", "median"),
    ("drift_n", "hi"),
)


def load_targets(path: str | Path | None = None) -> dict[str, Any]:
    """The calibration targets; a missing cell is an error that names it."""
    path = Path(path) if path is not None else TARGETS_FILE
    raw = read_toml(path, "calibration targets")
    table = raw.get("table_avg_std") or {}
    for task in ("translation", "rotation"):
        cells = table.get(task)
        if not isinstance(cells, dict):
            raise ConfigError(f"{path}: missing table_avg_std.{task}")
        for cell in TABLE_CELLS:
            v = cells.get(cell)
            if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, (int, float)) and x > 0 for x in v)):
                raise ConfigError(
                    f"{path}: table_avg_std.{task}.{cell} must be [mean, std] (two positive numbers), got {v!r}"
                )
    behaviour = raw.get("behaviour") or {}
    for key in BEHAVIOUR:
        v = behaviour.get(key)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or v <= 0:
            raise ConfigError(f"{path}: behaviour.{key} must be a positive number, got {v!r}")
    return raw


def _one_trial(args: tuple[str, str, int, dict[str, Any] | None, float | None]) -> dict[str, Any]:
    """One blind dyad trial, analysed as a recorded one (runs in a worker process). The dyad
    (``seed``) does each of the four task directions once, with new hand noise each time."""
    from control.config import BoardConfig
    from control.trial import dyad, repeat_seed, run_sim_trial
    from server.analysis.metrics import trial_metrics
    from server.analysis.series import from_capture
    from server.analysis.triggers import trace

    task, direction, seed, population, distance = args
    leader, follower = dyad(seed, population)
    capture: dict[str, Any] = {}
    noise_seed = repeat_seed(seed, GROUPS.index((task, direction)))
    result = run_sim_trial(
        task,
        direction,
        seed=noise_seed,
        capture=capture,
        leader_params=leader,
        follower_params=follower,
        timeout_s=TIMEOUT_S,
        distance_m=distance,
    )
    board = BoardConfig()
    series = from_capture(capture, task, board.handle_points_b(-1))
    out: dict[str, Any] = {
        "task": task,
        "direction": direction,
        "seed": seed,
        "trial_seed": noise_seed,
        "status": result.status,
    }
    if distance is not None:
        t, _, y, _ = result.trajectory.T
        from control.completion import smoothed_rate

        vy = np.abs(smoothed_rate(t, y))
        moving = np.nonzero(np.abs(y - y[0]) > 0.05)[0]
        if moving.size > 10 and result.status == "completed":
            a, b = moving[0], moving[-1]
            mid = slice(a + (b - a) // 3, a + 2 * (b - a) // 3)
            out["steady_speed_mps"] = float(np.median(vy[mid]))
        return out
    m = trial_metrics(series)
    out["metrics"] = {k: m.get(k) for k in (*TABLE_CELLS, "interaction_ratio")}
    if series.t[-1] - series.t[0] >= 4.0:
        tr = trace(series, direction)
        out["trace"] = (tr.group, tr.tau_z.tolist(), tr.tau_x.tolist())
    # The still board: the torque rate before anybody moves (same 20 Hz low-pass as the MTM).
    if series.wrench is not None and m.get("mtm") and m.get("t_start_s") is not None:
        from server.analysis.metrics import FORCE_CUTOFF_HZ, _lowpass

        t = series.t
        tau = _lowpass(t, series.wrench, FORCE_CUTOFF_HZ)[:, 5]
        rate = np.gradient(tau, t)
        still = t <= t[0] + STILL_S
        window = int(np.count_nonzero((t >= m["t_start_s"]) & (t <= m["t_end_s"])))
        out["still_share"] = float(2 * np.mean(rate[still] ** 2)) / (float(m["mtm"]) / max(window - 1, 1))
    return out


def simulate(
    dyads: int,
    *,
    first_seed: int = 1000,
    population: dict[str, Any] | None = None,
    workers: int | None = None,
    long_moves: int = 12,
) -> list[dict[str, Any]]:
    jobs: list[tuple[str, str, int, dict[str, Any] | None, float | None]] = [
        (task, d, first_seed + i, population, None) for i in range(dyads) for task, d in GROUPS
    ]
    jobs += [
        ("translation", ("left", "right")[i % 2], first_seed + 10_000 + i, population, LONG_MOVE_M)
        for i in range(long_moves)
    ]
    workers = workers or min(len(jobs), os.cpu_count() or 1)
    if workers <= 1:
        return [_one_trial(j) for j in jobs]
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(_one_trial, jobs, chunksize=2))


def compare(results: list[dict[str, Any]], targets: dict[str, Any]) -> dict[str, Any]:
    """Cell by cell: the paper's value, the simulation's, the ratio, and whether it is within."""
    from server.analysis import triggers

    cells: list[dict[str, Any]] = []
    failures: dict[str, dict[str, int]] = {}
    for task in ("translation", "rotation"):
        mine = [r for r in results if r["task"] == task and "metrics" in r]
        done = [r for r in mine if r["status"] == "completed"]
        failures[task] = {
            "trials": len(mine),
            "completed": len(done),
            "timeout": sum(r["status"] == "timeout" for r in mine),
            "aborted": sum(r["status"] == "aborted" for r in mine),
        }
        for cell in TABLE_CELLS:
            values = [float(r["metrics"][cell]) for r in done if isinstance(r["metrics"].get(cell), (int, float))]
            paper_mean, paper_std = targets["table_avg_std"][task][cell]
            sim_mean = float(np.mean(values)) if values else math.nan
            sim_std = float(np.std(values, ddof=1)) if len(values) > 1 else math.nan
            cells.append(
                {
                    "cell": f"{task}.{cell}",
                    "paper_mean": paper_mean,
                    "sim_mean": sim_mean,
                    "ratio_mean": sim_mean / paper_mean,
                    # The simulation's own sampling error, on the ratio's scale: how far the ratio
                    # may move with other seeds.
                    "ratio_mean_se": sim_std / math.sqrt(len(values)) / paper_mean if len(values) > 1 else math.nan,
                    "paper_std": paper_std,
                    "sim_std": sim_std,
                    "ratio_std": sim_std / paper_std,
                    "n": len(values),
                    "mean_within": abs(sim_mean / paper_mean - 1.0) <= MEAN_TOLERANCE,
                    "std_within": 1.0 / STD_FACTOR <= sim_std / paper_std <= STD_FACTOR,
                }
            )
    behaviour = targets["behaviour"]
    speeds = [r["steady_speed_mps"] for r in results if "steady_speed_mps" in r]
    ratios = [
        float(r["metrics"]["interaction_ratio"])
        for r in results
        if "metrics" in r
        and r["status"] == "completed"
        and isinstance(r["metrics"].get("interaction_ratio"), (int, float))
    ]
    traces = [
        triggers.TorqueTrace(r["trace"][0], np.asarray(r["trace"][1]), np.asarray(r["trace"][2]))
        for r in results
        if "trace" in r
    ]
    found = triggers.analyse(traces) if traces else {"thresholds": {}}
    th = found["thresholds"]
    sim_behaviour = {
        "steady_lateral_speed_mps": float(np.median(speeds)) if speeds else math.nan,
        "interaction_ratio": float(np.mean(ratios)) if ratios else math.nan,
        "tau_z_threshold_nm": float(th.get("tau_z_threshold_nm", math.nan)),
        "tau_x_threshold_nm": float(th.get("tau_x_threshold_nm", math.nan)),
    }
    behaviours = []
    for key in BEHAVIOUR:
        ratio = sim_behaviour[key] / float(behaviour[key])
        behaviours.append(
            {
                "cell": key,
                "paper": float(behaviour[key]),
                "sim": sim_behaviour[key],
                "ratio": ratio,
                "within": abs(ratio - 1.0) <= MEAN_TOLERANCE,
            }
        )
    still = [r["still_share"] for r in results if "still_share" in r]
    total = sum(f["trials"] for f in failures.values())
    not_done = sum(f["trials"] - f["completed"] for f in failures.values())
    return {
        "table_avg_std": cells,
        "behaviour": behaviours,
        "tau_z_separates": bool(th.get("tau_z_separates", False)),
        "torque_levels_nm": th.get("levels", {}),
        "failures": failures,
        "still_board_mtm_share": {
            "mean": float(np.mean(still)) if still else None,
            "max": float(np.max(still)) if still else None,
        },
        "all_means_within": all(c["mean_within"] for c in cells),
        "all_stds_within": all(c["std_within"] for c in cells),
        "objective": objective(cells, behaviours, not_done / max(total, 1)),
    }


def objective(cells: list[dict[str, Any]], behaviours: list[dict[str, Any]], failed_share: float) -> float:
    def sq(r: float) -> float:
        return math.log(r) ** 2 if r > 0 and math.isfinite(r) else 25.0

    return float(
        sum(sq(c["ratio_mean"]) + 0.5 * sq(c["ratio_std"]) for c in cells)
        + sum(sq(b["ratio"]) for b in behaviours)
        + 2.0 * failed_share
    )


def check(
    dyads: int = 32,
    *,
    first_seed: int = 1000,
    population: dict[str, Any] | None = None,
    targets: dict[str, Any] | None = None,
    workers: int | None = None,
) -> dict[str, Any]:
    t0 = time.perf_counter()
    targets = targets or load_targets()
    out = compare(simulate(dyads, first_seed=first_seed, population=population, workers=workers), targets)
    out["dyads_per_direction"] = dyads
    out["seconds"] = time.perf_counter() - t0
    return out


def fit(
    dyads: int = 6,
    *,
    budget_s: float = 1500.0,
    first_seed: int = 2000,
    workers: int | None = None,
    start: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The coordinate search of the module docstring, from ``start`` (the bundled population by
    default); returns the best population, the objective before and after, and every step."""
    from control.humans.params import load_population, validate_population

    targets = load_targets()
    best = copy.deepcopy(start) if start is not None else load_population()
    t0 = time.perf_counter()
    best_j = check(dyads, first_seed=first_seed, population=best, targets=targets, workers=workers)["objective"]
    start_j = best_j
    steps: list[dict[str, Any]] = [{"knob": None, "objective": best_j}]
    factor = 1.25
    while time.perf_counter() - t0 < budget_s and factor > 1.05:
        improved = False
        for name, key in FIT_KNOBS:
            for f in (factor, 1.0 / factor):
                if time.perf_counter() - t0 >= budget_s:
                    break
                cand = copy.deepcopy(best)
                cand[name][key] = float(cand[name][key]) * f
                spec = cand[name]
                if "lo" in spec and key not in ("lo", "hi"):
                    spec[key] = float(min(max(spec[key], spec["lo"]), spec["hi"]))
                try:
                    validate_population(cand)
                except ConfigError:
                    continue
                j = check(dyads, first_seed=first_seed, population=cand, targets=targets, workers=workers)["objective"]
                steps.append({"knob": f"{name}.{key}", "value": cand[name][key], "objective": j, "kept": j < best_j})
                if j < best_j:
                    best, best_j, improved = cand, j, True
                    break
        if not improved:
            factor = 1.0 + (factor - 1.0) * 0.4
    return {
        "population": best,
        "objective_start": start_j,
        "objective_end": best_j,
        "evaluations": len(steps),
        "steps": steps,
        "seconds": time.perf_counter() - t0,
        "dyads_per_direction": dyads,
    }


def population_toml(pop: dict[str, dict[str, Any]], note: str) -> str:
    lines = [
        "# The population the simulated participants are drawn from (control/humans/params.py reads it;",
        "# control/humans/params.py says where each field comes from). Fitted to the paper's blind",
        "# human-human data only; the knobs and the objective are in experiments/analysis/calibrate_hhi.py.",
        f"# {note}",
        "# Each field: dist = uniform (lo, hi) | normal (mean, std, lo, hi) | lognormal (median, sigma, lo, hi) | "
        "bernoulli (p, yes, no).",
        "version = 1",
    ]
    for name, spec in pop.items():
        lines.append("")
        lines.append(f"[{name}]")
        for k, v in spec.items():
            lines.append(f'{k} = "{v}"' if isinstance(v, str) else f"{k} = {float(v):.6g}")
    return "\n".join(lines) + "\n"
