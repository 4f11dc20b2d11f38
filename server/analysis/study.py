"""A study's analysis: per-trial metric rows from the database, and every table of the paper.

Rows are the *analysed* trials (the study's ``analysed_last_trials_per_task_type``: the paper
keeps the last 2 of each task type per controller), completed attempts only, each with its trial
key, file and checksum so that every number in a table can be traced back to its trials.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session as DBSession

from control.controllers.evic import MODES as ALGORITHM1_MODES
from control.errors import ConfigError
from control.safety import is_stop_mode
from control.tasks import make_task
from server.analysis import stats
from server.models import Participant, Session, Study, SurveyResponse, TrialAttempt
from server.protocol.bundled import bundled_toml

# The metrics of the paper's tables (avg_std, trans/rot correlations, the controllers' table).
TABLE_METRICS = ("mje", "completion_time_s", "avg_lateral_velocity", "avg_angular_velocity", "mtm")
EXTRA_METRICS = (
    "t90_s",
    "t90_mj_s",
    "avg_velocity",
    "max_velocity",
    "max_angular_velocity",
    "avg_force",
    "max_force",
    "avg_torque",
    "max_torque",
    "avg_interaction_force_x",
    "interaction_ratio",
)
TASKS = ("translation", "rotation")


def references(path: str | Path | None = None) -> dict[str, Any]:
    """Human-human reference values: the bundled ``experiments/analysis/reference_hhi.toml`` (the
    paper's blind dyads), or a file of the same form (``comanip virtual-study --study hhi``
    writes one with blind and sighted columns)."""
    if path is None:
        raw = bundled_toml("analysis", "reference_hhi", "reference")
    else:
        try:
            raw = tomllib.loads(Path(path).read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"cannot read the reference values {path}: {exc}") from None
    out: dict[str, Any] = {"source": raw.get("source", "")}
    for condition in ("blind", "sighted"):
        for task, values in (raw.get(condition) or {}).items():
            n = int(values.get("n", 0))
            out.setdefault(condition, {})[task] = {
                m: {"n": n, "mean": float(v[0]), "std": float(v[1])} for m, v in values.items() if m != "n"
            }
    return out


def completed_attempts(db: DBSession, study: Study) -> list[tuple[Participant, TrialAttempt]]:
    """Every completed scheduled attempt of the study (no practice), with its participant."""
    q = (
        select(Participant, TrialAttempt)
        .join(Session, Session.participant_id == Participant.id)
        .join(TrialAttempt, TrialAttempt.session_id == Session.id)
        .where(Participant.study_id == study.id, TrialAttempt.state == "completed", TrialAttempt.schedule_index >= 0)
        .order_by(TrialAttempt.id)
    )
    return [(p, a) for p, a in db.execute(q).all()]


def trial_rows(db: DBSession, study: Study, *, analysed_only: bool = True) -> list[dict[str, Any]]:
    rows = []
    for p, a in completed_attempts(db, study):
        if analysed_only and study.kind == "hri" and not a.spec.get("analysed"):
            continue
        metrics = a.metrics or {}
        condition = condition_of(study.kind, a.spec)  # HHI: every completed run counts
        row: dict[str, Any] = {
            "trial_key": a.trial_key,
            "participant": p.code,
            "label": a.spec.get("label"),
            "controller": a.spec.get("controller"),
            "condition": condition,
            "task": a.spec.get("simulated_as") or a.spec.get("task"),
            "direction": a.spec.get("direction"),
            "trial_file": a.trial_file,
            "checksum": a.checksum,
        }
        for m in (*TABLE_METRICS, *EXTRA_METRICS, "t_start_s", "t_end_s"):
            row[m] = metrics.get(m)
        row["not_computable"] = metrics.get("not_computable") or {}
        rows.append(row)
    return rows


def survey_rows(db: DBSession, study: Study) -> list[dict[str, Any]]:
    q = (
        select(SurveyResponse, Participant)
        .join(Participant, Participant.id == SurveyResponse.participant_id)
        .where(Participant.study_id == study.id)
        .order_by(SurveyResponse.id)
    )
    return [
        {"participant": p.code, "label": r.label or "HHI", "item": item, "answer": value}
        for r, p in db.execute(q).all()
        for item, value in r.answers.items()
    ]


def tables(
    rows: list[dict[str, Any]],
    surveys: list[dict[str, Any]],
    refs: dict[str, Any],
    *,
    labels: dict[str, str] | None = None,
    human_rows: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """Every table: avg_std, controllers versus humans with t-tests, correlations, surveys."""
    metrics = TABLE_METRICS + EXTRA_METRICS
    conditions = sorted({str(r["condition"]) for r in rows})
    humans = {c: [r for r in (human_rows or []) if r["condition"] == c] for c in ("blind", "sighted")}
    versus: list[dict[str, Any]] = []
    significance: list[dict[str, Any]] = []
    for task in TASKS:
        mine = [r for r in rows if r["task"] == task]
        for m in TABLE_METRICS:
            entry: dict[str, Any] = {"task": task, "metric": m}
            for c in conditions:
                entry[c] = stats.describe(r[m] for r in mine if r["condition"] == c)
            for human in ("blind", "sighted"):
                raw = [r[m] for r in humans[human] if r["task"] == task]
                entry[f"hhi_{human}"] = (
                    stats.describe(raw)
                    if raw
                    else (refs.get(human, {}).get(task, {}).get(m) or {"n": 0, "mean": None, "std": None})
                )
            versus.append(entry)
            for c in conditions:
                values = [r[m] for r in mine if r["condition"] == c]
                for human in ("blind", "sighted"):
                    raw = [r[m] for r in humans[human] if r["task"] == task]
                    ref = entry[f"hhi_{human}"]
                    if not ref.get("n"):
                        continue
                    test = stats.ttest(values, raw) if raw else stats.ttest_from_stats(stats.describe(values), ref)
                    significance.append({"task": task, "metric": m, "a": c, "b": f"hhi_{human}", **test})
            if len(conditions) >= 2:
                a, b = conditions[0], conditions[1]
                xa = [r[m] for r in mine if r["condition"] == a]
                xb = [r[m] for r in mine if r["condition"] == b]
                significance.append(
                    {
                        "task": task,
                        "metric": m,
                        "a": a,
                        "b": b,
                        **stats.ttest(xa, xb),
                        "ranksum": stats.ranksum(xa, xb),
                        # The within-subject test beside the paper's (which treats a participant's
                        # trials as independent): a paired t-test on participants' means.
                        "paired": stats.paired_ttest(stats.participant_means(mine, m, a, b)),
                    }
                )
    survey_labels = sorted({str(r["label"]) for r in surveys if r.get("label")})
    return {
        "conditions": conditions,
        "labels": labels or {},
        "avg_std": stats.avg_std_table(rows, metrics),
        "versus_humans": versus,
        "significance": significance,
        "correlations": {
            task: stats.correlation_matrix([r for r in rows if r["task"] == task], TABLE_METRICS) for task in TASKS
        },
        "surveys": stats.survey_statistics(surveys, survey_labels),
        "survey_labels": survey_labels,
        "references": refs.get("source", ""),
    }


def analyse(db: DBSession, study: Study, *, analysed_only: bool = True) -> dict[str, Any]:
    """The study's tables. For a human-robot study the human-human columns come from the
    human-human studies recorded in this database when they have trials, else from the
    configured references."""
    rows = trial_rows(db, study, analysed_only=analysed_only)
    labels = dict(study.definition.get("controllers") or {})
    humans: list[dict[str, Any]] = []
    if study.kind == "hri":
        for other in db.scalars(select(Study).where(Study.kind == "hhi").order_by(Study.key)):
            humans += trial_rows(db, other, analysed_only=False)
    found = tables(rows, survey_rows(db, study), references(), labels=labels, human_rows=humans or None)
    return {"study": study.key, "trials": rows, "human_trials": len(humans), "outcomes": outcomes(db, study), **found}


def reference_toml(rows: list[dict[str, Any]], source: str) -> str:
    """Blind and sighted summaries of human-human trial rows, in the reference file's form."""
    lines = [f'source = "{source}"']
    for condition in ("blind", "sighted"):
        for task in TASKS:
            mine = [r for r in rows if r["condition"] == condition and r["task"] == task]
            if not mine:
                continue
            lines.append(f"\n[{condition}.{task}]")
            lines.append(f"n = {len(mine)}")
            columns = {m: [r[m] for r in mine] for m in TABLE_METRICS}
            # The 90 % measure too (the paper withholds its own): the human-robot study's finding
            # on fine adjustments is judged against these dyads' (``after_90_s``).
            columns["after_90_s"] = [v for v in (after_90_s(r) for r in mine) if v is not None]
            for m, values in columns.items():
                d = stats.describe(values)
                if d["n"] >= 2:
                    lines.append(f"{m} = [{d['mean']!r}, {d['std']!r}]")
    return "\n".join(lines) + "\n"


def after_90_s(row: dict[str, Any]) -> float | None:
    """The paper's 90 % measure of one trial: the time its last 10 % took, from the 90 % crossing
    to the 95 % settle (``t_end_s - t_start_s - t90_s``); ``None`` where a time is missing."""
    end, start, t90 = (_number(row.get(k)) for k in ("t_end_s", "t_start_s", "t90_s"))
    if end is None or start is None or t90 is None:
        return None
    return end - start - t90


def _mean(rows: list[dict[str, Any]], key: str) -> float | None:
    values = [float(r[key]) for r in rows if isinstance(r.get(key), (int, float)) and math.isfinite(r[key])]
    return float(np.mean(values)) if values else None


def never_completed_slots(attempts: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The scheduled trials none of whose attempts completed (participant, schedule index,
    condition, task), from rows of the ``trials`` export."""
    slots: dict[tuple[str, int], dict[str, Any]] = {}
    done: set[tuple[str, int]] = set()
    for a in attempts:
        if (a.get("schedule_index") or 0) >= 0 and not a.get("practice"):
            key = (str(a["participant"]), int(a["schedule_index"]))
            slots.setdefault(
                key,
                {
                    "participant": key[0],
                    "schedule_index": key[1],
                    "condition": a["condition"],
                    "task": a.get("simulated_as") or a["task"],
                },
            )
            if a["state"] == "completed":
                done.add(key)
    return [v for k, v in slots.items() if k not in done]


def condition_of(kind: str, spec: dict[str, Any]) -> Any:
    """HRI: the controller; HHI: a blind or a sighted follower."""
    return spec.get("controller") if kind == "hri" else ("blind" if spec.get("blind") else "sighted")


def outcomes(db: DBSession, study: Study) -> dict[str, Any]:
    """:func:`outcome_summary` of a stored study: every attempt, and the trials excluded (by an
    operator, or by the study's attempt limit) whether or not they were ever tried."""
    from server.crud import participants as parts
    from server.crud import sessions as sess

    q = (
        select(Participant, Session)
        .join(Session, Session.participant_id == Participant.id)
        .where(Participant.study_id == study.id)
        .order_by(Participant.enrolment_index)
    )
    attempts: list[dict[str, Any]] = []
    excluded: list[dict[str, Any]] = []
    for p, s in db.execute(q).all():
        tried = sess.attempts(db, s)
        for a in tried:
            spec = a.spec
            metrics = a.metrics or {}
            attempts.append(
                {
                    "participant": p.code,
                    "condition": condition_of(study.kind, spec),
                    "task": spec.get("task"),
                    "direction": spec.get("direction"),
                    "simulated_as": spec.get("simulated_as"),
                }
                | {
                    "schedule_index": a.schedule_index,
                    "practice": a.schedule_index < 0,
                    "state": a.state,
                    "outcome": a.outcome,
                }
                | {
                    "sim_time_s": metrics.get("sim_time_s"),
                    "follower_mode_changes": metrics.get("follower_mode_changes"),
                }
            )
        gone = sess.exclusions(db, s, tried)
        for t in parts.schedule_of(db, s)["trials"] if gone else ():
            if t["index"] in gone:
                excluded.append(
                    {
                        "participant": p.code,
                        "schedule_index": t["index"],
                        "condition": condition_of(study.kind, t),
                        "task": t.get("simulated_as") or t.get("task"),
                        **gone[t["index"]],
                    }
                )
    return outcome_summary(attempts, trial_rows(db, study), excluded)


def _number(value: Any) -> float | None:
    """A number, or the text of one from an export; None when there is none."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        return None
    return out if math.isfinite(out) else None


def _mode_timeline(value: Any) -> list[tuple[float, str]]:
    """An attempt's ``follower_mode_changes`` ([{t, mode}], or its JSON text from an export)."""
    if isinstance(value, str):
        value = json.loads(value)
    return [(float(c["t"]), str(c["mode"])) for c in value or []]


def follower_reads(attempts: list[dict[str, Any]]) -> dict[str, Any] | None:
    """How a follower that reads Algorithm 1's intents (EVIC) read the leader over the given
    attempts (each with ``task``, ``direction``, ``sim_time_s`` and ``follower_mode_changes``): the
    share of the trials' time it spent in the task's own mode, in another motion, and stopped;
    its mode switches per attempt; and how many attempts its first motion was the task's. None
    when no attempt reports Algorithm 1's modes (NNPC, a person)."""
    shares = {"task_mode": 0.0, "other_motion": 0.0, "stopped": 0.0}
    switches, first_right, counted = 0, 0, 0
    for a in attempts:
        # The safety layer's stop (a rule, an e-stop) is a stop, as Algorithm 1's own.
        timeline = [
            (t, "stop" if is_stop_mode(m) else m)
            for t, m in _mode_timeline(a.get("follower_mode_changes"))
            if m != "waiting"
        ]
        end = _number(a.get("sim_time_s"))
        if end is None or not timeline or not all(m in ALGORITHM1_MODES for _, m in timeline):
            continue
        wanted = make_task(str(a["task"]), str(a["direction"])).algorithm1_label
        counted += 1
        switches += len(timeline) - 1
        motions = [m for _, m in timeline if m != "stop"]
        first_right += bool(motions) and motions[0] == wanted
        for (t, mode), (t_next, _) in zip(timeline, [*timeline[1:], (end, "")], strict=True):
            key = "stopped" if mode == "stop" else "task_mode" if mode == wanted else "other_motion"
            shares[key] += max(0.0, t_next - t)
    if not counted:
        return None
    total = sum(shares.values())
    return {
        "attempts": counted,
        "share_of_time": {k: v / total if total > 0 else None for k, v in shares.items()},
        "switches_per_attempt": switches / counted,
        "first_motion_right": first_right,
    }


def outcome_summary(
    attempts: list[dict[str, Any]], rows: list[dict[str, Any]], excluded: list[dict[str, Any]] | None = None
) -> dict[str, Any]:
    """Per controller (or human condition) and task type: every attempt's outcome (completed,
    timed out, aborted, marked invalid), the scheduled trials excluded (``excluded``: their
    condition and task) and those never completed, and beside them the means of the analysed
    trials, and (``follower_reads``) how an Algorithm 1 follower read the leader in all of them.
    ``attempts`` are rows of the ``trials`` export, with ``sim_time_s`` and
    ``follower_mode_changes`` of the ``metrics`` export where known."""
    excluded = excluded or []
    summary: dict[str, Any] = {}
    for condition in sorted({str(a["condition"]) for a in [*attempts, *excluded]}):
        summary[condition] = {}
        for task in TASKS:
            mine = [
                a for a in attempts if str(a["condition"]) == condition and (a.get("simulated_as") or a["task"]) == task
            ]
            scheduled = [a for a in mine if (a.get("schedule_index") or 0) >= 0 and not a.get("practice")]
            practice = [a for a in mine if a not in scheduled]
            analysed = [r for r in rows if r["condition"] == condition and r["task"] == task]
            slots: dict[tuple[str, int], list[dict[str, Any]]] = {}
            for a in scheduled:
                slots.setdefault((str(a["participant"]), int(a["schedule_index"])), []).append(a)
            never = sum(1 for tried in slots.values() if not any(a["state"] == "completed" for a in tried))
            done = [a for a in scheduled if a["state"] == "completed"]
            timeout = [a for a in scheduled if a.get("outcome") == "timeout"]
            invalid = [a for a in scheduled if a["state"] == "invalid"]
            aborted = [a for a in scheduled if a["state"] == "aborted" and a.get("outcome") != "timeout"]
            span = [v for v in (after_90_s(r) for r in analysed) if v is not None]
            summary[condition][task] = {
                "attempts": len(scheduled),
                "completed": len(done),
                "timed_out": len(timeout),
                "aborted": len(aborted),
                "invalid": len(invalid),
                "excluded": sum(1 for e in excluded if str(e["condition"]) == condition and e["task"] == task),
                "failed_share": (len(scheduled) - len(done)) / len(scheduled) if scheduled else None,
                "scheduled_trials": len(slots),
                "never_completed": never,
                "practice_attempts": len(practice),
                "practice_completed": sum(1 for a in practice if a["state"] == "completed"),
                "analysed_trials": len(analysed),
                "analysed_directions": sorted({str(r.get("direction")) for r in analysed}),
                "completion_time_s": _mean(analysed, "completion_time_s"),
                "mje": _mean(analysed, "mje"),
                "mtm": _mean(analysed, "mtm"),
                "t90_s": _mean(analysed, "t90_s"),
                "t90_mj_s": _mean(analysed, "t90_mj_s"),
                # The paper's 90 % measure: the time the last 10 % (to the 95 % settle) took.
                "after_90_s": float(np.mean(span)) if span else None,
                # How an Algorithm 1 follower (EVIC) read the leader in every attempt, failed ones too.
                "follower_reads": follower_reads(scheduled),
            }
    return summary
