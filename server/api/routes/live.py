"""Live updates as Server-Sent Events: the console's stream and a participant link's."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Path, Query, Request
from sse_starlette import EventSourceResponse
from starlette.concurrency import run_in_threadpool

from control.controllers.evic import EVICConfig
from server.api.deps import CurrentOperator, Trials, check_link
from server.core.db import Database
from server.live import EVENT_TYPES, LiveHub, StreamLimit, event_stream
from server.schemas import Problem

router = APIRouter(tags=["live"])


def _stream(
    request: Request, audience: str, owner: str, hello: dict[str, Any], types: frozenset[str] | None = None
) -> EventSourceResponse:
    hub: LiveHub = request.app.state.hub
    try:
        sub = hub.subscribe(audience, types, owner)
    except StreamLimit as exc:
        raise HTTPException(429, str(exc), headers={"Retry-After": "5"}) from None
    return event_stream(hub.stream(sub, hello))


def _types(events: str | None) -> frozenset[str] | None:
    if events is None:
        return None
    wanted = frozenset(e.strip() for e in events.split(",") if e.strip())
    unknown = sorted(wanted - set(EVENT_TYPES))
    if unknown or not wanted:
        raise HTTPException(
            422, f"events: unknown type(s) {', '.join(unknown) or '(none given)'}; known: {', '.join(EVENT_TYPES)}"
        )
    return wanted


@router.get(
    "/api/live",
    response_class=EventSourceResponse,
    responses={
        200: {"description": "server-sent events, each a JSON object", "content": {"text/event-stream": {}}},
        401: {"model": Problem, "description": "not signed in"},
        422: {"model": Problem, "description": "an unknown event type"},
    },
)
async def live(
    request: Request,
    operator: CurrentOperator,
    service: Trials,
    events: str | None = Query(
        None,
        description="comma-separated event types to receive (telemetry, changed, safety); all by default; hello always",
    ),
) -> EventSourceResponse:
    """The console's stream: ``hello``, then ``telemetry``, ``changed`` and ``safety`` events
    (``?events=changed``: only those; a script waiting for a trial's end needs no telemetry)."""
    types = _types(events)
    evic = EVICConfig()
    hello = {
        "operator": operator.username,
        "control": service.runner.status(),
        "thresholds": {"tau_z_nm": evic.tau_z_threshold_nm, "tau_x_nm": evic.tau_x_threshold_nm},
    }
    return _stream(request, "operator", f"operator:{operator.id}", hello, types)


@router.get(
    "/api/participant/{token}/live",
    response_class=EventSourceResponse,
    tags=["participant"],
    responses={
        200: {"description": "server-sent events, each a JSON object", "content": {"text/event-stream": {}}},
        403: {"model": Problem, "description": "the link is not valid"},
        429: {"model": Problem, "description": "too many streams open for this link"},
    },
)
async def participant_live(request: Request, token: Annotated[str, Path(max_length=400)]) -> EventSourceResponse:
    """A participant page's stream: ``changed`` events only (nothing about the robot). The link
    is checked in a database session closed before the stream starts (an open stream holds no
    connection); revoking the link ends its streams."""

    def identify() -> tuple[int, str]:
        database: Database = request.app.state.database
        with database.session() as db:
            participant = check_link(request.app.state.signer, db, token)
            return participant.id, participant.code

    pid, code = await run_in_threadpool(identify)
    return _stream(request, "participant", f"participant:{pid}", {"participant": code})
