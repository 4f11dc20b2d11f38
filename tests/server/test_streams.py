"""Live streams that cannot hurt the server: no database connection held by a
stream, caps per operator and per participant link, a revoked link's streams ended at once.

Reproduced first: 31 streams on one participant's link held the pool's 30 connections, and every
database route (the E-STOP's answer among them) answered 503; a revoked link's open stream kept
receiving events."""

from __future__ import annotations

from contextlib import ExitStack
from typing import Any

from fastapi.testclient import TestClient

from server.live import MAX_STREAMS_PER_OPERATOR, MAX_STREAMS_PER_PARTICIPANT
from tests.server.conftest import Lab


def open_stream(stack: ExitStack, client: TestClient, url: str, **kwargs: Any) -> Any:
    """An open SSE stream, read up to its ``hello``."""
    response = stack.enter_context(client.stream("GET", url, **kwargs))
    assert response.status_code == 200, response.read()
    lines = response.iter_lines()
    for line in lines:
        if line.startswith("event:"):
            assert line == "event: hello"
            break
    return lines


def test_participant_streams_hold_no_database_connection_are_capped_and_end_when_the_link_is_revoked(lab: Lab) -> None:
    p = lab.api.enrol("hri")
    token = lab.api.link(p["id"])
    pool = lab.app.state.database.engine.pool
    with ExitStack() as stack:
        streams = [
            open_stream(stack, lab.http, f"/api/participant/{token}/live") for _ in range(MAX_STREAMS_PER_PARTICIPANT)
        ]
        assert pool.checkedout() == 0  # was: one pooled connection per open stream
        refused = lab.http.get(f"/api/participant/{token}/live")
        assert refused.status_code == 429
        assert "live streams are open for this link already" in refused.json()["detail"]
        assert lab.api.request("GET", "/api/studies")  # the database routes still answer
        lab.api.revoke_link(p["id"])
        for lines in streams:  # each open stream of the old link ends (its iterator runs out)
            list(lines)
        assert lab.app.state.hub.subscribers == 0
    assert lab.http.get(f"/api/participant/{token}/live").status_code == 403  # and the old link opens no new one


def test_an_operator_may_open_a_handful_of_streams_not_hundreds(lab: Lab) -> None:
    with ExitStack() as stack:
        for _ in range(MAX_STREAMS_PER_OPERATOR):
            open_stream(
                stack, lab.http, "/api/live?events=changed", headers={"Authorization": f"Bearer {lab.api.token}"}
            )
        refused = lab.http.get("/api/live?events=changed", headers={"Authorization": f"Bearer {lab.api.token}"})
        assert refused.status_code == 429
        assert lab.app.state.hub.subscribers == MAX_STREAMS_PER_OPERATOR
