"""The session state machine applied to stored sessions: preconditions, transitions, views."""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session as DBSession

from server.crud import audit
from server.crud import participants as parts
from server.crud.errors import Conflict, NotFound
from server.models import AuditEntry, Participant, Session, Study, SurveyResponse, TrialAttempt, TrialExclusion
from server.protocol.session import STATES_BY_KIND, IllegalTransition, block_of_state, check_session_transition, next_session_state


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
    completed = {a.schedule_index for a in tried if a.state == "completed"}
    out: dict[int, dict[str, Any]] = {}
    cap = study_of(db, session).definition.get("max_attempts_per_trial")
    if cap:
        failed: dict[int, int] = {}
        for a in tried:
            if a.state == "aborted":
                failed[a.schedule_index] = failed.get(a.schedule_index, 0) + 1
        for i, n in failed.items():
            if n >= cap and i not in completed:
                out[i] = {"by": "attempt limit", "reason": f"{n} attempts did not complete (the study's limit: {cap})", "at": None}
    for e in db.scalars(select(TrialExclusion).where(TrialExclusion.session_id == session.id)):
        if e.schedule_index not in completed:
            out[e.schedule_index] = {"by": e.actor, "reason": e.reason, "at": e.at.isoformat() if e.at else None}
    return out


def remaining_in_block(db: DBSession, session: Session, block: int) -> list[dict[str, Any]]:
    tried = attempts(db, session)
    done = {a.schedule_index for a in tried if a.state == "completed"} | set(exclusions(db, session, tried))
    return [t for t in block_trials(parts.schedule_of(db, session), block) if t["index"] not in done]


def _missing(db: DBSession, session: Session) -> str | None:
    """Why the session cannot leave its state yet, or None."""
    lead = db.get(Participant, session.participant_id)
    assert lead is not None
    members = parts.members(db, lead)
    state = session.state
    if state == "consent":
        missing = [m.code for m in members if not parts.has_consent(db, m)]
        return f"consent not yet recorded for {', '.join(missing)}" if missing else None
    if state == "demographics":
        missing = [m.code for m in members if not parts.has_demographics(db, m)]
        return f"demographics not yet recorded for {', '.join(missing)}" if missing else None
    block = block_of_state(state)
    if block is not None:
        if any(a.state == "running" for a in attempts(db, session)):
            return "a trial is running"
        left = remaining_in_block(db, session, block)
        return f"{len(left)} trial(s) of block {block} still to complete" if left else None
    if state.startswith("survey_"):
        index = int(state[-1])
        done = db.scalar(select(SurveyResponse).where(SurveyResponse.session_id == session.id, SurveyResponse.survey_index == index))
        return None if done else f"survey {index} not yet submitted"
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
        raise Conflict(f"the session cannot go from {session.state!r} to {requested!r}: {missing}; allowed next: none until then", current=session.state, requested=requested, allowed=[])
    before = session.state
    session.state = requested
    db.flush()
    audit.record(db, actor, "session.transition", "session", session.id, {"state": before}, {"state": requested, **({"note": note} if note else {})})
    return session


def advance_if_ready(db: DBSession, session: Session, actor: str) -> None:
    nxt = next_session_state(session.state, states(db, session))
    if nxt is not None and _missing(db, session) is None:
        advance(db, session, nxt, actor, "automatic: the state's data is complete")


def view(db: DBSession, session: Session, *, blinded: bool = False) -> dict[str, Any]:
    """The session as the console shows it; ``blinded`` leaves out which controller a label is."""
    seq = states(db, session)
    schedule = parts.schedule_of(db, session)
    by_index: dict[int, list[TrialAttempt]] = {}
    tried_all = attempts(db, session)
    excluded = exclusions(db, session, tried_all)
    for a in tried_all:
        by_index.setdefault(a.schedule_index, []).append(a)
    running = next((a for a in tried_all if a.state == "running"), None)
    trials = []
    for t in schedule["trials"]:
        tried = by_index.get(t["index"], [])
        entry = {k: v for k, v in t.items() if not (blinded and k == "controller")}
        entry["attempts"] = [attempt_view(a, blinded=blinded) for a in tried]
        entry["status"] = "completed" if any(a.state == "completed" for a in tried) else ("running" if any(a.state == "running" for a in tried) else "excluded" if t["index"] in excluded else "to do")
        entry["excluded"] = excluded.get(t["index"]) if entry["status"] == "excluded" else None
        trials.append(entry)
    nxt = next_session_state(session.state, seq)
    missing = _missing(db, session)
    lead = db.get(Participant, session.participant_id)
    assert lead is not None
    block = block_of_state(session.state)
    return {
        "id": session.id,
        "participant": lead.code,
        "participant_id": lead.id,
        "study": study_of(db, session).key,
        "state": session.state,
        "states": list(seq),
        "next": nxt,
        "can_advance": nxt is not None and missing is None,
        "waiting_for": missing,
        "block": block,
        # In a block, its partner; in the survey after it, the partner the survey is about.
        "label": _block_label(schedule, block) if block else _block_label(schedule, int(session.state[-1])) if session.state.startswith("survey_") else None,
        "schedule": {k: v for k, v in schedule.items() if k != "trials" and not (blinded and k in ("controller_order",))},
        "trials": trials,
        "practice": [attempt_view(a, blinded=blinded) for a in tried_all if a.schedule_index < 0],
        "running": attempt_view(running, blinded=blinded) if running is not None else None,
    }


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
        "started_at": a.started_at.isoformat() if a.started_at else None,
        "ended_at": a.ended_at.isoformat() if a.ended_at else None,
    }


def add_note(db: DBSession, session: Session, text: str, actor: str) -> dict[str, Any]:
    """An experimenter's note on the session, kept in the append-only log (who, when, during what)."""
    running = db.scalar(select(TrialAttempt).where(TrialAttempt.session_id == session.id, TrialAttempt.state == "running"))
    entry = audit.record(db, actor, "session.note", "session", session.id, None, {"text": text, "state": session.state, "trial_key": running.trial_key if running else None})
    return note_view(entry)


def notes(db: DBSession, session: Session) -> list[dict[str, Any]]:
    return [note_view(e) for e in audit.entries(db, entity="session", entity_id=session.id, limit=5000) if e.action == "session.note"]


def note_view(entry: AuditEntry) -> dict[str, Any]:
    after = entry.after or {}
    return {"id": entry.id, "at": entry.at.isoformat(), "by": entry.actor, "text": after.get("text"), "state": after.get("state"), "trial_key": after.get("trial_key")}
