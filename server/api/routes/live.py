"""Live updates as Server-Sent Events: the console's stream and a participant link's."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import StreamingResponse

from control.controllers.evic import EVICConfig
from server.api.deps import CurrentOperator, LinkParticipant, Trials
from server.live import LiveHub

router = APIRouter(tags=["live"])
SSE_HEADERS = {"Cache-Control": "no-store", "X-Accel-Buffering": "no"}


def _stream(request: Request, audience: str, hello: dict[str, Any]) -> StreamingResponse:
    hub: LiveHub = request.app.state.hub
    sub = hub.subscribe(audience)
    return StreamingResponse(hub.stream(sub, hello, request.is_disconnected), media_type="text/event-stream", headers=SSE_HEADERS)


@router.get("/api/live", response_class=StreamingResponse)
async def live(request: Request, operator: CurrentOperator, service: Trials) -> StreamingResponse:
    """The console's stream: ``hello``, then ``telemetry``, ``changed`` and ``safety`` events."""
    evic = EVICConfig()
    hello = {
        "operator": operator.username,
        "control": service.runner.status(),
        "thresholds": {"tau_z_nm": evic.tau_z_threshold_nm, "tau_x_nm": evic.tau_x_threshold_nm},
    }
    return _stream(request, "operator", hello)


@router.get("/api/participant/{token}/live", response_class=StreamingResponse, tags=["participant"])
async def participant_live(request: Request, participant: LinkParticipant) -> StreamingResponse:
    """A participant page's stream: ``changed`` events only (nothing about the robot)."""
    return _stream(request, "participant", {"participant": participant.code})
