"""What the browser pages need from the server: pages, live events, notes, QR, balance, results."""

from __future__ import annotations

import asyncio
import threading
from typing import Any

from fastapi.testclient import TestClient

from control.runtime import messages as m
from server.live import PENDING, LiveHub, sse
from tests.server.conftest import Lab
from tests.server.test_api import ANSWERS, enrolled_in_block_1, enrolled_in_competency, run_block


def bearer(lab: Lab) -> dict[str, str]:
    return {"Authorization": f"Bearer {lab.api.token}"}


def test_pages_are_served_from_this_server_only(lab: Lab) -> None:
    http = TestClient(lab.app)
    for path in ("/", "/p/some-token", "/p/some-token/leader"):
        page = http.get(path)
        assert page.status_code == 200
        csp = page.headers["content-security-policy"]
        assert "default-src 'self'" in csp
        assert "script-src 'self'" in csp
        assert page.headers["cache-control"] == "no-store"
        assert "http" not in page.text.replace("http-equiv", "")  # no CDN, nothing absolute
    for asset in ("comanip.js", "console.js", "plot.js", "survey.js", "leader.js", "comanip.css", "favicon.svg"):
        assert http.get(f"/static/{asset}").status_code == 200
    assert http.get("/p/some-token").headers["referrer-policy"] == "no-referrer"  # the token stays out of Referer


def test_writes_announce_a_change_to_live_pages_and_reads_do_not(lab: Lab) -> None:
    hub: LiveHub = lab.app.state.hub
    before = hub.published
    lab.api.request("GET", "/api/studies")
    assert hub.published == before
    lab.api.enrol("hri")
    assert hub.published == before + 1
    anonymous = TestClient(lab.app)
    assert anonymous.post("/api/studies/hri/participants").status_code == 401
    assert hub.published == before + 1  # refused writes announce nothing


def test_a_trial_end_from_the_control_process_is_announced(lab: Lab) -> None:
    assert lab.control is not None
    p = enrolled_in_competency(lab)
    lab.api.start_trial(p["session_id"], task="translation", direction="left")
    hub: LiveHub = lab.app.state.hub
    before = hub.published
    lab.control.finish()
    assert hub.published == before + 1


def test_the_hub_fans_out_from_other_threads_filters_participants_and_drops_the_oldest() -> None:
    async def scenario() -> dict[str, Any]:
        hub = LiveHub(telemetry_hz=1000.0)
        operator, participant = hub.subscribe("operator"), hub.subscribe("participant")
        telemetry = m.Telemetry(
            trial_id="t1",
            t=0.5,
            board_pose=[],
            board_twist=[0.1] * 6,
            wrench=[0.0] * 6,
            base_twist=[0.0] * 3,
            mode="stop",
        )

        def send() -> None:
            hub.on_control_event(telemetry)
            hub.changed(session_id=3)

        sender = threading.Thread(target=send)
        sender.start()
        sender.join()
        await asyncio.sleep(0.05)

        def drain(sub: Any) -> list[str]:
            return [e["type"] for e in sub.drain()]

        got: dict[str, Any] = {"operator": drain(operator), "participant": drain(participant)}
        for i in range(300):
            hub.changed(n=i)
        for i in range(5):  # telemetry is coalesced: only the newest snapshot waits
            hub.publish({"type": "telemetry", "n": i})
        await asyncio.sleep(0.05)
        waiting = operator.drain()
        got["kept"] = sum(1 for e in waiting if e["type"] == "changed")
        got["first_kept"] = waiting[0]["n"]
        got["telemetry"] = [e["n"] for e in waiting if e["type"] == "telemetry"]
        got["dropped"] = operator.dropped
        hub.unsubscribe(operator)
        hub.unsubscribe(participant)
        got["left"] = hub.subscribers
        return got

    got = asyncio.run(scenario())
    assert sorted(got["operator"]) == ["changed", "telemetry"]
    assert got["participant"] == ["changed"]  # a participant's page learns nothing about the robot
    assert got["kept"] == PENDING
    assert got["first_kept"] == 300 - PENDING
    assert got["telemetry"] == [4]  # the newest; the four before it were superseded
    assert got["dropped"] == 300 - PENDING + 4
    assert got["left"] == 0


def test_telemetry_is_thinned_to_the_hub_rate() -> None:
    hub = LiveHub(telemetry_hz=10.0)
    telemetry = m.Telemetry(trial_id="t1", t=0.0, board_pose=[], board_twist=[], wrench=[], base_twist=[], mode="stop")
    for _ in range(50):
        hub.on_control_event(telemetry)
    assert hub.published == 1


def test_sse_frames_name_the_event_and_carry_json() -> None:
    text = sse({"type": "changed", "session_id": 4}, retry_ms=1000).encode().decode()
    assert text == 'event: changed\ndata: {"type":"changed","session_id":4}\nretry: 1000\n\n'


def test_the_live_streams_need_an_operator_or_a_valid_link(lab: Lab) -> None:
    anonymous = TestClient(lab.app)
    assert anonymous.get("/api/live").status_code == 401
    assert anonymous.get("/api/participant/forged/live").status_code == 403


def test_notes_are_kept_with_who_when_the_state_and_the_running_trial(lab: Lab) -> None:
    assert lab.control is not None
    p = enrolled_in_block_1(lab)
    sid = p["session_id"]
    lab.api.request("POST", f"/api/sessions/{sid}/notes", json={"text": "  before the first trial  "})
    trial = lab.api.start_trial(sid)
    lab.api.request("POST", f"/api/sessions/{sid}/notes", json={"text": "participant stumbled"})
    lab.control.finish()
    notes = lab.api.request("GET", f"/api/sessions/{sid}/notes")
    assert [n["text"] for n in notes] == ["before the first trial", "participant stumbled"]
    assert notes[0]["trial_key"] is None
    assert notes[1]["trial_key"] == trial["trial_key"]
    assert {n["by"] for n in notes} == {"admin"}
    assert {n["state"] for n in notes} == {"block_1"}
    response = lab.http.post(f"/api/sessions/{sid}/notes", json={"text": "   "}, headers=bearer(lab))
    assert response.status_code == 422


def test_the_session_view_lists_practice_attempts_and_the_running_one(lab: Lab) -> None:
    assert lab.control is not None
    p = enrolled_in_competency(lab)
    sid = p["session_id"]
    practice = lab.api.start_trial(sid, task="rotation", direction="cw")
    view = lab.api.session(sid)
    assert view["running"] is not None
    assert view["running"]["id"] == practice["id"]
    assert [a["id"] for a in view["practice"]] == [practice["id"]]
    lab.control.finish()
    view = lab.api.session(sid)
    assert view["running"] is None
    assert view["practice"][0]["state"] == "completed"


def test_the_qr_code_is_an_svg_of_the_participants_link(lab: Lab) -> None:
    p = lab.api.enrol("hri")
    response = lab.http.get(f"/api/participants/{p['id']}/link/qr.svg", headers=bearer(lab))
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("image/svg+xml")
    assert response.text.startswith("<svg") and 'xmlns="http://www.w3.org/2000/svg"' in response.text  # noqa: PT018
    assert p["code"] in response.text  # its title names the participant, never the link's token alone
    assert TestClient(lab.app).get(f"/api/participants/{p['id']}/link/qr.svg").status_code == 401


def test_the_leader_instructions_give_start_and_goal_poses_in_practice_and_in_a_block(lab: Lab) -> None:
    assert lab.control is not None
    p = enrolled_in_competency(lab)
    token = lab.api.link(p["id"])
    anonymous = TestClient(lab.app)
    assert anonymous.get(f"/api/participant/{token}/instructions").json()["trial"] is None
    lab.api.start_trial(p["session_id"], task="rotation", direction="ccw")
    trial = anonymous.get(f"/api/participant/{token}/instructions").json()["trial"]
    assert trial["practice"] is True
    assert trial["task"] == "rotation"
    assert trial["start"][:2] == trial["goal"][:2]
    assert trial["goal"][2] > trial["start"][2]  # counter-clockwise
    assert "controller" not in trial
    lab.control.finish()
    lab.api.advance(p["session_id"], "competency_2")
    lab.api.advance(p["session_id"], "block_1")
    trial = anonymous.get(f"/api/participant/{token}/instructions").json()["trial"]
    assert trial["status"] == "to do"
    assert trial["start"] != trial["goal"]


def test_balance_counts_sessions_per_counterbalancing_cell(lab: Lab) -> None:
    for _ in range(8):
        lab.api.enrol("hri")
    balance = lab.api.request("GET", "/api/studies/hri/balance")
    assert balance["sessions"] == 8
    assert sum(balance["cells"].values()) == 8
    assert len(balance["cells"]) == 4  # 2 controller orders x 2 task orders
    assert balance["spread"] == 0  # 8 enrolments fill the 4 cells evenly
    assert sum(balance["competency"].values()) == 8


def test_results_summarise_the_analysed_completed_trials(lab: Lab) -> None:
    assert lab.control is not None
    p = enrolled_in_block_1(lab)
    sid = p["session_id"]
    run_block(lab, sid)
    lab.api.advance(sid, "survey_1")
    lab.api.participant_submit(lab.api.link(p["id"]), 1, ANSWERS)
    results = lab.api.request("GET", "/api/studies/hri/results")
    (study_rows, per_participant) = (results["study"], results["per_participant"])
    assert len(study_rows) == 2  # block 1: one controller, two task types
    assert {r["task"] for r in study_rows} == {"translation", "rotation"}
    for r in study_rows:
        assert r["trials"] == 2  # the study analyses the last 2 trials of each task type
        assert r["completion_time_s"] == {"n": 2, "mean": 7.5, "std": 0.0}
    assert [r["participant"] for r in per_participant] == [p["code"]] * 2


def test_a_participant_stream_carries_no_other_participants_trial_keys() -> None:
    import asyncio

    async def run() -> tuple[dict, dict]:
        hub = LiveHub()
        participant = hub.subscribe("participant")
        operator = hub.subscribe("operator")
        hub.changed(trial_key="hri-P-OTHER-t03-a1", session_id=9)
        await asyncio.sleep(0.01)
        return participant.drain()[0], operator.drain()[0]

    seen_by_participant, seen_by_operator = asyncio.run(run())
    assert seen_by_participant == {"type": "changed"}
    assert seen_by_operator == {"type": "changed", "trial_key": "hri-P-OTHER-t03-a1", "session_id": 9}
