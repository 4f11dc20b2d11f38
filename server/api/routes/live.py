"""Live updates as Server-Sent Events: the console's stream and a participant link's."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Query, Request
from sse_starlette import EventSourceResponse

from control.controllers.evic import EVICConfig
from server.api.deps import CurrentOperator, LinkParticipant, Trials
from server.live import EVENT_TYPES, LiveHub, event_stream
from server.schemas import Problem

router = APIRouter(tags=["live"])


def _stream(request: Request, audience: str, hello: dict[str, Any], types: frozenset[str] | None = None) -> EventSourceResponse:
    hub: LiveHub = request.app.state.hub
    return event_stream(hub.stream(hub.subscribe(audience, types), hello))


def _types(events: str | None) -> frozenset[str] | None:
    if events is None:
        return None
    wanted = frozenset(e.strip() for e in events.split(",") if e.strip())
    unknown = sorted(wanted - set(EVENT_TYPES))
    if unknown or not wanted:
        raise HTTPException(422, f"events: unknown type(s) {', '.join(unknown) or '(none given)'}; known: {', '.join(EVENT_TYPES)}")
    return wanted


@router.get("/api/live", response_class=EventSourceResponse, responses={401: {"model": Problem, "description": "not signed in"}, 422: {"model": Problem, "description": "an unknown event type"}})
async def live(
    request: Request,
    operator: CurrentOperator,
    service: Trials,
    events: str | None = Query(None, description="comma-separated event types to receive (telemetry, changed, safety); all by default; hello always"),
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
    return _stream(request, "operator", hello, types)


@router.get("/api/participant/{token}/live", response_class=EventSourceResponse, tags=["participant"], responses={403: {"model": Problem, "description": "the link is not valid"}})
async def participant_live(request: Request, participant: LinkParticipant) -> EventSourceResponse:
    """A participant page's stream: ``changed`` events only (nothing about the robot)."""
    return _stream(request, "participant", {"participant": participant.code})
