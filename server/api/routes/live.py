"""Live updates as Server-Sent Events: the console's stream and a participant link's."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from sse_starlette import EventSourceResponse

from control.controllers.evic import EVICConfig
from server.api.deps import CurrentOperator, LinkParticipant, Trials
from server.live import LiveHub, event_stream
from server.schemas import Problem

router = APIRouter(tags=["live"])


def _stream(request: Request, audience: str, hello: dict[str, Any]) -> EventSourceResponse:
    hub: LiveHub = request.app.state.hub
    return event_stream(hub.stream(hub.subscribe(audience), hello))


@router.get("/api/live", response_class=EventSourceResponse, responses={401: {"model": Problem, "description": "not signed in"}})
async def live(request: Request, operator: CurrentOperator, service: Trials) -> EventSourceResponse:
    """The console's stream: ``hello``, then ``telemetry``, ``changed`` and ``safety`` events."""
    evic = EVICConfig()
    hello = {
        "operator": operator.username,
        "control": service.runner.status(),
        "thresholds": {"tau_z_nm": evic.tau_z_threshold_nm, "tau_x_nm": evic.tau_x_threshold_nm},
    }
    return _stream(request, "operator", hello)


@router.get("/api/participant/{token}/live", response_class=EventSourceResponse, tags=["participant"], responses={403: {"model": Problem, "description": "the link is not valid"}})
async def participant_live(request: Request, participant: LinkParticipant) -> EventSourceResponse:
    """A participant page's stream: ``changed`` events only (nothing about the robot)."""
    return _stream(request, "participant", {"participant": participant.code})
