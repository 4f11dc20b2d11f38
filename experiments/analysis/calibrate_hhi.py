"""Simulated blind human-human dyads against the paper's Table avg_std.

    python -m experiments.analysis.calibrate_hhi --dyads 20 --json

Runs ``--dyads`` seeds of each task direction with a blind follower and prints mean and std of
the completion time, average lateral velocity and average angular velocity per task type, beside
the paper's blind-HHI values.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np

from control.trial import run_sim_trial
from server.analysis.metrics import completion_window, smoothed_rate

PAPER_BLIND_HHI = {
    "translation": {"completion_time_s": (7.18, 1.62), "avg_lateral_velocity_mps": (0.18, 0.04), "avg_angular_velocity_radps": (0.004, 0.003)},
    "rotation": {"completion_time_s": (7.08, 2.9), "avg_lateral_velocity_mps": (0.17, 0.06), "avg_angular_velocity_radps": (0.26, 0.09)},
}
DIRECTIONS = {"translation": ("left", "right"), "rotation": ("cw", "ccw")}


def calibrate(dyads: int, *, sighted: bool = False, first_seed: int = 1000) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for task, directions in DIRECTIONS.items():
        rows: dict[str, list[float]] = {k: [] for k in PAPER_BLIND_HHI[task]}
        signed_w: list[float] = []
        statuses: list[str] = []
        for i in range(dyads):
            direction = directions[i % 2]
            result = run_sim_trial(task, direction, seed=first_seed + i, sighted=sighted)
            statuses.append(result.status)
            data = result.to_json()
            t, _, y, yaw = result.trajectory.T
            window = completion_window(t, y if task == "translation" else yaw)
            if window is not None:
                mask = (t >= window.t_start) & (t <= window.t_end)
                signed_w.append(float(np.mean(smoothed_rate(t, yaw)[mask])))
            for key in rows:
                if data[key] is not None:
                    rows[key].append(float(data[key]))
        out[task] = {
            "signed_mean_angular_velocity_radps": float(np.mean(signed_w)),
            "completed": statuses.count("completed"),
            "trials": len(statuses),
            **{
                key: {
                    "sim_mean": float(np.mean(v)),
                    "sim_std": float(np.std(v, ddof=1)),
                    "paper_mean": PAPER_BLIND_HHI[task][key][0],
                    "paper_std": PAPER_BLIND_HHI[task][key][1],
                }
                for key, v in rows.items()
            },
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--dyads", type=int, default=20)
    parser.add_argument("--sighted", action="store_true")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    print(json.dumps(calibrate(args.dyads, sighted=args.sighted), indent=2))


if __name__ == "__main__":
    main()
