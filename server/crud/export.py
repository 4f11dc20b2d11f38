"""Export tables of a study: participants (personal data only when asked), trials, metrics,
surveys and the audit log, as rows; written as CSV or Parquet by :func:`write`."""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session as DBSession

from server.crud.errors import Invalid
from server.models import AuditEntry, Consent, Demographics, Participant, Session, Study, SurveyResponse, TrialAttempt

TABLES = ("participants", "trials", "metrics", "surveys", "audit")
FORMATS = ("csv", "parquet", "json")


def _iso(value: Any) -> Any:
    return value.isoformat() if hasattr(value, "isoformat") else value


def participants(db: DBSession, study: Study, *, personal: bool = False) -> list[dict[str, Any]]:
    rows = []
    for p in db.scalars(select(Participant).where(Participant.study_id == study.id).order_by(Participant.enrolment_index, Participant.member)):
        row: dict[str, Any] = {"participant": p.code, "enrolment_index": p.enrolment_index, "member": p.member, "dyad_id": p.dyad_id, "enrolled_at": _iso(p.created_at)}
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


def trials(db: DBSession, study: Study) -> list[dict[str, Any]]:
    rows = []
    for a, p in _attempts(db, study):
        s = a.spec
        rows.append(
            {
                "trial_key": a.trial_key,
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
                "trial_file": a.trial_file,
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
        for k, v in a.metrics.items():
            row[k] = v if isinstance(v, (int, float, str, bool)) or v is None else json.dumps(v)
        rows.append(row)
    return rows


def surveys(db: DBSession, study: Study) -> list[dict[str, Any]]:
    rows = []
    q = select(SurveyResponse, Participant).join(Participant, Participant.id == SurveyResponse.participant_id).where(Participant.study_id == study.id).order_by(SurveyResponse.id)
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
        {"id": e.id, "at": _iso(e.at), "actor": e.actor, "action": e.action, "entity": e.entity, "entity_id": e.entity_id, "before": json.dumps(e.before), "after": json.dumps(e.after)}
        for e in db.scalars(select(AuditEntry).order_by(AuditEntry.id))
    ]


def table(db: DBSession, study: Study, name: str, *, personal: bool = False) -> list[dict[str, Any]]:
    makers: dict[str, Callable[[], list[dict[str, Any]]]] = {
        "participants": lambda: participants(db, study, personal=personal),
        "trials": lambda: trials(db, study),
        "metrics": lambda: metrics(db, study),
        "surveys": lambda: surveys(db, study),
        "audit": lambda: audit(db, study),
    }
    if name not in makers:
        raise Invalid(f"unknown export table {name!r}; one of: {', '.join(TABLES)}")
    return makers[name]()


def columns(rows: list[dict[str, Any]]) -> list[str]:
    seen: dict[str, None] = {}
    for row in rows:
        seen.update(dict.fromkeys(row))
    return list(seen)


FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def csv_row(row: dict[str, Any]) -> dict[str, Any]:
    """A row a spreadsheet opens as data: a text cell that starts like a formula (``=``, ``+``,
    ``-``, ``@``, tab, carriage return) is prefixed with ``'`` (numbers are left as they are)."""
    return {k: "'" + v if isinstance(v, str) and v.startswith(FORMULA_STARTS) else v for k, v in row.items()}


def to_csv(rows: list[dict[str, Any]], path_or_stream: Any) -> None:
    cols = columns(rows)
    writer = csv.DictWriter(path_or_stream, fieldnames=cols, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(csv_row(r) for r in rows)


def write(db: DBSession, study: Study, out_dir: Path, fmt: str, *, personal: bool = False) -> dict[str, Any]:
    """Write every table to ``out_dir``; returns the files and their row counts."""
    if fmt not in ("csv", "parquet"):
        raise Invalid(f"format must be csv or parquet, got {fmt!r}")
    out_dir.mkdir(parents=True, exist_ok=True)
    written = {}
    for name in TABLES:
        rows = table(db, study, name, personal=personal)
        path = out_dir / f"{study.key}_{name}.{fmt}"
        if fmt == "csv":
            with path.open("w", newline="") as f:
                to_csv(rows, f)
        else:
            import pyarrow as pa
            import pyarrow.parquet as pq

            cols = columns(rows)
            pq.write_table(pa.Table.from_pylist(rows, schema=None) if rows else pa.table({c: [] for c in cols}), path)
        written[name] = {"path": str(path), "rows": len(rows)}
    return {"study": study.key, "format": fmt, "personal": personal, "tables": written}
