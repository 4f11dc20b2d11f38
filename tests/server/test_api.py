"""The study-protocol server through its REST API, on SQLite and on a real PostgreSQL server."""

from __future__ import annotations

import threading
from datetime import datetime, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from server.client import ApiError, Enrolment, SessionView
from server.models import AuditEntry, TrialAttempt
from server.models.tables import ImmutableRowError
from server.runner import RunnerError
from tests.server.conftest import Lab

DEMOGRAPHICS = {
    "age": 27,
    "gender": "female",
    "handedness": "right",
    "field_of_study": "mechanical engineering",
    "robot_familiarity": 2,
}
ANSWERS = {
    k: 4
    for k in (
        "helpful",
        "fast_enough",
        "too_slow",
        "confusing",
        "correct_task",
        "safe",
        "correct_speed",
        "correct_direction",
        "good_force_amount",
        "predictable",
        "better_than_alone",
        "equal_share",
    )
}


def enrolled_in_competency(lab: Lab) -> Enrolment:
    p = lab.api.enrol("hri")
    lab.api.consent(p["id"], "2024-01")
    p = lab.api.demographics(p["id"], **DEMOGRAPHICS)
    assert p["state"] == "competency_1"
    return p


def enrolled_in_block_1(lab: Lab) -> Enrolment:
    p = enrolled_in_competency(lab)
    lab.api.advance(p["session_id"], "competency_2")
    lab.api.advance(p["session_id"], "block_1")
    return p


def run_block(lab: Lab, session_id: int) -> None:
    assert lab.control is not None
    while True:
        s = lab.api.session(session_id)
        if s["can_advance"]:
            return
        t = lab.api.start_trial(session_id)
        lab.control.finish()
        assert lab.api.trial(t["id"])["state"] == "completed"


def test_operator_routes_refuse_without_credentials(lab: Lab):
    anonymous = TestClient(lab.app)
    checked = 0
    for path, operations in lab.app.openapi()["paths"].items():
        if path.startswith(("/api/participant/{token}", "/api/health", "/api/auth/login", "/api/control/estop")):
            continue
        for method in operations:
            url = path.replace("{key}", "hri").replace("{table}", "trials")
            url = (
                url.replace("{participant_id}", "1")
                .replace("{session_id}", "1")
                .replace("{attempt_id}", "1")
                .replace("{schedule_index}", "0")
            )
            response = anonymous.request(method, url, json={})
            assert response.status_code == 401, (method, url, response.status_code)
            checked += 1
    assert checked >= 20
    assert anonymous.get("/api/studies", headers={"Authorization": "Bearer forged.token"}).status_code == 401


LAB_CONSOLE = ("192.168.10.20", 50000)  # a console on the lab's network


def test_the_estop_works_without_signing_in_and_is_audited(lab: Lab):
    assert lab.control is not None
    response = TestClient(lab.app, client=LAB_CONSOLE).post("/api/control/estop", json={"reason": "participant let go"})
    assert response.status_code == 200
    assert response.json()["sent"] is True
    assert lab.control.estops == ["participant let go"]
    assert lab.app.state.trials.audits.flush(10.0)  # the press's row comes from its own thread
    log = lab.api.request("GET", "/api/audit", params={"entity": "control"})
    assert log[-1]["action"] == "control.estop"
    assert log[-1]["actor"] == "estop@192.168.10.20"


def test_an_estop_latches_until_an_operator_resets_it_with_a_reason(lab: Lab):
    p = lab.api.enrol("hri")
    lab.api.consent(p["id"], "v1")
    lab.api.demographics(p["id"], age=30, gender="x", handedness="right", field_of_study="y", robot_familiarity=2)
    assert lab.api.control()["estop"]["latched"] is False
    pressed = (
        TestClient(lab.app, client=LAB_CONSOLE).post("/api/control/estop", json={"reason": "participant let go"}).json()
    )
    assert pressed["estop"]["latched"] is True
    latch = lab.api.control()["estop"]
    assert latch["latched"] is True
    assert latch["reason"] == "participant let go"
    assert latch["by"].startswith("estop@")
    with pytest.raises(ApiError) as refused:
        lab.api.start_trial(p["session_id"], task="translation", direction="left")
    assert refused.value.status == 409
    assert "E-STOP is latched" in str(refused.value)
    with pytest.raises(ApiError) as unsaid:
        lab.api.request("POST", "/api/control/estop/reset", json={})
    assert unsaid.value.status == 422  # a reason is required
    assert (
        TestClient(lab.app).post("/api/control/estop/reset", json={"reason": "checked the robot"}).status_code == 401
    )  # operators only
    released = lab.api.request("POST", "/api/control/estop/reset", json={"reason": "participant rested, robot checked"})
    assert released["latched"] is False
    log = lab.api.request("GET", "/api/audit", params={"entity": "control"})
    assert [e["action"] for e in log[-2:]] == ["control.estop", "control.estop_reset"]
    assert log[-1]["actor"] == "admin"
    assert log[-1]["after"]["reason"] == "participant rested, robot checked"
    with pytest.raises(ApiError) as again:
        lab.api.request("POST", "/api/control/estop/reset", json={"reason": "twice"})
    assert again.value.status == 409  # nothing is latched now
    t = lab.api.start_trial(p["session_id"], task="translation", direction="left")
    assert t["state"] == "running"


def test_signing_out_revokes_the_operators_tokens_and_new_operators_can_sign_in(lab: Lab):
    created = lab.api.request(
        "POST", "/api/auth/operators", json={"username": "alice", "password": "correct horse battery"}
    )
    assert created["username"] == "alice"
    alice = TestClient(lab.app)
    token = alice.post("/api/auth/login", json={"username": "alice", "password": "correct horse battery"}).json()[
        "token"
    ]
    bearer = {"Authorization": f"Bearer {token}"}
    assert alice.get("/api/auth/me", headers=bearer).json()["username"] == "alice"
    script = (
        TestClient(lab.app)
        .post("/api/auth/login", json={"username": "alice", "password": "correct horse battery"})
        .json()["token"]
    )
    script_bearer = {"Authorization": f"Bearer {script}"}
    assert alice.post("/api/auth/logout", headers=bearer).json()["everywhere"] is False
    assert TestClient(lab.app).get("/api/auth/me", headers=bearer).status_code == 401
    # Alice's other sign-in (a script) goes on; signing out everywhere ends it too.
    assert TestClient(lab.app).get("/api/auth/me", headers=script_bearer).json()["username"] == "alice"
    assert lab.api.request("GET", "/api/auth/me")["username"] == "admin"  # other operators stay signed in
    assert (
        TestClient(lab.app)
        .post("/api/auth/logout", params={"everywhere": "true"}, headers=script_bearer)
        .json()["everywhere"]
        is True
    )
    assert TestClient(lab.app).get("/api/auth/me", headers=script_bearer).status_code == 401
    assert lab.api.request("GET", "/api/auth/me")["username"] == "admin"


def test_a_start_the_control_process_refuses_for_an_unreleased_estop_is_a_conflict(lab: Lab):
    """Pressed while the start was on its way (the server had not yet learnt of the press): the
    worker refuses the start (control/runtime/worker.py) and the operator is told 409, the
    E-STOP, not 503, the control process unavailable; the attempt is kept as aborted. A press
    the server had not heard of at all (the listener's word lost, or over its rate limit) is
    latched and audited then, and the operator's reset releases it in the worker."""
    assert lab.control is not None
    sid = enrolled_in_competency(lab)["session_id"]
    lab.control.refuse = RunnerError(
        "the control process refused the trial: start_trial: the E-STOP was pressed", held_presses=["p1"]
    )
    with pytest.raises(ApiError) as refused:
        lab.api.start_trial(sid, task="rotation", direction="ccw")
    assert refused.value.status == 409
    assert "E-STOP was pressed" in str(refused.value)
    practice = lab.api.session(sid)["practice"]
    assert [(a["state"], "E-STOP was pressed" in (a["reason"] or "")) for a in practice] == [("aborted", True)]
    assert lab.api.control()["estop"]["latched"] is True
    assert lab.app.state.trials.audits is None or lab.app.state.trials.audits.flush(10.0)
    rows = [
        e for e in lab.api.request("GET", "/api/audit", params={"entity": "control"}) if e["action"] == "control.estop"
    ]
    assert "held by the control process" in rows[-1]["after"]["reason"]
    lab.api.request("POST", "/api/control/estop/reset", json={"reason": "robot checked"})
    assert lab.control.released == [["p1"]]
    lab.control.refuse = "the control process is gone"
    with pytest.raises(ApiError) as unavailable:
        lab.api.start_trial(sid, task="rotation", direction="ccw")
    assert unavailable.value.status == 503


def test_wrong_password_is_refused_and_audited(lab: Lab):
    anonymous = TestClient(lab.app)
    assert anonymous.post("/api/auth/login", json={"username": "admin", "password": "nope"}).status_code == 401
    with lab.app.state.database.session() as db:
        assert db.scalar(select(AuditEntry).where(AuditEntry.action == "auth.login_failed")) is not None


def test_a_whole_session_runs_the_protocol_in_order(lab: Lab):
    assert lab.control is not None
    p = enrolled_in_competency(lab)
    sid = p["session_id"]
    schedule = lab.api.session(sid)["schedule"]
    # competency training: practice trials with the first controller of the order
    practice = lab.api.start_trial(sid, task="rotation", direction="ccw")
    assert practice["schedule_index"] == -1
    assert practice["spec"]["label"] == schedule["competency_order"][0]
    lab.control.finish()
    lab.api.advance(sid, "competency_2")
    lab.api.advance(sid, "block_1")
    run_block(lab, sid)
    first = [r for r in lab.control.requests if r.trial_key.endswith("a1") and "practice" not in r.trial_key]
    assert len(first) == 12
    assert {r.controller for r in first} == {"nnpc" if schedule["controller_order"][0] == "A" else "evic"}
    kinds = [r.task for r in first]
    assert kinds == [schedule["task_order"][0]] * 6 + [schedule["task_order"][1]] * 6
    lab.api.advance(sid, "survey_1")
    token = lab.api.link(p["id"])
    form = lab.api.participant_survey(token)
    assert form["survey_index"] == 1
    assert len(form["instrument"]["items"]) == 12
    assert form["label"] == schedule["controller_order"][0]
    lab.api.participant_submit(token, 1, ANSWERS)
    assert lab.api.session(sid)["state"] == "block_2"
    run_block(lab, sid)
    lab.api.advance(sid, "survey_2")
    lab.api.submit_survey(sid, 2, ANSWERS)
    assert lab.api.session(sid)["state"] == "debrief"
    done = lab.api.advance(sid, "complete")
    assert done["state"] == "complete"
    assert done["next"] is None
    # The participant's link ends with the session.
    ended = TestClient(lab.app).get(f"/api/participant/{token}")
    assert ended.status_code == 403
    assert "expired" in ended.json()["detail"]
    trials = lab.api.export("hri", "trials")
    assert sum(t["analysed"] for t in trials) == 2 * 2 * 2  # last 2 of each task type, per controller


def test_every_illegal_transition_answers_409_with_what_is_allowed(lab: Lab):
    p = lab.api.enrol("hri")
    sid = p["session_id"]
    states = lab.api.session(sid)["states"]
    for target in [*states, "nonsense"]:
        with pytest.raises(ApiError) as err:
            lab.api.advance(sid, target)
        assert err.value.status == 409
        assert "consent" in str(err.value.detail)  # what is missing or allowed next
    lab.api.consent(p["id"], "v1")
    lab.api.demographics(p["id"], **DEMOGRAPHICS)
    lab.api.advance(sid, "competency_2")
    lab.api.advance(sid, "block_1")
    with pytest.raises(ApiError) as err:
        lab.api.advance(sid, "survey_1")
    assert err.value.status == 409
    assert "12 trial(s) of block 1 still to complete" in err.value.detail
    with pytest.raises(ApiError) as err:
        lab.api.advance(sid, "block_2")
    assert err.value.status == 409
    assert "allowed next: survey_1" in err.value.detail


def test_an_aborted_or_invalid_trial_is_repeated_as_a_new_attempt(lab: Lab):
    assert lab.control is not None
    p = enrolled_in_block_1(lab)
    sid = p["session_id"]
    t1 = lab.api.start_trial(sid)
    lab.control.finish("aborted", "safety stop: wrench limit")
    t1 = lab.api.trial(t1["id"])
    assert t1["state"] == "aborted"
    assert "wrench limit" in (t1["reason"] or "")
    t2 = lab.api.start_trial(sid)
    assert (t2["schedule_index"], t2["attempt"]) == (t1["schedule_index"], 2)
    lab.control.finish()
    lab.api.invalidate(t2["id"], "leader let go of the handle")
    t3 = lab.api.start_trial(sid)
    assert (t3["schedule_index"], t3["attempt"]) == (t1["schedule_index"], 3)
    lab.control.finish()
    attempts = lab.api.session(sid)["trials"][0]["attempts"]
    assert [a["state"] for a in attempts] == ["aborted", "invalid", "completed"]
    with pytest.raises(ApiError) as err:
        lab.api.invalidate(t1["id"], "again")
    assert err.value.status == 409


def test_concurrent_starts_and_stops_leave_exactly_one_running_trial(lab: Lab):
    assert lab.control is not None
    sessions = []
    for _ in range(3):
        p = enrolled_in_block_1(lab)
        sessions.append(p["session_id"])
    results: list[int] = []
    barrier = threading.Barrier(9)

    def start(sid: int) -> None:
        barrier.wait()
        response = lab.http.post(
            f"/api/sessions/{sid}/trials", json={}, headers={"Authorization": f"Bearer {lab.api.token}"}
        )
        results.append(response.status_code)

    threads = [threading.Thread(target=start, args=(sid,)) for sid in sessions for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(results) == [201] + [409] * 8
    with lab.app.state.database.session() as db:
        running = list(db.scalars(select(TrialAttempt).where(TrialAttempt.state == "running")))
    assert len(running) == 1
    # concurrent stops of that trial: it ends once; the rest are told it is no longer running
    codes: list[int] = []
    stop_barrier = threading.Barrier(4)

    def stop() -> None:
        stop_barrier.wait()
        codes.append(
            lab.http.post(
                f"/api/trials/{running[0].id}/stop",
                json={"reason": "test"},
                headers={"Authorization": f"Bearer {lab.api.token}"},
            ).status_code
        )

    stoppers = [threading.Thread(target=stop) for _ in range(4)]
    for t in stoppers:
        t.start()
    for t in stoppers:
        t.join()
    assert 200 in codes
    assert set(codes) <= {200, 409}
    assert lab.api.trial(running[0].id)["state"] == "aborted"


def test_a_participant_link_reaches_only_that_participants_pages(lab: Lab):
    a, b = lab.api.enrol("hri"), lab.api.enrol("hri")
    token_a = lab.api.link(a["id"])
    anonymous = TestClient(lab.app)
    mine = anonymous.get(f"/api/participant/{token_a}").json()
    assert mine["participant"] == a["code"]
    assert b["code"] not in str(mine)
    assert b["code"] not in anonymous.get(f"/api/participant/{token_a}/instructions").text
    forged = token_a[:-3] + ("AAA" if not token_a.endswith("AAA") else "BBB")
    assert anonymous.get(f"/api/participant/{forged}").status_code == 403
    # a participant link is not an operator credential
    assert (
        anonymous.get(f"/api/participants/{b['id']}", headers={"Authorization": f"Bearer {token_a}"}).status_code == 401
    )
    assert anonymous.get("/api/studies", headers={"Authorization": f"Bearer {token_a}"}).status_code == 401
    # and an operator token is not a participant link
    assert anonymous.get(f"/api/participant/{lab.api.token}").status_code == 403


def test_a_participant_link_can_be_revoked_and_its_replacement_works_and_is_audited(lab: Lab):
    a, b = lab.api.enrol("hri"), lab.api.enrol("hri")
    old, other = lab.api.link(a["id"]), lab.api.link(b["id"])
    anonymous = TestClient(lab.app)
    assert anonymous.get(f"/api/participant/{old}").status_code == 200
    new = lab.api.revoke_link(a["id"])
    assert new != old
    assert lab.api.link(a["id"]) == new  # the link the console shows from now on
    refused = anonymous.get(f"/api/participant/{old}")
    assert refused.status_code == 403
    assert "replaced" in refused.json()["detail"]
    assert anonymous.get(f"/api/participant/{old}/live").status_code == 403  # its live stream too
    assert anonymous.get(f"/api/participant/{new}").json()["participant"] == a["code"]
    assert anonymous.get(f"/api/participant/{other}").status_code == 200  # other participants' links stand
    entries = lab.api.request("GET", "/api/audit", params={"entity": "participant"})
    revoked = [e for e in entries if e["action"] == "participant.revoke_link"]
    assert [(e["entity_id"], e["before"], e["after"]) for e in revoked] == [
        (a["id"], {"link_version": 0}, {"link_version": 1})
    ]
    with pytest.raises(ApiError) as err:
        lab.api.revoke_link(99999)
    assert err.value.status == 404


def test_instructions_show_blinded_labels_not_controllers(lab: Lab):
    p = enrolled_in_block_1(lab)
    page = lab.api.participant_instructions(lab.api.link(p["id"]))
    assert page["trial"]["label"] in ("A", "B")
    assert page["trial"]["task"] in ("translation", "rotation")
    assert "nnpc" not in str(page).lower()
    assert "evic" not in str(page).lower()


def test_survey_responses_are_validated_accepted_once_and_idempotent(lab: Lab):
    assert lab.control is not None
    p = enrolled_in_block_1(lab)
    sid = p["session_id"]
    token = lab.api.link(p["id"])
    with pytest.raises(ApiError) as err:
        lab.api.participant_submit(token, 1, ANSWERS)
    assert err.value.status == 409
    assert "not open" in err.value.detail
    run_block(lab, sid)
    lab.api.advance(sid, "survey_1")
    bad: list[tuple[dict[str, Any], str]] = [
        ({k: v for k, v in ANSWERS.items() if k != "safe"}, "unanswered items: safe"),
        ({**ANSWERS, "safe": 6}, "safe: 6 is outside 1..5"),
        ({**ANSWERS, "safe": 0}, "safe: 0 is outside 1..5"),
        ({**ANSWERS, "safe": "4"}, "safe: must be an integer"),
        ({**ANSWERS, "safe": 3.5}, "safe: must be an integer"),
        ({**ANSWERS, "mood": 3}, "unknown items: mood"),
    ]
    for answers, message in bad:
        with pytest.raises(ApiError) as err:
            lab.api.participant_submit(token, 1, answers)
        assert err.value.status == 422
        assert message in err.value.detail
    first = lab.api.participant_submit(token, 1, {**ANSWERS, "too_slow": 2})
    assert first["created"] is True
    assert first["scores"]["scored"]["too_slow"] == 4  # reverse-scored
    assert first["scores"]["subscales"]["trust"] == 4.0
    again = lab.api.participant_submit(token, 1, {**ANSWERS, "too_slow": 2})
    assert again["created"] is False
    assert again["id"] == first["id"]
    # The database itself refuses to change or remove a stored response (it had no trigger).
    from sqlalchemy import text
    from sqlalchemy.exc import DatabaseError

    for statement in (
        f"UPDATE survey_responses SET answers = '{{}}' WHERE id = {first['id']}",
        f"DELETE FROM survey_responses WHERE id = {first['id']}",
    ):
        with (
            lab.app.state.database.session() as db,
            pytest.raises(DatabaseError, match="survey responses are append-only"),
        ):
            db.execute(text(statement))
    with pytest.raises(ApiError) as err:
        lab.api.participant_submit(token, 1, ANSWERS)
    assert err.value.status == 409
    assert "accepted once" in err.value.detail
    rows = lab.api.export("hri", "surveys")
    assert len(rows) == 12
    assert {r["label"] for r in rows} == {lab.api.session(sid)["schedule"]["controller_order"][0]}


def test_the_audit_log_records_who_did_what_with_before_and_after_and_is_append_only(lab: Lab):
    p = lab.api.enrol("hri")
    lab.api.consent(p["id"], "v1")
    log = lab.api.request("GET", "/api/audit", params={"entity": "session"})
    transition = next(e for e in log if e["action"] == "session.transition")
    assert transition["before"] == {"state": "consent"}
    assert transition["after"]["state"] == "demographics"
    assert transition["actor"] == "admin"
    with lab.app.state.database.factory() as db:
        entry = db.scalar(select(AuditEntry).limit(1))
        assert entry is not None
        entry.actor = "someone else"
        with pytest.raises(ImmutableRowError):
            db.flush()
    with lab.app.state.database.factory() as db:
        entry = db.scalar(select(AuditEntry).limit(1))
        db.delete(entry)
        with pytest.raises(ImmutableRowError):
            db.flush()


def test_personal_data_stays_out_of_exports_unless_asked(lab: Lab):
    enrolled_in_competency(lab)
    rows = lab.api.export("hri", "participants")
    assert rows
    assert "age" not in rows[0]
    assert "gender" not in rows[0]
    personal = lab.api.export("hri", "participants", personal=True)
    assert personal[0]["age"] == 27
    assert personal[0]["consent_version"] == "2024-01"
    csv = lab.api.export("hri", "participants", format="csv")
    assert csv.splitlines()[0].startswith("participant,")


def test_a_dyad_study_enrols_two_pseudonymous_participants_with_a_coin_flip_leader(lab: Lab):
    d = lab.api.enrol("hhi")
    dyad = d["dyad"]
    assert dyad is not None
    assert len(dyad) == 2
    assert dyad[0]["code"] != dyad[1]["code"]
    schedule = lab.api.session(d["session_id"])["schedule"]
    assert schedule["leader"] in ("participant_1", "participant_2")
    assert len(lab.api.session(d["session_id"])["trials"]) == 36
    for member in dyad:
        lab.api.consent(member["id"], "v1")
    assert lab.api.session(d["session_id"])["state"] == "demographics"


def test_enrolment_codes_are_pseudonymous_and_indices_unique_under_concurrency(lab: Lab):
    out: list[dict[str, Any]] = []
    barrier = threading.Barrier(6)

    def enrol() -> None:
        barrier.wait()
        out.append(
            lab.http.post("/api/studies/hri/participants", headers={"Authorization": f"Bearer {lab.api.token}"}).json()
        )

    threads = [threading.Thread(target=enrol) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(p["enrolment_index"] for p in out) == list(range(6))
    assert all(p["code"].startswith("P-") and len(p["code"]) == 8 for p in out)


def test_an_enrolment_may_name_the_participants_code_once(lab: Lab) -> None:
    p = lab.api.enrol("hri", code="LAB-0042")
    assert p["code"] == "LAB-0042"
    with pytest.raises(ApiError) as again:
        lab.api.enrol("hri", code="LAB-0042")
    assert again.value.status == 409
    assert "participant code LAB-0042 is taken in study hri" in str(again.value.detail)
    with pytest.raises(ApiError) as bad:
        lab.api.enrol("hri", code="lab 42")
    assert bad.value.status == 422
    dyad = lab.api.enrol("hhi", code="D-0007")
    assert [m["code"] for m in dyad["dyad"] or []] == ["D-0007-1", "D-0007-2"]
    with pytest.raises(ApiError) as member:
        lab.api.enrol("hhi", code="D-0007")
    assert member.value.status == 409


CAPPED = """
kind = "hri"
name = "Capped repeats"
seed = 3
max_attempts_per_trial = 2

[controllers]
A = "nnpc"
B = "evic"

[[task_types]]
name = "translation"
first_direction = "left"
trials_per_direction = 1

[survey]
instrument = "comanip-partner-12"
"""


def test_a_trial_that_fails_max_attempts_times_is_excluded_and_the_block_goes_on(tmp_path, db_url):
    lab = Lab(tmp_path, db_url, studies={"capped": CAPPED})
    try:
        assert lab.control is not None
        p = lab.api.enrol("capped")
        lab.api.consent(p["id"], "v1")
        lab.api.demographics(p["id"], **DEMOGRAPHICS)
        sid = p["session_id"]
        lab.api.advance(sid, "competency_2")
        lab.api.advance(sid, "block_1")
        for _ in range(2):
            t = lab.api.start_trial(sid)
            assert t["schedule_index"] == 0
            lab.control.finish("timeout", "no 'done' within 40 s")
        s = lab.api.session(sid)
        assert s["trials"][0]["status"] == "excluded"
        attempts = s["trials"][0]["attempts"]
        assert [a["state"] for a in attempts] == ["aborted", "aborted"]
        # When the limit was reached: the end of the last attempt, a time with its UTC offset
        # (as every time the API gives; SQLite gives them back without one).
        excluded = s["trials"][0]["excluded"]
        assert excluded is not None
        assert excluded["by"] == "attempt limit"
        last = lab.api.trial(attempts[-1]["id"])
        assert excluded["at"] == last["ended_at"]
        for at in (excluded["at"], last["started_at"], last["ended_at"], p["created_at"]):
            assert at is not None
            assert datetime.fromisoformat(at).utcoffset() == timedelta(0), at
        t = lab.api.start_trial(sid)
        assert t["schedule_index"] == 1  # the block goes on with the next trial
        lab.control.finish()
        assert lab.api.session(sid)["can_advance"] is True
    finally:
        lab.close()


def test_an_operator_excludes_a_failing_trial_with_a_reason_and_it_is_counted(tmp_path, db_url):
    lab = Lab(tmp_path, db_url, studies={"capped": CAPPED})
    try:
        assert lab.control is not None
        p = lab.api.enrol("capped")
        sid = p["session_id"]
        with pytest.raises(ApiError) as outside:
            lab.api.exclude_trial(sid, 0, "the controller keeps failing")
        assert outside.value.status == 409
        assert "during a block" in str(outside.value.detail)
        lab.api.consent(p["id"], "v1")
        lab.api.demographics(p["id"], **DEMOGRAPHICS)
        lab.api.advance(sid, "competency_2")
        lab.api.advance(sid, "block_1")
        controller = lab.api.session(sid)["trials"][0]["controller"]
        t = lab.api.start_trial(sid)
        with pytest.raises(ApiError) as running:
            lab.api.exclude_trial(sid, 0, "the controller keeps failing")
        assert running.value.status == 409
        assert "stop it first" in str(running.value.detail)
        lab.control.finish("timeout", "no 'done' within 40 s")
        # A timed-out attempt has no completion time, whatever the board's path did.
        metrics = lab.api.trial(t["id"])["metrics"]
        assert metrics is not None
        assert metrics["completion_time_s"] is None
        assert "did not complete" in metrics["not_computable"]["completion_time_s"]
        for bad in ("", "  ", "x"):
            r = lab.http.post(
                f"/api/sessions/{sid}/trials/0/exclude",
                json={"reason": bad},
                headers={"Authorization": f"Bearer {lab.api.token}"},
            )
            assert r.status_code == 422, bad  # no exclusion without a reason
        with pytest.raises(ApiError) as missing:
            lab.api.exclude_trial(sid, 99, "no such trial")
        assert missing.value.status == 404
        s = lab.api.exclude_trial(sid, 0, "timed out again: the participant is tiring")
        assert s["trials"][0]["status"] == "excluded"
        excluded = s["trials"][0]["excluded"]
        assert excluded is not None
        assert excluded["reason"] == "timed out again: the participant is tiring"
        assert excluded["by"] == "admin"
        with pytest.raises(ApiError) as again:
            lab.api.exclude_trial(sid, 0, "twice")
        assert again.value.status == 409
        entry = [
            e
            for e in lab.api.request("GET", "/api/audit", params={"entity": "session"})
            if e["action"] == "trial.exclude"
        ]
        assert entry
        assert entry[-1]["after"]["reason"] == "timed out again: the participant is tiring"
        assert entry[-1]["actor"] == "admin"
        t = lab.api.start_trial(sid)
        assert t["schedule_index"] == 1  # the block goes on without it
        lab.control.finish()
        with pytest.raises(ApiError) as completed:
            lab.api.exclude_trial(sid, 1, "it went well but")
        assert completed.value.status == 409
        assert "completed" in str(completed.value.detail)
        assert lab.api.session(sid)["can_advance"] is True
        cell = lab.api.results("capped")["outcomes"][controller]["translation"]
        assert (cell["attempts"], cell["completed"], cell["timed_out"], cell["aborted"], cell["invalid"]) == (
            2,
            1,
            1,
            0,
            0,
        )
        assert (cell["excluded"], cell["never_completed"], cell["scheduled_trials"]) == (1, 1, 2)
    finally:
        lab.close()


def test_a_dyads_planar_runs_go_to_the_lab_as_human_human_trials(lab: Lab):
    assert lab.control is not None
    d = lab.api.enrol("hhi")
    members = d["dyad"] or []
    for member in members:
        lab.api.consent(member["id"], "v1")
    for member in members:
        lab.api.demographics(member["id"], **DEMOGRAPHICS)
    sid = d["session_id"]
    s = lab.api.session(sid)
    assert s["state"] == "block_1"
    runs = s["trials"]
    planar = [t for t in runs if t["simulated_as"]]
    other = next(t for t in runs if not t["simulated_as"])
    with pytest.raises(ApiError) as refused:
        lab.api.start_trial(sid, schedule_index=other["index"])
    assert refused.value.status == 409
    assert "not a task the lab simulates" in str(refused.value.detail)
    started = lab.api.start_trial(sid, schedule_index=planar[0]["index"])
    request = lab.control.requests[-1]
    assert request.follower == "human"
    assert request.sighted is (not planar[0]["blind"])
    assert request.task == planar[0]["simulated_as"]
    assert request.direction == planar[0]["direction"]
    lab.control.finish()
    assert lab.api.trial(started["id"])["state"] == "completed"


def test_a_study_s_participant_list_is_each_participant_s_view_in_a_fixed_number_of_queries(lab: Lab) -> None:
    """The list made three queries per participant: 1-2 s at ~500 under load (bench server)."""
    from sqlalchemy import event

    enrolled_in_competency(lab)
    lab.api.consent(lab.api.enrol("hri")["id"], "2024-01")
    for _ in range(3):
        lab.api.enrol("hri")
    for _ in range(2):
        lab.api.enrol("hhi")
    engine = lab.app.state.database.engine
    for key, n in (("hri", 5), ("hhi", 2)):
        statements: list[str] = []

        def count(conn: Any, cursor: Any, statement: str, *args: Any, seen: list[str] = statements) -> None:
            seen.append(statement)

        event.listen(engine, "before_cursor_execute", count)
        try:
            listed = lab.api.request("GET", f"/api/studies/{key}/participants")
        finally:
            event.remove(engine, "before_cursor_execute", count)
        assert len(listed) == n
        assert [p["id"] for p in listed] == sorted(p["id"] for p in listed)
        for p in listed:
            assert lab.api.request("GET", f"/api/participants/{p['id']}") == p
        selects = [s for s in statements if s.lstrip().upper().startswith("SELECT")]
        assert len(selects) <= 8, selects  # the operator, the study, then four for the list
    assert [p["consent"] for p in lab.api.request("GET", "/api/studies/hri/participants")] == [
        True,
        True,
        False,
        False,
        False,
    ]


def _view_statements(lab: Lab, sid: int) -> tuple[SessionView, list[str]]:
    """The session view and the SQL statements it took, less the sign-in check's."""
    from sqlalchemy import event

    engine = lab.app.state.database.engine
    seen: list[str] = []

    def count(conn: Any, cursor: Any, statement: str, *args: Any) -> None:
        seen.append(statement)

    event.listen(engine, "before_cursor_execute", count)
    try:
        view = lab.api.session(sid)
    finally:
        event.remove(engine, "before_cursor_execute", count)
    return view, [s for s in seen if "FROM operators" not in s and "FROM ended_sign_ins" not in s]


def test_the_session_view_is_three_statements_in_every_state_and_says_what_it_waits_for(lab: Lab) -> None:
    """It was 16 (the lead, its study and schedule read again by each helper: 11.8 ms p50 at one
    client, 953 ms at 50 in bench server)."""
    assert lab.control is not None
    p = lab.api.enrol("hri")
    sid = p["session_id"]
    view, statements = _view_statements(lab, sid)
    assert len(statements) <= 3, statements
    assert view["waiting_for"] == f"consent not yet recorded for {p['code']}"
    lab.api.consent(p["id"], "2024-01")
    view, statements = _view_statements(lab, sid)
    assert len(statements) <= 3, statements
    assert view["state"] == "demographics"
    assert view["waiting_for"] == f"demographics not yet recorded for {p['code']}"
    lab.api.demographics(p["id"], **DEMOGRAPHICS)
    lab.api.advance(sid, "competency_2")
    lab.api.advance(sid, "block_1")
    t = lab.api.start_trial(sid)
    view, statements = _view_statements(lab, sid)
    assert len(statements) <= 3, statements
    assert view["waiting_for"] == "a trial is running"
    running = view["running"]
    assert running is not None
    assert running["id"] == t["id"]
    lab.control.finish()
    lab.api.exclude_trial(sid, 1, "the participant asked to skip it")
    view, statements = _view_statements(lab, sid)
    assert len(statements) <= 3, statements
    assert [tr["status"] for tr in view["trials"][:3]] == ["completed", "excluded", "to do"]
    excluded = view["trials"][1]["excluded"]
    assert excluded is not None
    assert excluded["reason"] == "the participant asked to skip it"
    assert view["waiting_for"] == "10 trial(s) of block 1 still to complete"
    run_block(lab, sid)
    lab.api.advance(sid, "survey_1")
    view, statements = _view_statements(lab, sid)
    assert len(statements) <= 3, statements
    assert view["waiting_for"] == "survey 1 not yet submitted"
    assert view["can_advance"] is False
    assert view["trials"][1]["status"] == "excluded"
    lab.api.submit_survey(sid, 1, ANSWERS)
    view, statements = _view_statements(lab, sid)
    assert len(statements) <= 3, statements
    assert view["state"] == "block_2"
    assert view["waiting_for"] == "12 trial(s) of block 2 still to complete"


def test_a_participant_can_be_enrolled_at_a_named_index_with_that_index_s_schedule(lab: Lab) -> None:
    """How one study spreads over several servers (the virtual study's workers): each
    participant's schedule and trial seeds follow from its own index, whichever server runs it."""
    auto = [lab.api.enrol("hri") for _ in range(4)]
    assert [p["enrolment_index"] for p in auto] == [0, 1, 2, 3]
    schedule_3 = lab.api.session(auto[3]["session_id"])["schedule"]
    other = Lab(lab.settings.data_dir.parent / "other", f"sqlite:///{lab.settings.data_dir.parent}/other.sqlite")
    try:
        named = other.api.enrol("hri", enrolment_index=3)
        assert named["enrolment_index"] == 3
        assert other.api.session(named["session_id"])["schedule"] == schedule_3
        with pytest.raises(ApiError) as taken:
            other.api.enrol("hri", enrolment_index=3)
        assert taken.value.status == 409
        assert "enrolment index 3 is taken" in str(taken.value.detail)
        assert other.api.enrol("hri")["enrolment_index"] == 4  # the next free one after it
        r = other.http.post(
            "/api/studies/hri/participants",
            json={"enrolment_index": -1},
            headers={"Authorization": f"Bearer {other.api.token}"},
        )
        assert r.status_code == 422
    finally:
        other.close()


def test_the_simulated_participant_gets_the_study_s_reading_of_its_partner_s_instructions(lab: Lab) -> None:
    """What reaches the control process for a simulated leader is how it reads the operating
    instructions of the partner it meets (by blinded label, from the study file): never the
    controller; the operator's view and the participant's page show the words."""
    from server.protocol.studies import HRIStudy, bundled_study

    assert lab.control is not None
    study = bundled_study("hri")
    assert isinstance(study, HRIStudy)
    p = enrolled_in_competency(lab)
    sid = p["session_id"]
    view = lab.api.session(sid)
    label = view["schedule"]["competency_order"][0]
    assert view["instructions"][label] == {
        "translate": study.instructions[label].translate,
        "rotate": study.instructions[label].rotate,
    }
    practice = lab.api.start_trial(sid, task="competency", direction="right")
    assert practice["spec"]["task"] == "competency"
    request = lab.control.requests[-1]
    assert request.task == "competency"
    assert request.instructions == study.instructions[label].simulated
    token = lab.api.link(p["id"])
    page = lab.api.participant_instructions(token)
    assert page["trial"]["task"] == "competency"
    assert page["operating"] == view["instructions"][label]
    lab.control.finish()
    lab.api.start_trial(sid, task="translation", direction="left", leader="interactive")
    assert lab.control.requests[-1].instructions is None  # a real (interactive) leader reads them itself
    lab.control.finish()
    with pytest.raises(ApiError, match="direction 'cw' is not a direction of competency"):
        lab.api.start_trial(sid, task="competency", direction="cw")


def test_the_studys_controller_parameters_reach_the_control_process_with_the_trial(tmp_path, db_url):
    """A study file's [parameters.LABEL] go with every trial of that partner (never with the
    other's, nor with a dyad's), and the attempt's record keeps them."""
    study = CAPPED.replace("[[task_types]]", "[parameters.B]\ntau_z_threshold_nm = 2.5\n\n[[task_types]]", 1)
    lab = Lab(tmp_path, db_url, studies={"tuned": study})
    try:
        assert lab.control is not None
        p = lab.api.enrol("tuned")
        lab.api.consent(p["id"], "v1")
        lab.api.demographics(p["id"], **DEMOGRAPHICS)
        sid = p["session_id"]
        seen: dict[str, dict[str, object]] = {}
        order = lab.api.session(sid)["schedule"]["competency_order"]
        for k, label in enumerate(order):
            if k:
                lab.api.advance(sid, "competency_2")
            t = lab.api.start_trial(sid, task="competency", direction="right")
            request = lab.control.requests[-1]
            seen[label] = request.controller_params
            assert t["spec"].get("controller_params") == (request.controller_params or None)
            lab.control.finish()
        assert seen == {"A": {}, "B": {"tau_z_threshold_nm": 2.5}}
    finally:
        lab.close()
