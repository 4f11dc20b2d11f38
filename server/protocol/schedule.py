"""Counterbalanced, deterministic schedules, generated once at enrolment.

Human-robot study: the two controller orders and the two task-type orders make four
combinations; participants are enrolled in blocks of four, and each block uses all four in an
order drawn from ``(study seed, block number)``. So the schedule of enrolment index ``i`` depends
only on the seed and ``i``, and after every complete block each order appears equally often.

Human-human study: per dyad (``(seed, dyad index)``), a coin flip for the leader, and the tasks'
runs, half of each task's runs blind, in a random order, with a random direction for the planar
tasks the lab can simulate.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

from server.protocol.studies import PLANAR_DIRECTIONS, HHIStudy, HRIStudy, TaskType

SCHEDULE_VERSION = 1


def hri_combinations(study: HRIStudy) -> list[tuple[tuple[str, ...], tuple[str, ...]]]:
    labels = study.labels
    kinds = [t.name for t in study.task_types]
    return [(tuple(c), tuple(k)) for c in itertools.permutations(labels) for k in itertools.permutations(kinds)]


def hri_schedule(study: HRIStudy, index: int) -> dict[str, Any]:
    """The schedule of the participant enrolled ``index``-th (0-based)."""
    if index < 0:
        raise ValueError(f"enrolment index must be >= 0, got {index}")
    combos = hri_combinations(study)
    block, position = divmod(index, len(combos))
    order = np.random.default_rng([study.seed, block]).permutation(len(combos))
    controller_order, task_order = combos[int(order[position])]
    tasks: dict[str, TaskType] = {t.name: t for t in study.task_types}
    trials = []
    for block_no, label in enumerate(controller_order, start=1):
        for kind in task_order:
            t = tasks[kind]
            runs = t.runs()
            for k, (direction, repetition) in enumerate(runs):
                trials.append(
                    {
                        "block": block_no,
                        "label": label,
                        "controller": study.controllers[label],
                        "task": kind,
                        "direction": direction,
                        "repetition": repetition,
                        "timeout_s": t.timeout_s,
                        "analysed": k >= len(runs) - study.analysed_last_trials_per_task_type,
                    }
                )
    for n, trial in enumerate(trials):
        trial["index"] = n
    return {
        "version": SCHEDULE_VERSION,
        "kind": "hri",
        "enrolment_index": index,
        "counterbalance_block": block,
        "controller_order": list(controller_order),
        "task_order": list(task_order),
        "competency_order": list(controller_order),
        "trials": trials,
    }


def hhi_schedule(study: HHIStudy, index: int) -> dict[str, Any]:
    """The schedule of the dyad enrolled ``index``-th (0-based)."""
    if index < 0:
        raise ValueError(f"enrolment index must be >= 0, got {index}")
    rng = np.random.default_rng([study.seed, 1_000_003, index])
    leader = "participant_1" if (not study.leader_by_coin_flip or rng.uniform() < 0.5) else "participant_2"
    runs = []
    blind_per_task = round(study.runs_per_task * study.blind_fraction)
    for task in study.tasks:
        flags = [True] * blind_per_task + [False] * (study.runs_per_task - blind_per_task)
        for blind in flags:
            direction = None
            if task.simulated_as is not None:
                options = PLANAR_DIRECTIONS[task.simulated_as]
                direction = options[int(rng.integers(len(options)))]
            runs.append(
                {
                    "task_number": task.number,
                    "task": task.name,
                    "simulated_as": task.simulated_as,
                    "direction": direction,
                    "blind": blind,
                }
            )
    order = rng.permutation(len(runs))
    trials = [dict(runs[int(i)], index=n) for n, i in enumerate(order)]
    return {"version": SCHEDULE_VERSION, "kind": "hhi", "enrolment_index": index, "leader": leader, "trials": trials}


def make_schedule(study: HRIStudy | HHIStudy, index: int) -> dict[str, Any]:
    return hri_schedule(study, index) if isinstance(study, HRIStudy) else hhi_schedule(study, index)
