"""Studies: the bundled definitions (and any in ``COMANIP_STUDIES_DIR``) registered at start."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.crud import audit
from server.crud.errors import NotFound
from server.models import Participant, Study
from server.protocol.studies import HHIStudy, HRIStudy, bundled_study, load_study, parse_study

log = logging.getLogger(__name__)
BUNDLED = ("hri", "hhi")


def definitions(extra_dir: Path | None = None) -> dict[str, HRIStudy | HHIStudy]:
    found: dict[str, HRIStudy | HHIStudy] = {key: bundled_study(key) for key in BUNDLED}
    if extra_dir is not None:
        for path in sorted(Path(extra_dir).glob("*.toml")):
            found[path.stem] = load_study(path)
    return found


def sync(db: Session, extra_dir: Path | None = None) -> list[str]:
    """Register every study definition; a definition changed after enrolment is not applied."""
    keys = []
    for key, study in definitions(extra_dir).items():
        data = study.model_dump(mode="json")
        if not data.get("parameters"):
            # No controller parameters set: stored as before the field existed (the definition
            # of a study with enrolments stays equal, and is not reported as changed).
            data.pop("parameters", None)
        row = db.scalar(select(Study).where(Study.key == key))
        if row is None:
            row = Study(key=key, name=study.name, kind=study.kind, seed=study.seed, definition=data)
            db.add(row)
            db.flush()
            audit.record(db, "system", "study.register", "study", row.id, None, {"key": key, "definition": data})
        elif row.definition != data:
            enrolled = db.scalar(select(func.count()).select_from(Participant).where(Participant.study_id == row.id))
            if enrolled:
                log.warning(
                    "study %s: its definition changed after %d enrolments; the stored definition stands", key, enrolled
                )
            else:
                before = {"definition": row.definition}
                row.name, row.kind, row.seed, row.definition = study.name, study.kind, study.seed, data
                audit.record(db, "system", "study.update", "study", row.id, before, {"definition": data})
        keys.append(key)
    return keys


def get(db: Session, key: str) -> Study:
    row = db.scalar(select(Study).where(Study.key == key))
    if row is None:
        known = ", ".join(db.scalars(select(Study.key).order_by(Study.key)))
        raise NotFound(f"no study {key!r}; known: {known or 'none'}")
    return row


def definition(row: Study) -> HRIStudy | HHIStudy:
    return parse_study(dict(row.definition), row.key)


def summary(db: Session, row: Study) -> dict[str, Any]:
    study = definition(row)
    enrolled = (
        db.scalar(select(func.count(func.distinct(Participant.enrolment_index))).where(Participant.study_id == row.id))
        or 0
    )
    return {
        "key": row.key,
        "name": row.name,
        "kind": row.kind,
        "seed": row.seed,
        "enrolled": enrolled,
        "definition": study.model_dump(mode="json"),
    }
