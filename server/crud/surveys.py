"""Survey responses: validated against the study's instrument, accepted once, timestamped.

A repeat of the same answers is idempotent (the stored response comes back); different answers
for a survey already on record are refused (409).
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session as DBSession

from server.core.times import utc_iso
from server.crud import audit
from server.crud import participants as parts
from server.crud import sessions as sess
from server.crud.errors import Conflict, Invalid
from server.models import Participant, Session, SurveyResponse
from server.protocol.instruments import Instrument, bundled_instrument


def instrument_for(db: DBSession, session: Session) -> Instrument:
    study = sess.study_of(db, session)
    survey = study.definition.get("survey")
    if not survey:
        raise Conflict(f"study {study.key} has no survey")
    return bundled_instrument(survey["instrument"])


def pending(db: DBSession, session: Session) -> int | None:
    """The survey number the session is waiting for (1 or 2), or None."""
    if not session.state.startswith("survey_"):
        return None
    index = int(session.state[-1])
    done = db.scalar(
        select(SurveyResponse).where(SurveyResponse.session_id == session.id, SurveyResponse.survey_index == index)
    )
    return None if done else index


def respondent(db: DBSession, session: Session) -> Participant:
    """Who answers: the participant, or in a dyad the leader."""
    lead = db.get(Participant, session.participant_id)
    assert lead is not None
    if lead.dyad_id is None:
        return lead
    schedule = parts.schedule_of(db, session)
    members = parts.members(db, lead)
    return members[1] if schedule.get("leader") == "participant_2" else members[0]


def _label(db: DBSession, session: Session, index: int) -> str | None:
    trials = sess.block_trials(parts.schedule_of(db, session), index)
    return trials[0].get("label") if trials else None


def submit(
    db: DBSession, session: Session, survey_index: int, answers: dict[str, Any], actor: str
) -> tuple[SurveyResponse, bool]:
    """Store a response; returns it and whether it is new."""
    existing = db.scalar(
        select(SurveyResponse).where(
            SurveyResponse.session_id == session.id, SurveyResponse.survey_index == survey_index
        )
    )
    instrument = instrument_for(db, session)
    try:
        clean = instrument.validate_answers(answers)
    except ValueError as exc:
        raise Invalid(f"survey {survey_index}: {exc}") from None
    if existing is not None:
        if existing.answers == clean:
            return existing, False
        raise Conflict(f"survey {survey_index} was already submitted with other answers; a response is accepted once")
    if pending(db, session) != survey_index:
        raise Conflict(f"survey {survey_index} is not open: the session is in {session.state!r}", state=session.state)
    who = respondent(db, session)
    row = SurveyResponse(
        session_id=session.id,
        participant_id=who.id,
        survey_index=survey_index,
        instrument=instrument.key,
        label=_label(db, session, survey_index),
        answers=clean,
        scores=instrument.score(clean),
    )
    db.add(row)
    db.flush()
    audit.record(
        db,
        actor,
        "survey.submit",
        "survey",
        row.id,
        None,
        {"session_id": session.id, "survey_index": survey_index, "instrument": instrument.key},
    )
    sess.advance_if_ready(db, session, actor)
    return row, True


def view(row: SurveyResponse) -> dict[str, Any]:
    return {
        "id": row.id,
        "session_id": row.session_id,
        "survey_index": row.survey_index,
        "instrument": row.instrument,
        "label": row.label,
        "answers": row.answers,
        "scores": row.scores,
        "submitted_at": utc_iso(row.submitted_at),
    }
