"""What the console shows of a study: counterbalancing balance and a results summary.

The summary uses the analysed trials only (the study's ``analysed_last_trials_per_task_type``:
the paper keeps the last 2 of each task type per controller) and the metrics stored with each
completed attempt (the paper's, :mod:`server.analysis.metrics`, computed from the trial file
when it ends). The statistics and the report are :mod:`server.analysis.study`'s.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session as DBSession

from server.analysis.study import completed_attempts, outcomes
from server.crud import participants as parts
from server.models import Participant, Session, Study, TrialAttempt

RESULT_METRICS = (
    "completion_time_s",
    "mje",
    "mtm",
    "avg_lateral_velocity",
    "avg_angular_velocity",
    "final_position_error_m",
)


def _leads(db: DBSession, study: Study) -> list[tuple[Participant, Session]]:
    q = (
        select(Participant, Session)
        .join(Session, Session.participant_id == Participant.id)
        .where(Participant.study_id == study.id)
        .order_by(Participant.enrolment_index)
    )
    return [(p, s) for p, s in db.execute(q).all()]


def balance(db: DBSession, study: Study) -> dict[str, Any]:
    """How many enrolled sessions fall in each counterbalancing cell (order of controllers and
    of task types for HRI; leader and sighted/blind order for HHI)."""
    cells: Counter[str] = Counter()
    competency: Counter[str] = Counter()
    for _, s in _leads(db, study):
        schedule = parts.schedule_of(db, s)
        if study.kind == "hri":
            cells[f"{'-'.join(schedule['controller_order'])} / {'-'.join(schedule['task_order'])}"] += 1
            competency["-".join(schedule["competency_order"])] += 1
        else:
            cells[f"leader: {schedule['leader']}"] += 1
    counts = list(cells.values())
    return {
        "cells": dict(sorted(cells.items())),
        "competency": dict(sorted(competency.items())),
        "sessions": sum(counts),
        "spread": (max(counts) - min(counts)) if counts else 0,
    }


def _analysed(db: DBSession, study: Study) -> list[tuple[Participant, TrialAttempt]]:
    return [(p, a) for p, a in completed_attempts(db, study) if a.spec.get("analysed") and a.metrics]


def _stats(values: list[float]) -> dict[str, Any]:
    n = len(values)
    if n == 0:
        return {"n": 0, "mean": None, "std": None}
    mean = sum(values) / n
    std = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1)) if n > 1 else 0.0
    return {"n": n, "mean": mean, "std": std}


def _group(rows: list[tuple[Participant, TrialAttempt]], by_participant: bool) -> list[dict[str, Any]]:
    groups: dict[tuple[str, ...], list[TrialAttempt]] = {}
    for p, a in rows:
        key = (str(a.spec.get("label")), str(a.spec.get("controller")), str(a.spec.get("task")))
        groups.setdefault((p.code, *key) if by_participant else key, []).append(a)
    names = ("participant", "label", "controller", "task") if by_participant else ("label", "controller", "task")
    out = []
    for k, attempts in sorted(groups.items()):
        entry: dict[str, Any] = dict(zip(names, k, strict=True))
        for metric in RESULT_METRICS:
            raw = [(a.metrics or {}).get(metric) for a in attempts]
            values = [float(v) for v in raw if isinstance(v, (int, float)) and math.isfinite(v)]
            entry[metric] = _stats(values)
        entry["trials"] = len(attempts)
        out.append(entry)
    return out


def summary(db: DBSession, study: Study) -> dict[str, Any]:
    """Per participant and per controller (x task type): mean and std of the stored metrics; and
    beside them, per condition and task type, what became of every attempt (``outcomes``:
    completed, timed out, aborted, invalid; trials excluded and never completed)."""
    rows = _analysed(db, study)
    return {
        "metrics": list(RESULT_METRICS),
        "per_participant": _group(rows, by_participant=True),
        "study": _group(rows, by_participant=False),
        "outcomes": outcomes(db, study),
    }
