"""Export tables of a study: participants (personal data only when asked), trials, metrics,
surveys and the audit log, as rows; written as CSV or Parquet by :func:`write`.

Every table has an explicit schema (:data:`SCHEMAS`): the same columns in the same order in CSV,
Parquet and JSON whatever the rows (an empty table still has its header), units in the column
names (``_s``, ``_m``, ``_mps``, ``_nm`` ...), each metric once, times in ISO 8601 with their UTC
offset, and trial files relative to the data directory. :func:`write` puts the schema beside the
tables (``<study>_schema.json``: each column's type, unit and meaning)."""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session as DBSession

from server.core.times import utc_iso
from server.crud.errors import Invalid
from server.models import AuditEntry, Consent, Demographics, Participant, Session, Study, SurveyResponse, TrialAttempt

TABLES = ("participants", "trials", "metrics", "surveys", "audit")
FORMATS = ("csv", "parquet", "json")


@dataclass(frozen=True)
class Col:
    """One exported column: its name, type (string, int, float, bool, time, json), unit, meaning."""

    name: str
    type: str = "string"
    unit: str | None = None
    about: str = ""


_PARTICIPANT = (
    Col("participant", about="pseudonymous code"),
    Col("enrolment_index", "int"),
    Col("member", "int", about="0 alone; 1 or 2 in a dyad"),
    Col("dyad_id", "int"),
    Col("enrolled_at", "time"),
    Col("session_state"),
)
_PERSONAL = (
    Col("age", "int", "years"),
    Col("gender"),
    Col("handedness"),
    Col("field_of_study"),
    Col("robot_familiarity", "int", "1-5"),
    Col("consent_version"),
    Col("consent_at", "time"),
)
_ATTEMPT = (Col("trial_key"), Col("participant"), Col("controller"), Col("task"), Col("direction"), Col("state"))
# (export column, the metric's key, unit, meaning): the paper's metrics of the recorded file, then
# what the control process reported that the file's analysis does not give.
METRIC_COLUMNS: tuple[tuple[Col, str], ...] = (
    (Col("completion_time_s", "float", "s", "the paper's completion time (motion start to end)"), "completion_time_s"),
    (Col("t_start_s", "float", "s", "motion start in the trial"), "t_start_s"),
    (Col("t_end_s", "float", "s", "motion end in the trial"), "t_end_s"),
    (Col("t90_s", "float", "s", "time to 90 % of the task's displacement"), "t90_s"),
    (Col("t90_mj_s", "float", "s", "the minimum-jerk trajectory's time to 90 %"), "t90_mj_s"),
    (
        Col(
            "mje_m_samples",
            "float",
            "m·samples (rad·samples for a rotation)",
            "minimum-jerk error, summed over 200 Hz samples",
        ),
        "mje",
    ),
    (Col("mje_mean_m", "float", "m (rad for a rotation)", "minimum-jerk error per sample"), "mje_mean"),
    (
        Col("mje_signed_m_samples", "float", "m·samples (rad·samples for a rotation)", "signed minimum-jerk error"),
        "mje_signed",
    ),
    (
        Col(
            "mtm_nm2_per_s2",
            "float",
            "(N·m/s)^2 summed over 200 Hz samples",
            "mean torque magnitude change (the paper's MTM)",
        ),
        "mtm",
    ),
    (Col("avg_velocity_mps", "float", "m/s"), "avg_velocity"),
    (Col("max_velocity_mps", "float", "m/s"), "max_velocity"),
    (Col("avg_lateral_velocity_mps", "float", "m/s"), "avg_lateral_velocity"),
    (Col("avg_angular_velocity_radps", "float", "rad/s"), "avg_angular_velocity"),
    (Col("max_angular_velocity_radps", "float", "rad/s"), "max_angular_velocity"),
    (Col("avg_force_n", "float", "N"), "avg_force"),
    (Col("max_force_n", "float", "N"), "max_force"),
    (Col("avg_torque_nm", "float", "N·m"), "avg_torque"),
    (Col("max_torque_nm", "float", "N·m"), "max_torque"),
    (
        Col("avg_interaction_force_x_n", "float", "N", "mean interaction force along the board"),
        "avg_interaction_force_x",
    ),
    (Col("interaction_ratio", "float", "1"), "interaction_ratio"),
    (
        Col("final_position_error_m", "float", "m", "board centre to goal at the end (control process)"),
        "final_position_error_m",
    ),
    (
        Col("final_angle_error_rad", "float", "rad", "board heading to goal at the end (control process)"),
        "final_angle_error_rad",
    ),
    (Col("done_time_s", "float", "s", "when the leader said done (control process)"), "done_time_s"),
    (Col("sim_time_s", "float", "s", "the trial's length in its own clock (control process)"), "sim_time_s"),
    (Col("realtime", "bool", about="paced in real time (control process)"), "realtime"),
    (Col("wall_time_s", "float", "s", "the trial's length in wall time (control process)"), "wall_time_s"),
    (
        Col("real_time_factor", "float", "1", "sim_time_s over wall_time_s: below 1, slower than real time"),
        "real_time_factor",
    ),
    (Col("deadline_misses", "int", "count", "ticks that started late (real time)"), "deadline_misses"),
    (Col("leader_corrections", "int", "count"), "leader_corrections"),
    (Col("follower_mode_changes", "json", about="[{t (s), mode}] of the follower"), "follower_mode_changes"),
    (Col("samples", "json", about="samples recorded per channel"), "samples"),
    (Col("not_computable", "json", about="the metrics the recording could not give, and why"), "not_computable"),
)
# What the control process also reports under another name, given once (the file's value first).
_SAME_METRIC = {
    "avg_lateral_velocity": "avg_lateral_velocity_mps",
    "avg_angular_velocity": "avg_angular_velocity_radps",
}
_NOT_METRICS = {"task", "direction", "status", "controller", "units"}
SCHEMAS: dict[str, tuple[Col, ...]] = {
    "participants": _PARTICIPANT,
    "trials": (
        Col("trial_key"),
        Col("site", about="the server (lab) that ran it: COMANIP_SITE"),
        Col("participant"),
        Col("schedule_index", "int", about="negative: competency practice"),
        Col("attempt", "int"),
        Col("practice", "bool"),
        Col("block", "int"),
        Col("label", about="the blinded label (A/B)"),
        Col("controller"),
        Col("condition"),
        Col("task"),
        Col("simulated_as"),
        Col("direction"),
        Col("analysed", "bool", about="one of the analysed trials, and completed"),
        Col("state"),
        Col("outcome"),
        Col("reason"),
        Col("trial_file", about="relative to the data directory"),
        Col("checksum", about="SHA-256 of the trial file"),
        Col("started_at", "time"),
        Col("ended_at", "time"),
    ),
    "metrics": (
        *_ATTEMPT,
        *(c for c, _ in METRIC_COLUMNS),
        Col("other_json", "json", about="anything else the trial reported"),
    ),
    "surveys": (
        Col("participant"),
        Col("survey_index", "int"),
        Col("label"),
        Col("instrument"),
        Col("item"),
        Col("answer", "int", about="on the instrument's scale"),
        Col("scored", "float", about="as scored (reverse-keyed items turned)"),
        Col("submitted_at", "time"),
    ),
    "audit": (
        Col("id", "int"),
        Col("at", "time"),
        Col("actor"),
        Col("action"),
        Col("entity"),
        Col("entity_id", "int"),
        Col("before", "json"),
        Col("after", "json"),
        Col("hash", about="SHA-256 chained to the row before (comanip audit verify)"),
    ),
}


def schema(name: str, *, personal: bool = False) -> tuple[Col, ...]:
    cols = SCHEMAS[name]
    return (*cols, *_PERSONAL) if personal and name == "participants" else cols


def _iso(value: Any) -> Any:
    """A time with its offset (SQLite gives times back without one: they are UTC)."""
    return utc_iso(value) if isinstance(value, datetime) else value


def _json(value: Any) -> str | None:
    return None if value is None else json.dumps(value, sort_keys=True)


def _relative(path: str | None, data_dir: Path | None) -> str | None:
    if not path or data_dir is None:
        return path
    try:
        return str(Path(path).resolve().relative_to(data_dir.resolve()))
    except ValueError:
        return path  # outside the data directory (a hardware lab's own disk): as recorded


def participants(db: DBSession, study: Study, *, personal: bool = False) -> list[dict[str, Any]]:
    rows = []
    for p in db.scalars(
        select(Participant)
        .where(Participant.study_id == study.id)
        .order_by(Participant.enrolment_index, Participant.member)
    ):
        row: dict[str, Any] = {
            "participant": p.code,
            "enrolment_index": p.enrolment_index,
            "member": p.member,
            "dyad_id": p.dyad_id,
            "enrolled_at": _iso(p.created_at),
        }
        session = db.scalar(select(Session).where(Session.participant_id == p.id))
        row["session_state"] = session.state if session else None
        if personal:
            d = db.get(Demographics, p.id)
            c = db.scalar(select(Consent).where(Consent.participant_id == p.id))
            row.update(
                {
                    "age": d.age if d else None,
                    "gender": d.gender if d else None,
                    "handedness": d.handedness if d else None,
                    "field_of_study": d.field_of_study if d else None,
                    "robot_familiarity": d.robot_familiarity if d else None,
                    "consent_version": c.version if c else None,
                    "consent_at": _iso(c.given_at) if c else None,
                }
            )
        rows.append(row)
    return rows


def _attempts(db: DBSession, study: Study) -> list[tuple[TrialAttempt, Participant]]:
    q = (
        select(TrialAttempt, Participant)
        .join(Session, Session.id == TrialAttempt.session_id)
        .join(Participant, Participant.id == Session.participant_id)
        .where(Participant.study_id == study.id)
        .order_by(TrialAttempt.id)
    )
    return [(a, p) for a, p in db.execute(q).all()]


def trials(db: DBSession, study: Study, data_dir: Path | None = None) -> list[dict[str, Any]]:
    rows = []
    for a, p in _attempts(db, study):
        s = a.spec
        rows.append(
            {
                "trial_key": a.trial_key,
                "site": a.site,
                "participant": p.code,
                "schedule_index": a.schedule_index,
                "attempt": a.attempt,
                "practice": bool(s.get("practice", False)),
                "block": s.get("block"),
                "label": s.get("label"),
                "controller": s.get("controller"),
                "condition": s.get("controller") if study.kind == "hri" else ("blind" if s.get("blind") else "sighted"),
                "task": s.get("task"),
                "simulated_as": s.get("simulated_as"),
                "direction": s.get("direction"),
                "analysed": bool(s.get("analysed", False)) and a.state == "completed",
                "state": a.state,
                "outcome": a.outcome,
                "reason": a.reason,
                "trial_file": _relative(a.trial_file, data_dir),
                "checksum": a.checksum,
                "started_at": _iso(a.started_at),
                "ended_at": _iso(a.ended_at),
            }
        )
    return rows


def metrics(db: DBSession, study: Study) -> list[dict[str, Any]]:
    rows = []
    for a, p in _attempts(db, study):
        if not a.metrics:
            continue
        row: dict[str, Any] = {
            "trial_key": a.trial_key,
            "participant": p.code,
            "controller": a.spec.get("controller"),
            "task": a.spec.get("task"),
            "direction": a.spec.get("direction"),
            "state": a.state,
        }
        values = dict(a.metrics)
        for key, alias in _SAME_METRIC.items():
            if values.get(key) is None:
                values[key] = values.get(alias)
            values.pop(alias, None)
        for col, key in METRIC_COLUMNS:
            value = values.pop(key, None)
            row[col.name] = _json(value) if col.type == "json" else value
        other = {k: v for k, v in values.items() if k not in _NOT_METRICS}
        row["other_json"] = _json(other) if other else None
        rows.append(row)
    return rows


def surveys(db: DBSession, study: Study) -> list[dict[str, Any]]:
    rows = []
    q = (
        select(SurveyResponse, Participant)
        .join(Participant, Participant.id == SurveyResponse.participant_id)
        .where(Participant.study_id == study.id)
        .order_by(SurveyResponse.id)
    )
    for r, p in db.execute(q).all():
        for item, value in r.answers.items():
            rows.append(
                {
                    "participant": p.code,
                    "survey_index": r.survey_index,
                    "label": r.label,
                    "instrument": r.instrument,
                    "item": item,
                    "answer": value,
                    "scored": r.scores.get("scored", {}).get(item),
                    "submitted_at": _iso(r.submitted_at),
                }
            )
    return rows


def audit(db: DBSession, study: Study) -> list[dict[str, Any]]:
    # The log is global (operators, the control process); exported whole.
    return [
        {
            "id": e.id,
            "at": _iso(e.at),
            "actor": e.actor,
            "action": e.action,
            "entity": e.entity,
            "entity_id": e.entity_id,
            "before": _json(e.before),
            "after": _json(e.after),
            "hash": e.hash,
        }
        for e in db.scalars(select(AuditEntry).order_by(AuditEntry.id))
    ]


def table(
    db: DBSession, study: Study, name: str, *, personal: bool = False, data_dir: Path | None = None
) -> list[dict[str, Any]]:
    """The rows of table ``name``, each with exactly its schema's columns, in order."""
    makers: dict[str, Callable[[], list[dict[str, Any]]]] = {
        "participants": lambda: participants(db, study, personal=personal),
        "trials": lambda: trials(db, study, data_dir),
        "metrics": lambda: metrics(db, study),
        "surveys": lambda: surveys(db, study),
        "audit": lambda: audit(db, study),
    }
    if name not in makers:
        raise Invalid(f"unknown export table {name!r}; one of: {', '.join(TABLES)}")
    names = [c.name for c in schema(name, personal=personal)]
    return [{k: row.get(k) for k in names} for row in makers[name]()]


FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def csv_row(row: dict[str, Any]) -> dict[str, Any]:
    """A row a spreadsheet opens as data: a text cell that starts like a formula (``=``, ``+``,
    ``-``, ``@``, tab, carriage return) is prefixed with ``'`` (numbers are left as they are)."""
    return {k: "'" + v if isinstance(v, str) and v.startswith(FORMULA_STARTS) else v for k, v in row.items()}


def to_csv(rows: list[dict[str, Any]], path_or_stream: Any, columns: tuple[Col, ...]) -> None:
    writer = csv.DictWriter(path_or_stream, fieldnames=[c.name for c in columns], extrasaction="ignore")
    writer.writeheader()
    writer.writerows(csv_row(r) for r in rows)


_ARROW_TYPES = {
    "string": "string",
    "json": "string",
    "time": "string",
    "int": "int64",
    "float": "float64",
    "bool": "bool_",
}


def to_parquet(rows: list[dict[str, Any]], path: Path, columns: tuple[Col, ...]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    fields = [
        pa.field(c.name, getattr(pa, _ARROW_TYPES[c.type])(), metadata={"unit": c.unit or "", "about": c.about})
        for c in columns
    ]
    cast: dict[str, Callable[[Any], Any]] = {"int": int, "float": float, "bool": bool}
    data = {
        c.name: [None if r.get(c.name) is None or c.type not in cast else cast[c.type](r[c.name]) for r in rows]
        if c.type in cast
        else [r.get(c.name) for r in rows]
        for c in columns
    }
    pq.write_table(pa.table(data, schema=pa.schema(fields)), path)


def write(
    db: DBSession, study: Study, out_dir: Path, fmt: str, *, personal: bool = False, data_dir: Path | None = None
) -> dict[str, Any]:
    """Write every table to ``out_dir``, and the schema beside them; returns the files and their
    row counts. ``data_dir``: trial files are given relative to it."""
    if fmt not in ("csv", "parquet"):
        raise Invalid(f"format must be csv or parquet, got {fmt!r}")
    out_dir.mkdir(parents=True, exist_ok=True)
    written = {}
    for name in TABLES:
        rows = table(db, study, name, personal=personal, data_dir=data_dir)
        cols = schema(name, personal=personal)
        path = out_dir / f"{study.key}_{name}.{fmt}"
        if fmt == "csv":
            with path.open("w", newline="") as f:
                to_csv(rows, f, cols)
        else:
            to_parquet(rows, path, cols)
        written[name] = {"path": str(path), "rows": len(rows)}
    schema_path = out_dir / f"{study.key}_schema.json"
    schema_path.write_text(
        json.dumps(
            {name: [asdict(c) for c in schema(name, personal=personal)] for name in TABLES},
            indent=1,
            ensure_ascii=False,
        )
    )
    return {"study": study.key, "format": fmt, "personal": personal, "tables": written, "schema": str(schema_path)}
