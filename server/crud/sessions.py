"""The session state machine applied to stored sessions: preconditions, transitions, views."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import DateTime, String, cast, literal, null, select, union_all
from sqlalchemy.orm import Session as DBSession

from server.core.times import as_utc, utc_iso
from server.crud import audit
from server.crud import participants as parts
from server.crud.errors import Conflict, NotFound
from server.models import (
    AuditEntry,
    Consent,
    Demographics,
    Participant,
    Schedule,
    Session,
    Study,
    SurveyResponse,
    TrialAttempt,
    TrialExclusion,
)
from server.protocol.session import (
    STATES_BY_KIND,
    IllegalTransition,
    block_of_state,
    check_session_transition,
    next_session_state,
)


def get(db: DBSession, session_id: int, *, lock: bool = False) -> Session:
    q = select(Session).where(Session.id == session_id)
    if lock:
        q = q.with_for_update()
    s = db.scalar(q)
    if s is None:
        raise NotFound(f"no session {session_id}")
    return s


def study_of(db: DBSession, session: Session) -> Study:
    p = db.get(Participant, session.participant_id)
    assert p is not None
    study = db.get(Study, p.study_id)
    assert study is not None
    return study


def states(db: DBSession, session: Session) -> tuple[str, ...]:
    return STATES_BY_KIND[study_of(db, session).kind]


def block_trials(schedule: dict[str, Any], block: int) -> list[dict[str, Any]]:
    return [t for t in schedule["trials"] if t.get("block", 1) == block]


def attempts(db: DBSession, session: Session) -> list[TrialAttempt]:
    return list(db.scalars(select(TrialAttempt).where(TrialAttempt.session_id == session.id).order_by(TrialAttempt.id)))


def exclusions(db: DBSession, session: Session, tried: list[TrialAttempt] | None = None) -> dict[int, dict[str, Any]]:
    """The session's excluded trials and why: the operator's (``by`` an operator, with the
    reason given) and those that reached the study's ``max_attempts_per_trial`` attempts that
    did not complete (``by`` "attempt limit"). A completed trial is never excluded."""
    tried = attempts(db, session) if tried is None else tried
    rows = [
        (e.schedule_index, e.actor, e.reason, e.at)
        for e in db.scalars(select(TrialExclusion).where(TrialExclusion.session_id == session.id))
    ]
    return _exclusions(study_of(db, session).definition.get("max_attempts_per_trial"), tried, rows)


def _exclusions(
    cap: int | None, tried: list[TrialAttempt], rows: list[tuple[int, str, str, Any]]
) -> dict[int, dict[str, Any]]:
    completed = {a.schedule_index for a in tried if a.state == "completed"}
    out: dict[int, dict[str, Any]] = {}
    if cap:
        failed: dict[int, int] = {}
        last_ended: dict[int, datetime | None] = {}
        for a in tried:
            if a.state == "aborted":
                failed[a.schedule_index] = failed.get(a.schedule_index, 0) + 1
                ended = last_ended.get(a.schedule_index)
                if a.ended_at is not None and (ended is None or as_utc(a.ended_at) > as_utc(ended)):
                    last_ended[a.schedule_index] = a.ended_at
        for i, n in failed.items():
            if n >= cap and i not in completed:
                out[i] = {
                    "by": "attempt limit",
                    "reason": f"{n} attempts did not complete (the study's limit: {cap})",
                    # when the limit was reached: the end of the last attempt that did not complete
                    "at": utc_iso(last_ended.get(i)),
                }
    for index, actor, reason, at in rows:
        if index not in completed:
            out[index] = {"by": actor, "reason": reason, "at": utc_iso(at)}
    return out


def remaining_in_block(db: DBSession, session: Session, block: int) -> list[dict[str, Any]]:
    tried = attempts(db, session)
    done = {a.schedule_index for a in tried if a.state == "completed"} | set(exclusions(db, session, tried))
    return [t for t in block_trials(parts.schedule_of(db, session), block) if t["index"] not in done]


@dataclass
class Loaded:
    """What a session's view and its checks read, in at most three statements (see :func:`load`)."""

    session: Session
    lead: Participant
    study: Study
    schedule: dict[str, Any]
    tried: list[TrialAttempt]
    excluded: dict[int, dict[str, Any]]
    surveys: set[int]
    # Before the trials: each member's code, and whether its consent and demographics are in.
    members: list[tuple[str, bool, bool]]


PRE_TRIAL_STATES = ("consent", "demographics")


def load(db: DBSession, session: Session | int) -> Loaded:
    """Everything :func:`view` and :func:`_missing` read. One statement for the session (when
    given by id), its lead participant, study and schedule; then, before the trials, one for the
    members' consent and demographics, and from the trials on one for the attempts and one for the
    exclusions and submitted surveys together. (No trial is started and none excluded before the
    competency states: the states only move forward.)"""
    if isinstance(session, int):
        row = db.execute(
            select(Session, Participant, Study, Schedule)
            .join(Participant, Participant.id == Session.participant_id)
            .join(Study, Study.id == Participant.study_id)
            .join(Schedule, Schedule.participant_id == Participant.id)
            .where(Session.id == session)
        ).first()
        if row is None:
            raise NotFound(f"no session {session}")
        s, lead, study, schedule = row
    else:
        s = session
        found = db.execute(
            select(Participant, Study, Schedule)
            .join(Study, Study.id == Participant.study_id)
            .join(Schedule, Schedule.participant_id == Participant.id)
            .where(Participant.id == s.participant_id)
        ).first()
        assert found is not None
        lead, study, schedule = found
    loaded = Loaded(s, lead, study, dict(schedule.content), [], {}, set(), [])
    if s.state in PRE_TRIAL_STATES:
        who = Participant.dyad_id == lead.dyad_id if lead.dyad_id is not None else Participant.id == lead.id
        q = (
            select(Participant.code, Consent.id, Demographics.participant_id)
            .outerjoin(Consent, Consent.participant_id == Participant.id)
            .outerjoin(Demographics, Demographics.participant_id == Participant.id)
            .where(who)
            .order_by(Participant.member)
        )
        loaded.members = [(code, consent is not None, demo is not None) for code, consent, demo in db.execute(q)]
        return loaded
    loaded.tried = list(
        db.scalars(select(TrialAttempt).where(TrialAttempt.session_id == s.id).order_by(TrialAttempt.id))
    )
    excluded = select(
        TrialExclusion.schedule_index.label("item"),
        TrialExclusion.actor.label("actor"),
        TrialExclusion.reason.label("reason"),
        TrialExclusion.at.label("at"),
        literal("exclusion").label("kind"),
    ).where(TrialExclusion.session_id == s.id)
    surveyed = select(
        SurveyResponse.survey_index,
        cast(null(), String),
        cast(null(), String),
        cast(null(), DateTime(timezone=True)),
        literal("survey"),
    ).where(SurveyResponse.session_id == s.id)
    rows = db.execute(union_all(excluded, surveyed)).all()
    loaded.surveys = {int(r.item) for r in rows if r.kind == "survey"}
    loaded.excluded = _exclusions(
        study.definition.get("max_attempts_per_trial"),
        loaded.tried,
        [(int(r.item), r.actor, r.reason, r.at) for r in rows if r.kind == "exclusion"],
    )
    return loaded


def _missing(db: DBSession, session: Session) -> str | None:
    """Why the session cannot leave its state yet, or None."""
    return missing_of(load(db, session))


def missing_of(loaded: Loaded) -> str | None:
    """Why the loaded session cannot leave its state yet, or None."""
    state = loaded.session.state
    if state == "consent":
        missing = [code for code, consent, _ in loaded.members if not consent]
        return f"consent not yet recorded for {', '.join(missing)}" if missing else None
    if state == "demographics":
        missing = [code for code, _, demo in loaded.members if not demo]
        return f"demographics not yet recorded for {', '.join(missing)}" if missing else None
    block = block_of_state(state)
    if block is not None:
        if any(a.state == "running" for a in loaded.tried):
            return "a trial is running"
        done = {a.schedule_index for a in loaded.tried if a.state == "completed"} | set(loaded.excluded)
        left = [t for t in block_trials(loaded.schedule, block) if t["index"] not in done]
        return f"{len(left)} trial(s) of block {block} still to complete" if left else None
    if state.startswith("survey_"):
        index = int(state[-1])
        return None if index in loaded.surveys else f"survey {index} not yet submitted"
    return None


def advance(db: DBSession, session: Session, requested: str, actor: str, note: str | None = None) -> Session:
    """Move the session to ``requested``; :class:`Conflict` (409) says what is allowed next."""
    seq = states(db, session)
    try:
        check_session_transition(session.state, requested, states=seq)
    except IllegalTransition as exc:
        raise Conflict(str(exc), current=exc.current, requested=exc.requested, allowed=list(exc.allowed)) from None
    missing = _missing(db, session)
    if missing:
        raise Conflict(
            f"the session cannot go from {session.state!r} to {requested!r}: {missing}; allowed next: none until then",
            current=session.state,
            requested=requested,
            allowed=[],
        )
    before = session.state
    session.state = requested
    db.flush()
    audit.record(
        db,
        actor,
        "session.transition",
        "session",
        session.id,
        {"state": before},
        {"state": requested, **({"note": note} if note else {})},
    )
    return session


def advance_if_ready(db: DBSession, session: Session, actor: str) -> None:
    nxt = next_session_state(session.state, states(db, session))
    if nxt is not None and _missing(db, session) is None:
        advance(db, session, nxt, actor, "automatic: the state's data is complete")


def view(db: DBSession, session: Session | int, *, blinded: bool = False) -> dict[str, Any]:
    """The session as the console shows it (``session``: the row, or its id: then the whole
    view is three statements); ``blinded`` leaves out which controller a label is."""
    loaded = load(db, session)
    s, lead, schedule = loaded.session, loaded.lead, loaded.schedule
    seq = STATES_BY_KIND[loaded.study.kind]
    by_index: dict[int, list[TrialAttempt]] = {}
    excluded = loaded.excluded
    for a in loaded.tried:
        by_index.setdefault(a.schedule_index, []).append(a)
    running = next((a for a in loaded.tried if a.state == "running"), None)
    trials = []
    for t in schedule["trials"]:
        tried = by_index.get(t["index"], [])
        entry = {k: v for k, v in t.items() if not (blinded and k == "controller")}
        entry["attempts"] = [attempt_view(a, blinded=blinded) for a in tried]
        entry["status"] = (
            "completed"
            if any(a.state == "completed" for a in tried)
            else (
                "running"
                if any(a.state == "running" for a in tried)
                else "excluded"
                if t["index"] in excluded
                else "to do"
            )
        )
        entry["excluded"] = excluded.get(t["index"]) if entry["status"] == "excluded" else None
        trials.append(entry)
    nxt = next_session_state(s.state, seq)
    missing = missing_of(loaded)
    block = block_of_state(s.state)
    return {
        "id": s.id,
        "participant": lead.code,
        "participant_id": lead.id,
        "study": loaded.study.key,
        "state": s.state,
        "states": list(seq),
        "next": nxt,
        "can_advance": nxt is not None and missing is None,
        "waiting_for": missing,
        "block": block,
        # In a block, its partner; in the survey after it, the partner the survey is about.
        "label": _block_label(schedule, block)
        if block
        else _block_label(schedule, int(s.state[-1]))
        if s.state.startswith("survey_")
        else None,
        "schedule": {
            k: v for k, v in schedule.items() if k != "trials" and not (blinded and k in ("controller_order",))
        },
        "trials": trials,
        "practice": [attempt_view(a, blinded=blinded) for a in loaded.tried if a.schedule_index < 0],
        "running": attempt_view(running, blinded=blinded) if running is not None else None,
        "instructions": operating_instructions(loaded.study.definition),
    }


def operating_instructions(definition: dict[str, Any]) -> dict[str, dict[str, str]]:
    """What the experimenter tells the participant about operating each partner, by blinded label
    (the study file's ``instructions``: how to translate, how to rotate)."""
    given = definition.get("instructions") or {}
    return {label: {k: str(v[k]) for k in ("translate", "rotate")} for label, v in given.items() if isinstance(v, dict)}


def _block_label(schedule: dict[str, Any], block: int) -> str | None:
    trials = block_trials(schedule, block)
    return trials[0].get("label") if trials else None


def attempt_view(a: TrialAttempt, *, blinded: bool = False) -> dict[str, Any]:
    spec = {k: v for k, v in a.spec.items() if not (blinded and k == "controller")}
    return {
        "id": a.id,
        "site": a.site,
        "session_id": a.session_id,
        "schedule_index": a.schedule_index,
        "attempt": a.attempt,
        "trial_key": a.trial_key,
        "state": a.state,
        "spec": spec,
        "outcome": a.outcome,
        "reason": a.reason,
        "trial_file": a.trial_file,
        "checksum": a.checksum,
        "metrics": a.metrics,
        "started_at": utc_iso(a.started_at),
        "ended_at": utc_iso(a.ended_at),
    }


def add_note(db: DBSession, session: Session, text: str, actor: str) -> dict[str, Any]:
    """An experimenter's note on the session, kept in the append-only log (who, when, during what)."""
    running = db.scalar(
        select(TrialAttempt).where(TrialAttempt.session_id == session.id, TrialAttempt.state == "running")
    )
    entry = audit.record(
        db,
        actor,
        "session.note",
        "session",
        session.id,
        None,
        {"text": text, "state": session.state, "trial_key": running.trial_key if running else None},
    )
    return note_view(entry)


def notes(db: DBSession, session: Session) -> list[dict[str, Any]]:
    return [
        note_view(e)
        for e in audit.entries(db, entity="session", entity_id=session.id, limit=5000)
        if e.action == "session.note"
    ]


def note_view(entry: AuditEntry) -> dict[str, Any]:
    after = entry.after or {}
    return {
        "id": entry.id,
        "at": utc_iso(entry.at),
        "by": entry.actor,
        "text": after.get("text"),
        "state": after.get("state"),
        "trial_key": after.get("trial_key"),
    }
