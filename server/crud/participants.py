"""Enrolment (pseudonymous codes, a schedule generated once), consent and demographics."""

from __future__ import annotations

import secrets
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session as DBSession

from server.core.times import utc_iso
from server.crud import audit, studies
from server.crud.errors import Conflict, NotFound
from server.models import Consent, Demographics, Dyad, Participant, Schedule, Session, Study
from server.protocol.schedule import make_schedule

CODE_ALPHABET = "ABCDEFGHJKMNPQRSTUVWXYZ23456789"  # no 0/O, 1/I/L


def _code(prefix: str) -> str:
    return prefix + "-" + "".join(secrets.choice(CODE_ALPHABET) for _ in range(6))


def enrol(
    db: DBSession, study_row: Study, actor: str, *, index: int | None = None, code: str | None = None
) -> Participant:
    """Enrol the next participant (or dyad) of the study; returns the one whose session runs it.

    The enrolment index is the next free one; concurrent enrolments retry on the unique
    constraint, so each index is used once and schedules stay counterbalanced. ``index`` takes
    that one instead (a study spread over several servers: each participant's schedule and trial
    seeds then follow from its own index, whichever server runs it); :class:`Conflict` if taken.
    ``code``: the participant's code instead of a random one (a dyad's members get ``-1`` and
    ``-2`` after it); :class:`Conflict` if the study has it.
    """
    if code is not None and _code_taken(db, study_row, code):
        raise Conflict(f"participant code {code} is taken in study {study_row.key}")
    study = studies.definition(study_row)
    wanted = index
    for _ in range(1 if wanted is not None else 20):
        if wanted is None:
            last = db.scalar(select(func.max(Participant.enrolment_index)).where(Participant.study_id == study_row.id))
            index = 0 if last is None else last + 1
        assert index is not None
        try:
            with db.begin_nested():
                lead = _enrol_at(db, study_row, study.kind, index, code)
                schedule = make_schedule(study, index)
                db.add(Schedule(participant_id=lead.id, version=schedule["version"], content=schedule))
                session = Session(participant_id=lead.id, state="consent")
                db.add(session)
                db.flush()
        except IntegrityError:
            if code is not None and _code_taken(db, study_row, code):
                raise Conflict(f"participant code {code} is taken in study {study_row.key}") from None
            if wanted is not None:
                raise Conflict(f"enrolment index {wanted} is taken in study {study_row.key}") from None
            continue
        audit.record(
            db,
            actor,
            "participant.enrol",
            "participant",
            lead.id,
            None,
            {"study": study_row.key, "code": lead.code, "enrolment_index": index, "session_id": session.id},
        )
        return lead
    raise Conflict("could not allocate an enrolment index; retry")


def _code_taken(db: DBSession, study_row: Study, code: str) -> bool:
    """Whether the study has ``code`` already: as a participant's, a dyad's or a dyad member's."""
    wanted = (code, f"{code}-1", f"{code}-2")
    taken = db.scalar(
        select(func.count()).where(Participant.study_id == study_row.id, Participant.code.in_(wanted))
    ) or db.scalar(select(func.count()).where(Dyad.study_id == study_row.id, Dyad.code == code))
    return bool(taken)


def _enrol_at(db: DBSession, study_row: Study, kind: str, index: int, code: str | None = None) -> Participant:
    if kind == "hhi":
        dyad = Dyad(study_id=study_row.id, code=code or _code("D"), enrolment_index=index)
        db.add(dyad)
        db.flush()
        members = [
            Participant(
                study_id=study_row.id,
                code=f"{code}-{k}" if code else _code("P"),
                enrolment_index=index,
                member=k,
                dyad_id=dyad.id,
            )
            for k in (1, 2)
        ]
        db.add_all(members)
        db.flush()
        return members[0]
    p = Participant(study_id=study_row.id, code=code or _code("P"), enrolment_index=index, member=0)
    db.add(p)
    db.flush()
    return p


def get(db: DBSession, participant_id: int) -> Participant:
    p = db.get(Participant, participant_id)
    if p is None:
        raise NotFound(f"no participant {participant_id}")
    return p


def by_code(db: DBSession, study_row: Study, code: str) -> Participant:
    p = db.scalar(select(Participant).where(Participant.study_id == study_row.id, Participant.code == code))
    if p is None:
        raise NotFound(f"no participant {code!r} in study {study_row.key}")
    return p


def members(db: DBSession, lead: Participant) -> list[Participant]:
    if lead.dyad_id is None:
        return [lead]
    return list(db.scalars(select(Participant).where(Participant.dyad_id == lead.dyad_id).order_by(Participant.member)))


def session_of(db: DBSession, p: Participant) -> Session:
    """The session that runs this participant's protocol (a dyad's runs on its first member)."""
    lead = p if p.dyad_id is None else members(db, p)[0]
    s = db.scalar(select(Session).where(Session.participant_id == lead.id))
    if s is None:
        raise NotFound(f"participant {p.code} has no session")
    return s


def schedule_of(db: DBSession, session: Session) -> dict[str, Any]:
    row = db.scalar(select(Schedule).where(Schedule.participant_id == session.participant_id))
    assert row is not None
    return dict(row.content)


def record_consent(db: DBSession, p: Participant, version: str, actor: str) -> Consent:
    if db.scalar(select(Consent).where(Consent.participant_id == p.id)) is not None:
        raise Conflict(f"participant {p.code} has already consented")
    session = session_of(db, p)
    if session.state != "consent":
        raise Conflict(f"consent is taken in the 'consent' state; the session is in {session.state!r}")
    row = Consent(participant_id=p.id, version=version)
    db.add(row)
    db.flush()
    audit.record(db, actor, "participant.consent", "participant", p.id, None, {"version": version})
    return row


def has_consent(db: DBSession, p: Participant) -> bool:
    return db.scalar(select(Consent).where(Consent.participant_id == p.id)) is not None


def has_demographics(db: DBSession, p: Participant) -> bool:
    return db.get(Demographics, p.id) is not None


def record_demographics(db: DBSession, p: Participant, values: dict[str, Any], actor: str) -> Demographics:
    if has_demographics(db, p):
        raise Conflict(f"participant {p.code} already has demographics on record")
    session = session_of(db, p)
    if session.state != "demographics":
        raise Conflict(f"demographics are taken in the 'demographics' state; the session is in {session.state!r}")
    row = Demographics(participant_id=p.id, **values)
    db.add(row)
    db.flush()
    # The audit log says that demographics were taken, not what they are (they are personal data).
    audit.record(db, actor, "participant.demographics", "participant", p.id, None, {"fields": sorted(values)})
    return row


def view(db: DBSession, p: Participant) -> dict[str, Any]:
    study = db.get(Study, p.study_id)
    assert study is not None
    return _view(p, study.key, members(db, p), session_of(db, p), has_consent(db, p), has_demographics(db, p))


def views(db: DBSession, study: Study) -> list[dict[str, Any]]:
    """Every participant of a study (a dyad listed by its first member), each as :func:`view`
    gives it, in four queries however many there are (a query per participant and field made
    the list take 1-2 s at 500 participants under load)."""
    everyone = list(
        db.scalars(
            select(Participant)
            .where(Participant.study_id == study.id)
            .order_by(Participant.enrolment_index, Participant.member)
        )
    )
    dyads: dict[int, list[Participant]] = {}
    for p in everyone:
        if p.dyad_id is not None:
            dyads.setdefault(p.dyad_id, []).append(p)
    in_study = select(Participant.id).where(Participant.study_id == study.id)
    sessions = {s.participant_id: s for s in db.scalars(select(Session).where(Session.participant_id.in_(in_study)))}
    consented = set(db.scalars(select(Consent.participant_id).where(Consent.participant_id.in_(in_study))))
    described = set(db.scalars(select(Demographics.participant_id).where(Demographics.participant_id.in_(in_study))))
    out = []
    for p in everyone:
        if p.member > 1:
            continue
        group = dyads[p.dyad_id] if p.dyad_id is not None else [p]
        session = sessions.get(group[0].id)
        if session is None:
            raise NotFound(f"participant {p.code} has no session")
        out.append(_view(p, study.key, group, session, p.id in consented, p.id in described))
    return out


def _view(
    p: Participant, study_key: str, group: list[Participant], session: Session, consent: bool, demographics: bool
) -> dict[str, Any]:
    return {
        "id": p.id,
        "code": p.code,
        "study": study_key,
        "enrolment_index": p.enrolment_index,
        "member": p.member,
        "dyad": [{"id": m.id, "code": m.code, "member": m.member} for m in group] if p.dyad_id is not None else None,
        "session_id": session.id,
        "state": session.state,
        "consent": consent,
        "demographics": demographics,
        "created_at": utc_iso(p.created_at),
    }
