"""What a participant's signed link reaches: their own survey and instruction pages, blinded."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from control.tasks import make_task
from server.api.deps import DB, LinkParticipant
from server.crud import participants as parts
from server.crud import sessions as sess
from server.crud import surveys
from server.crud.errors import Conflict
from server.schemas import PARTICIPANT_ERRORS, LeaderInstructions, ParticipantHome, SurveyAnswer, SurveyForm, SurveyIn

router = APIRouter(prefix="/api/participant/{token}", tags=["participant"], responses=PARTICIPANT_ERRORS)


@router.get("", responses={200: {"model": ParticipantHome, "description": "the participant's session state"}})
def me(participant: LinkParticipant, db: DB) -> dict[str, Any]:
    s = parts.session_of(db, participant)
    return {"participant": participant.code, "state": s.state, "survey_pending": surveys.pending(db, s)}


@router.get("/survey", responses={200: {"model": SurveyForm, "description": "the survey due now, if any"}})
def survey(participant: LinkParticipant, db: DB) -> dict[str, Any]:
    s = parts.session_of(db, participant)
    index = surveys.pending(db, s)
    instrument = surveys.instrument_for(db, s)
    label = sess.block_trials(parts.schedule_of(db, s), index)[0].get("label") if index else None
    return {"survey_index": index, "label": label, "instrument": instrument.public()}


@router.post(
    "/survey",
    status_code=201,
    responses={
        201: {"model": SurveyAnswer, "description": "the answers as stored (created: false if they were already)"}
    },
)
def submit(body: SurveyIn, participant: LinkParticipant, db: DB) -> dict[str, Any]:
    s = parts.session_of(db, participant)
    if surveys.respondent(db, s).id != participant.id:
        raise Conflict("in this dyad the leader answers the survey")
    row, created = surveys.submit(db, s, body.survey_index, body.answers, f"participant:{participant.code}")
    db.commit()
    return {**surveys.view(row), "created": created}


@router.get("/instructions", responses={200: {"model": LeaderInstructions, "description": "the leader's instruction"}})
def instructions(participant: LinkParticipant, db: DB) -> dict[str, Any]:
    """The leader's instruction: the trial running or up next, with its blinded label only."""
    s = parts.session_of(db, participant)
    view = sess.view(db, s, blinded=True)
    current = next((t for t in view["trials"] if t["status"] == "running"), None)
    block = view["block"]
    if current is None and block is not None:
        current = next((t for t in view["trials"] if t.get("block") == block and t["status"] != "completed"), None)
    if current is None:
        practice = next((a for a in sess.attempts(db, s) if a.state == "running" and a.schedule_index < 0), None)
        if practice is not None:
            current = {
                **{k: practice.spec[k] for k in ("label", "task", "direction")},
                "index": practice.schedule_index,
                "status": "running",
                "practice": True,
            }
    trial = None
    if current is not None:
        trial = {
            k: current[k]
            for k in ("index", "label", "task", "direction", "repetition", "status", "practice")
            if k in current
        }
        task = make_task(current["task"], current["direction"])
        trial["start"], trial["goal"] = list(task.start), list(task.goal)
    # The partner's operating instructions (how to translate, how to rotate), as the experimenter gave them.
    label = trial.get("label") if trial else view["label"]
    operating = view["instructions"].get(label) if label else None
    return {
        "participant": participant.code,
        "state": s.state,
        "label": view["label"],
        "trial": trial,
        "operating": operating,
    }
