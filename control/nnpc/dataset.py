"""Human-human training data from the lab's simulated dyads (the paper's HHI study, in simulation).

    comanip nnpc dataset --out data/nnpc --steps 2500000 --workers 2

Each dyad (a leader and a follower drawn from the dyad's seed) carries the board through the
planar tasks, both directions, blind and sighted. Every trial becomes one sequence: the board
twist (vx, vy, vz, wx, wy, wz in the board frame) at the motion-capture rate of 200 Hz, computed
exactly as the NNPC controller computes it at run time (numerical differentiation of the
motion-capture pose and a 2nd-order low-pass), and the leader's two F/T sensors at 100 Hz.

Files: one ``dyad_NNNN.npz`` per dyad (``twist_K``, ``t_K``, ``wrench_K``, ``wrench_t_K`` per
trial ``K``) and ``manifest.json`` listing every sequence with its dyad, seeds, participant
parameters, task and split. The split is by dyad (75 % train, 25 % validation, as the paper's
proportions), so validation measures generalisation to new dyads.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from control.config import LabConfig
from control.estimation.estimator import Estimator
from control.humans.params import ParticipantParams
from control.trial import run_sim_trial
from control.types import BaseTwist, Observation
from control.validate import integer, positive

DATASET_VERSION = 1
TRIALS = [
    (task, direction, sighted)
    for sighted in (False, True)
    for task, dirs in (("translation", ("left", "right")), ("rotation", ("cw", "ccw")))
    for direction in dirs
]
STEPS_PER_TRIAL_ESTIMATE = 2000
VALIDATION_FRACTION = 0.25


def twist_from_mocap(poses: list[Any], config: LabConfig) -> tuple[np.ndarray, np.ndarray]:
    """The run-time estimator's twist for every motion-capture sample of a trial."""
    est = Estimator(config.board, config.sensors)
    times, rows = [], []
    for pose in poses:
        obs = Observation(
            t=pose.t,
            ft={},
            sensor_positions_b={},
            pose=pose,
            joints=None,
            base_twist=BaseTwist(),
            base_pose_world=np.zeros(3),
        )
        estimate = est.update(obs)
        times.append(pose.t)
        rows.append(estimate.twist.copy())
    return np.array(times), np.array(rows, dtype=np.float32)


def _dyad(args: tuple[int, int, str, list[tuple[str, str, bool]]]) -> dict[str, Any]:
    dyad, seed, out, trials = args
    rng = np.random.default_rng([seed, dyad])
    leader = ParticipantParams.sample(rng)
    follower = ParticipantParams.sample(rng)
    config = LabConfig()
    arrays: dict[str, np.ndarray] = {}
    sequences = []
    for k, (task, direction, sighted) in enumerate(trials):
        trial_seed = int(rng.integers(2**31))
        captured: dict[str, Any] = {}
        result = run_sim_trial(
            task,
            direction,
            seed=trial_seed,
            sighted=sighted,
            leader_params=leader,
            follower_params=follower,
            capture=captured,
        )
        t, twist = twist_from_mocap(captured["mocap"], config)
        ft = captured["ft"]
        wrench_t = np.array([s.t for s in ft["left"]])
        wrench = np.array(
            [
                np.concatenate([a.force_n, a.torque_nm, b.force_n, b.torque_nm])
                for a, b in zip(ft["left"], ft["right"], strict=False)
            ],
            dtype=np.float32,
        )
        arrays[f"twist_{k}"] = twist
        arrays[f"t_{k}"] = t
        arrays[f"wrench_{k}"] = wrench.reshape(-1, 12)
        arrays[f"wrench_t_{k}"] = wrench_t[: len(wrench)]
        sequences.append(
            {
                "dyad": dyad,
                "trial": k,
                "task": task,
                "direction": direction,
                "follower": "sighted" if sighted else "blind",
                "seed": trial_seed,
                "steps": len(twist),
                "status": result.status,
                "completion_time_s": result.completion_time_s,
            }
        )
    name = f"dyad_{dyad:04d}.npz"
    np.savez_compressed(Path(out) / name, **arrays)  # type: ignore[arg-type]
    return {"dyad": dyad, "file": name, "leader": asdict(leader), "follower": asdict(follower), "sequences": sequences}


def generate_dataset(
    out: str | Path, steps: int, *, seed: int = 0, workers: int = 1, trials: list[tuple[str, str, bool]] | None = None
) -> dict[str, Any]:
    """Simulate dyads until about ``steps`` twist samples exist; write the files and the manifest.
    ``trials``: each dyad's (task, direction, sighted) trials, a subset of :data:`TRIALS` (all of
    them by default: the paper's planar tasks both ways, blind and sighted)."""
    integer("steps", steps)
    positive("steps", steps)
    integer("workers", workers)
    positive("workers", workers)
    chosen = list(TRIALS) if trials is None else [(str(t), str(d), bool(s)) for t, d, s in trials]
    unknown = [t for t in chosen if t not in TRIALS]
    if not chosen or unknown:
        raise ValueError(f"trials must be a non-empty subset of {TRIALS}, got {unknown or 'none'}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    per_dyad = STEPS_PER_TRIAL_ESTIMATE * len(chosen)
    dyads = max(4, int(np.ceil(steps / per_dyad)))
    jobs = [(d, seed, str(out), chosen) for d in range(dyads)]
    if workers > 1:
        with get_context("spawn").Pool(workers) as pool:
            records = pool.map(_dyad, jobs)
    else:
        records = [_dyad(j) for j in jobs]
    rng = np.random.default_rng([seed, 7919])
    order = rng.permutation(dyads)
    n_val = max(1, round(VALIDATION_FRACTION * dyads))
    validation = set(order[:n_val].tolist())
    for record in records:
        record["split"] = "validation" if record["dyad"] in validation else "train"
    total = sum(s["steps"] for r in records for s in r["sequences"])
    manifest = {
        "version": DATASET_VERSION,
        "seed": seed,
        "rate_hz": LabConfig().sensors.mocap_rate_hz,
        "channels": ["vx", "vy", "vz", "wx", "wy", "wz"],
        "frame": "board",
        "steps": total,
        "dyads": records,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return {"out": str(out), "dyads": dyads, "steps": total, "validation_dyads": sorted(validation)}


def load_sequences(root: str | Path, split: str) -> list[np.ndarray]:
    """All twist sequences of one split (``train`` or ``validation``), float32 (N, 6) each."""
    root = Path(root)
    manifest = json.loads((root / "manifest.json").read_text())
    if manifest.get("version") != DATASET_VERSION:
        raise ValueError(f"dataset {root} has version {manifest.get('version')}, expected {DATASET_VERSION}")
    out: list[np.ndarray] = []
    for record in manifest["dyads"]:
        if record["split"] != split:
            continue
        with np.load(root / record["file"]) as data:
            out.extend(np.asarray(data[f"twist_{s['trial']}"], dtype=np.float32) for s in record["sequences"])
    return out
