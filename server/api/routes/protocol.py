"""Participants, sessions and trials: the operator's side of the protocol."""

from __future__ import annotations

import gzip
import io
import time
from typing import Annotated, Any, Literal

import segno
from fastapi import APIRouter, Path, Query, Request
from fastapi.responses import JSONResponse, Response

from server.analysis.trialfile import FORMATS as FILE_FORMATS
from server.api.deps import DB, CurrentOperator, Id, Trials, operator_token_valid, same_origin
from server.core.estop import EstopGate, read_some, reason_of
from server.crud import audit, surveys, trials
from server.crud import participants as parts
from server.crud import sessions as sess
from server.crud.trials import TrialService
from server.schemas import (
    OPERATOR_ERRORS,
    Attempt,
    ConsentIn,
    ControlStatus,
    DemographicsIn,
    Enrolment,
    EstopPressed,
    EstopResetIn,
    EstopState,
    ExcludeIn,
    Note,
    NoteIn,
    ParticipantLink,
    Problem,
    ReasonIn,
    SessionView,
    SurveyAnswer,
    SurveyIn,
    TransitionIn,
    TrialSeriesView,
    TrialStartIn,
    ViewAtIn,
    ViewShown,
)

router = APIRouter(prefix="/api", tags=["protocol"], responses=OPERATOR_ERRORS)


@router.get(
    "/participants/{participant_id}",
    responses={200: {"model": Enrolment, "description": "the participant and their session"}},
)
def get_participant(participant_id: Id, operator: CurrentOperator, db: DB) -> dict[str, Any]:
    return parts.view(db, parts.get(db, participant_id))


def _link(request: Request, p: Any) -> dict[str, Any]:
    token = request.app.state.signer.participant_link(p.id, p.link_version)
    return {"participant": p.code, "token": token, "path": f"/p/{token}", "version": p.link_version}


@router.get(
    "/participants/{participant_id}/link",
    responses={200: {"model": ParticipantLink, "description": "the participant's link"}},
)
def participant_link(participant_id: Id, request: Request, operator: CurrentOperator, db: DB) -> dict[str, Any]:
    """The signed link that opens this participant's own survey and instruction pages (until
    the session is complete, or a new link replaces it)."""
    return _link(request, parts.get(db, participant_id))


@router.post(
    "/participants/{participant_id}/link/revoke",
    responses={200: {"model": ParticipantLink, "description": "the new link (the old one no longer opens)"}},
)
def revoke_participant_link(participant_id: Id, request: Request, operator: CurrentOperator, db: DB) -> dict[str, Any]:
    """Revoke the participant's link (a lost or shared tablet) and answer the new one."""
    p = parts.get(db, participant_id)
    before = p.link_version
    p.link_version = before + 1
    audit.record(
        db,
        operator.username,
        "participant.revoke_link",
        "participant",
        p.id,
        {"link_version": before},
        {"link_version": p.link_version},
    )
    db.commit()
    request.app.state.hub.close_owner(f"participant:{p.id}")  # the old link's open streams end now
    return _link(request, p)


@router.get(
    "/participants/{participant_id}/link/qr.svg",
    response_class=Response,
    responses={200: {"content": {"image/svg+xml": {}}}},
)
def participant_link_qr(participant_id: Id, request: Request, operator: CurrentOperator, db: DB) -> Response:
    """The participant's survey link as a QR code, for the participant's tablet to scan.

    The address is the one this request came to: serve on an address the tablet can reach
    (``COMANIP_HOST``) and open the console through it."""
    p = parts.get(db, participant_id)
    url = str(request.base_url).rstrip("/") + "/p/" + request.app.state.signer.participant_link(p.id, p.link_version)
    svg = io.BytesIO()
    segno.make(url, error="m").save(
        svg, kind="svg", scale=6, border=2, dark="#111", light="#fff", xmldecl=False, title=f"Survey link of {p.code}"
    )
    return Response(svg.getvalue(), media_type="image/svg+xml", headers={"Cache-Control": "no-store"})


@router.post(
    "/participants/{participant_id}/consent",
    status_code=201,
    responses={201: {"model": Enrolment, "description": "the participant and their session"}},
)
def consent(participant_id: Id, body: ConsentIn, operator: CurrentOperator, db: DB) -> dict[str, Any]:
    p = parts.get(db, participant_id)
    parts.record_consent(db, p, body.version, operator.username)
    sess.advance_if_ready(db, parts.session_of(db, p), operator.username)
    db.commit()
    return parts.view(db, p)


@router.post(
    "/participants/{participant_id}/demographics",
    status_code=201,
    responses={201: {"model": Enrolment, "description": "the participant and their session"}},
)
def demographics(participant_id: Id, body: DemographicsIn, operator: CurrentOperator, db: DB) -> dict[str, Any]:
    p = parts.get(db, participant_id)
    parts.record_demographics(db, p, body.model_dump(), operator.username)
    sess.advance_if_ready(db, parts.session_of(db, p), operator.username)
    db.commit()
    return parts.view(db, p)


@router.get("/sessions/{session_id}", responses={200: {"model": SessionView, "description": "the session"}})
def get_session(session_id: Id, operator: CurrentOperator, db: DB) -> dict[str, Any]:
    return sess.view(db, session_id)


@router.post("/sessions/{session_id}/transition", responses={200: {"model": SessionView, "description": "the session"}})
def transition(session_id: Id, body: TransitionIn, operator: CurrentOperator, db: DB) -> dict[str, Any]:
    """Move the session to its next state; 409 says what is allowed next."""
    s = sess.get(db, session_id, lock=True)
    sess.advance(db, s, body.to, operator.username, body.note)
    db.commit()
    return sess.view(db, s)


@router.get(
    "/sessions/{session_id}/notes",
    responses={200: {"model": list[Note], "description": "the session's notes, oldest first"}},
)
def session_notes(session_id: Id, operator: CurrentOperator, db: DB) -> list[dict[str, Any]]:
    return sess.notes(db, sess.get(db, session_id))


@router.post(
    "/sessions/{session_id}/notes", status_code=201, responses={201: {"model": Note, "description": "the note as kept"}}
)
def add_session_note(session_id: Id, body: NoteIn, operator: CurrentOperator, db: DB) -> dict[str, Any]:
    """The experimenter's note, stamped with who, when, the session's state and the running trial."""
    note = sess.add_note(db, sess.get(db, session_id), body.text, operator.username)
    db.commit()
    return note


@router.post(
    "/sessions/{session_id}/trials", status_code=201, responses={201: {"model": Attempt, "description": "the attempt"}}
)
def start_trial(session_id: Id, body: TrialStartIn, operator: CurrentOperator, service: Trials) -> dict[str, Any]:
    """Start the block's next trial (or ``schedule_index``), or a practice trial in competency training."""
    return service.start(
        session_id,
        operator.username,
        schedule_index=body.schedule_index,
        task=body.task,
        direction=body.direction,
        leader=body.leader,
        participant_model=body.participant_model,
    )


@router.post(
    "/sessions/{session_id}/trials/{schedule_index}/exclude",
    responses={200: {"model": SessionView, "description": "the session"}},
)
def exclude_trial(
    session_id: Id,
    schedule_index: Annotated[int, Path(ge=0, le=10_000)],
    body: ExcludeIn,
    operator: CurrentOperator,
    service: Trials,
) -> dict[str, Any]:
    """Leave a scheduled trial of the current block out, with a reason (audited): the block goes
    on without it and the results count it as excluded. 409 while it runs or once it completed."""
    return service.exclude(session_id, schedule_index, operator.username, body.reason)


@router.post(
    "/sessions/{session_id}/surveys",
    status_code=201,
    responses={201: {"model": SurveyAnswer, "description": "the survey as stored"}},
)
def submit_survey(session_id: Id, body: SurveyIn, operator: CurrentOperator, db: DB) -> dict[str, Any]:
    """Enter a survey for the participant (e.g. from paper); the participant's link does the same."""
    s = sess.get(db, session_id, lock=True)
    row, _ = surveys.submit(db, s, body.survey_index, body.answers, operator.username)
    db.commit()
    return surveys.view(row)


@router.get("/trials/{attempt_id}", responses={200: {"model": Attempt, "description": "the attempt"}})
def get_trial(attempt_id: Id, operator: CurrentOperator, db: DB) -> dict[str, Any]:
    return sess.attempt_view(trials.get(db, attempt_id))


@router.get(
    "/trials/{attempt_id}/series", responses={200: {"model": TrialSeriesView, "description": "the trial's series"}}
)
def trial_series(
    attempt_id: Id,
    request: Request,
    operator: CurrentOperator,
    db: DB,
    points: Annotated[int, Query(ge=10, le=5000)] = 600,
) -> dict[str, Any]:
    """The recorded trial as the console's card and replay draw it, thinned to about ``points``
    samples: the board's pose, the task's coordinate against its minimum-jerk reference, the
    partner's torques at the board centre, the board's twist and the controller's modes.
    404 when the attempt recorded no file or it is gone; 422 when the file cannot be read."""
    return trials.file_view(trials.get(db, attempt_id), request.app.state.settings.data_dir, points)


@router.post(
    "/trials/{attempt_id}/view", responses={200: {"model": ViewShown, "description": "where the view was put"}}
)
def trial_view(
    attempt_id: Id, body: ViewAtIn, request: Request, operator: CurrentOperator, service: Trials, db: DB
) -> dict[str, Any]:
    """Between trials, put the live 3D view where this recorded trial was at ``t_s`` (the
    console's replay drives it): the board, the base, the leader's figure. ``shown`` is false
    while a trial runs (the view shows that one) or without a 3D view."""
    return trials.show_in_view(
        trials.get(db, attempt_id), request.app.state.settings.data_dir, body.t_s, service.runner
    )


@router.get(
    "/trials/{attempt_id}/file",
    response_class=Response,
    responses={200: {"content": {media: {} for media, _ in FILE_FORMATS.values()}}},
)
def trial_file(
    attempt_id: Id,
    request: Request,
    operator: CurrentOperator,
    db: DB,
    format: Literal["arrow", "csv", "parquet", "mcap"] = "parquet",
) -> Response:
    """The trial's recorded samples as one table with units in the column names (``t_s``,
    ``fx_n``, ``tz_nm``, ...): an Arrow IPC file, a CSV or a Parquet file, each read by pandas in
    one call (see :mod:`server.analysis.trialfile`); or as MCAP with Foxglove's schemas (the
    board's and the base's frames, the wrenches, the joint states, the modes as a log: see
    :mod:`server.analysis.trialmcap`), which opens in Foxglove."""
    a = trials.get(db, attempt_id)
    data = trials.download(a, request.app.state.settings.data_dir, format)
    media, ext = FILE_FORMATS[format]
    headers = {"Content-Disposition": f'attachment; filename="{a.trial_key}.{ext}"', "Cache-Control": "no-store"}
    if format == "csv" and "gzip" in request.headers.get("accept-encoding", "").lower():
        data = gzip.compress(
            data, compresslevel=5
        )  # CSV is text: compressed on the wire (Arrow and Parquet are in the file)
        headers["Content-Encoding"] = "gzip"
        headers["Vary"] = "Accept-Encoding"
    return Response(data, media_type=media, headers=headers)


@router.post("/trials/{attempt_id}/stop", responses={200: {"model": Attempt, "description": "the attempt"}})
def stop_trial(attempt_id: Id, body: ReasonIn, operator: CurrentOperator, service: Trials) -> dict[str, Any]:
    return service.stop(attempt_id, operator.username, body.reason)


@router.post("/trials/{attempt_id}/complete", responses={200: {"model": Attempt, "description": "the attempt"}})
def complete_trial(attempt_id: Id, body: ReasonIn, operator: CurrentOperator, service: Trials) -> dict[str, Any]:
    """End the running trial as completed (the participant has reached the goal): for a real or
    interactive leader, whom the lab cannot ask whether they are done."""
    return service.complete(attempt_id, operator.username, body.reason)


@router.post("/trials/{attempt_id}/invalidate", responses={200: {"model": Attempt, "description": "the attempt"}})
def invalidate_trial(attempt_id: Id, body: ReasonIn, operator: CurrentOperator, service: Trials) -> dict[str, Any]:
    """Mark an attempt invalid (it stays on record); the trial is then run again."""
    return service.invalidate(attempt_id, operator.username, body.reason)


@router.get(
    "/control", responses={200: {"model": ControlStatus, "description": "the control process and the E-STOP latch"}}
)
def control_status(request: Request, operator: CurrentOperator, service: Trials) -> dict[str, Any]:
    return {
        **service.runner.status(),
        "site": service.site,
        "estop": service.estop_state(),
        "estop_url": request.app.state.estop_url,
        "trial_ends_pending": service.pending_ends,
    }


ESTOP_BODY = {
    "content": {
        "application/json": {"schema": {"type": "object", "properties": {"reason": {"type": "string"}}}},
        "text/plain": {"schema": {"type": "string"}},
    },
    "required": False,
}


@router.post(
    "/control/estop",
    openapi_extra={"requestBody": ESTOP_BODY},
    responses={
        200: {"model": EstopPressed, "description": "the robot was told to stop; the latch is set"},
        403: {"model": Problem, "description": "a page of another origin, or a caller outside estop_networks"},
        429: {
            "model": Problem,
            "description": "the robot was told to stop all the same; this press is neither latched nor audited "
            "(too many from this caller): detail, sent, error, estop, stop_sent_ms",
        },
    },
)
async def estop(request: Request) -> JSONResponse:
    """Stop the robot now. It accepts anything (no body, any content type, any reason, kept to
    500 characters) and always stops. No sign-in is needed from the addresses in
    ``estop_networks`` (loopback and the lab's private networks by default): an expired session
    must never keep the experimenter from it; elsewhere an operator's token is. Each caller may
    press it ``estop_rate`` times; past that the robot is still told to stop, but the press is
    answered 429 and neither latched nor audited again. The caller (the TCP peer, or behind a
    trusted proxy the forwarded address) is audited. From a browser page, only this server's console
    may press it. The answer does not wait for the database: the latch is in the E-STOP journal and
    the audit row follows. The E-STOP's own listener (``estop_url`` in ``GET /api/control``) does
    the same on threads of its own. See :mod:`server.core.estop`."""
    t0 = time.perf_counter()
    gate: EstopGate = request.app.state.estop_gate
    service: TrialService = request.app.state.trials
    origin = request.headers.get("origin")
    if origin is not None and not same_origin(request):
        return JSONResponse(
            {
                "detail": f"an E-STOP from the page {origin} is refused: only this server's console (or a script, a "
                "button, a pedal) may press it"
            },
            status_code=403,
        )
    caller = gate.caller(request.client.host if request.client else None, request.headers.get("x-forwarded-for"))
    if not gate.may_press(caller, signed_in=operator_token_valid(request)):
        return JSONResponse(
            {
                "detail": f"E-STOP without signing in is allowed from the lab's networks only (not {caller}): sign in, "
                "or add it to estop_networks"
            },
            status_code=403,
        )
    reason = reason_of(await read_some(request.stream()), request.headers.get("content-type"))
    error = service.send_estop(reason)  # first, on the event loop: nothing queues in front of it
    sent_ms = round(1000.0 * (time.perf_counter() - t0), 3)  # after the route began (not its wait for the loop)
    if not gate.take(caller):  # stopped all the same; not latched and audited again
        body = {
            "detail": f"too many E-STOPs (from {caller}, or from all callers together); the robot was told to stop",
            "sent": error is None,
            "error": error,
            "estop": service.estop_state(),
            "stop_sent_ms": sent_ms,
        }
        return JSONResponse(body, status_code=429, headers={"Retry-After": str(gate.retry_after_s(caller))})
    # The journal's fsync on the event loop (a few ms, only for a press): no thread pool to wait for.
    return JSONResponse({**service.record_estop(f"estop@{caller}", reason, error), "stop_sent_ms": sent_ms})


@router.post("/control/estop/reset", responses={200: {"model": EstopState, "description": "the latch, released"}})
def reset_estop(body: EstopResetIn, operator: CurrentOperator, service: Trials) -> dict[str, Any]:
    """Release a latched E-STOP so that trials can start again; the reason is audited."""
    return service.reset_estop(operator.username, body.reason)
