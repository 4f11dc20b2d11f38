"""``comanip bench study``: a whole virtual study, timed, with where its CPU went.

The study runs as ``comanip virtual-study`` runs it (each worker a real server with its own
control process; the virtual participants here, through the REST API). Each trial's control
process reports its CPU by part with the trial's end (``metrics["cpu_s"]``: the controller and
safety layer, the simulated people, the physics without them, the recorder, the telemetry, and
the whole process), and the server adds the time its trial-end metrics took. What is left is
measured from the processes: the servers' and control processes' own CPU beyond their trials
(HTTP, the database, supervision, starting) from ``getrusage`` of the finished children, and
this process's (the participants' scripts, the HTTP client, the pooled analysis and report).

The anchor, in the same run: the study's simulated seconds at the cost of ``bench sim``'s
lab-matched bare-pybullet anchor (the same world and pybullet calls a tick, no project Python):
what the study's physics alone would cost. ``cpu_vs_anchor`` is the study's CPU as its multiple.
"""

from __future__ import annotations

import json
import resource
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from control.errors import ComanipError

# The control process's parts, as each trial reports them (result["cpu_s"]), and their names here.
PARTS = {
    "physics": "physics",
    "people": "people",
    "controller": "controllers",
    "recorder": "recorder",
    "telemetry": "telemetry",
}


def _cpu(usage: resource.struct_rusage) -> float:
    return float(usage.ru_utime + usage.ru_stime)


def bench_study(
    participants: int = 16,
    workers: int = 2,
    seed: int = 1,
    *,
    trials: int | None = None,
    max_attempts: int | None = None,
    out: str | None = None,
    anchor_seconds: float = 4.0,
) -> dict[str, Any]:
    """Run a virtual study of ``participants`` on ``workers`` and report its wall time, trials
    per second, CPU per trial (every attempt counts as a trial, failed ones and the competency
    practice too) and the split, with the bare-pybullet anchor measured here."""
    from control.bench import bare_pybullet_anchor, machine
    from control.config import LabConfig
    from experiments.virtual_study import MAX_ATTEMPTS, run_virtual_study

    if anchor_seconds <= 0:
        raise ComanipError("--anchor-seconds must be > 0")
    root = Path(out) if out else Path(tempfile.mkdtemp(prefix="comanip-bench-study-"))
    self0, children0 = (
        _cpu(resource.getrusage(resource.RUSAGE_SELF)),
        _cpu(resource.getrusage(resource.RUSAGE_CHILDREN)),
    )
    t0 = time.perf_counter()
    try:
        study = run_virtual_study(
            participants, seed, workers, out=root, trials=trials, max_attempts=max_attempts or MAX_ATTEMPTS
        )
        wall = time.perf_counter() - t0
        self_cpu = _cpu(resource.getrusage(resource.RUSAGE_SELF)) - self0
        children_cpu = _cpu(resource.getrusage(resource.RUSAGE_CHILDREN)) - children0
        records = _records(root)
    finally:
        if not out:
            shutil.rmtree(root, ignore_errors=True)
    totals: dict[str, float] = {}
    for record in records:
        for part, seconds in (record["participant"].get("cpu_s") or {}).items():
            totals[part] = totals.get(part, 0.0) + float(seconds)
    trials = int(totals.get("attempts", 0))  # every attempt, failed ones and the practice included
    sim_seconds = totals.get("sim_time", 0.0)
    in_trials = totals.get("process", 0.0)
    split = {name: totals.get(part, 0.0) for part, name in PARTS.items()}
    split["control_process_other"] = max(
        0.0, in_trials - sum(split.values())
    )  # its threads: the recorder's writer, the channel
    split["metrics"] = totals.get("metrics", 0.0)  # the servers' trial-end metrics
    split["http_and_server"] = max(
        0.0, children_cpu - in_trials - split["metrics"]
    )  # HTTP, database, supervision, start-up
    split["participants_and_report"] = self_cpu
    total_cpu = children_cpu + self_cpu
    cfg = LabConfig()
    anchor = bare_pybullet_anchor(round(anchor_seconds / cfg.physics.dt_s), cfg, seed=seed)
    anchor_cpu = sim_seconds / cfg.physics.dt_s * anchor["cpu_tick_cost_us"] * 1e-6
    return {
        "benchmark": "study",
        "participants": participants,
        "workers": workers,
        "seed": seed,
        "trials_per_session": trials,
        "max_attempts": max_attempts or MAX_ATTEMPTS,
        "wall_s": wall,
        "trials": trials,
        "trials_per_s": trials / wall if wall > 0 else 0.0,
        "sim_seconds": sim_seconds,
        "cpu_s": total_cpu,
        "cpu_per_trial_s": total_cpu / trials if trials else None,
        "cpu_split_s": {k: round(v, 3) for k, v in split.items()},
        "cpu_split_share": {k: round(v / total_cpu, 4) for k, v in split.items()} if total_cpu > 0 else {},
        "anchor": {
            **anchor,
            "what": "the study's simulated seconds at bench sim's bare-pybullet anchor: its physics with no project "
            "Python",
            "cpu_s": anchor_cpu,
        },
        "cpu_vs_anchor": total_cpu / anchor_cpu if anchor_cpu > 0 else None,
        "per_controller": study["per_controller"],
        "study_time_s": study["time_s"],
        "machine": machine(),
    }


def _records(root: Path) -> list[dict[str, Any]]:
    from experiments.virtual_study import RECORDS

    return [json.loads(f.read_text()) for f in sorted((root / RECORDS).glob("*.json"))]
