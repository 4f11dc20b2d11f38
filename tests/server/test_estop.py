"""The E-STOP route: whatever it is sent it stops; who may press it and how often; who pressed it.

Each defect of the outside test is reproduced here: a 500+ character reason, an empty
body, a non-JSON content type and a NaN were refused (422/500) and the trial kept running;
anyone could press it at 300/s with one audit row each; ``X-Forwarded-For`` spoofed the caller.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.core.estop import MAX_REASON, caller_address, clean, networks, reason_of
from tests.server.conftest import Lab

LAB = ("192.168.10.20", 50000)
OUTSIDE = ("203.0.113.7", 50000)  # TEST-NET-3: not the lab's


def audit_rows(lab: Lab) -> list[dict[str, Any]]:
    assert lab.app.state.trials.audits.flush(10.0)  # the presses' rows come from their own thread
    return [
        e for e in lab.api.request("GET", "/api/audit", params={"entity": "control"}) if e["action"] == "control.estop"
    ]


@pytest.mark.parametrize(
    ("kwargs", "reason"),
    [
        ({}, "operator"),  # no body at all
        ({"content": b"", "headers": {"Content-Type": "application/json"}}, "operator"),  # an empty JSON body
        ({"content": b"foot pedal", "headers": {"Content-Type": "text/plain"}}, "foot pedal"),
        (
            {"content": b"reason=tablet+button", "headers": {"Content-Type": "application/x-www-form-urlencoded"}},
            "tablet button",
        ),
        ({"content": b'{"reason": NaN}', "headers": {"Content-Type": "application/json"}}, "NaN"),
        ({"content": b'{"reason": 12}', "headers": {"Content-Type": "application/json"}}, "12"),
        ({"content": b'{"reason": "\\ud800 lone"}', "headers": {"Content-Type": "application/json"}}, "? lone"),
        ({"content": b"\xff\xfe not utf-8", "headers": {"Content-Type": "text/plain"}}, "\ufffd\ufffd not utf-8"),
        ({"content": b"{broken json", "headers": {"Content-Type": "application/json"}}, "{broken json"),
        ({"json": {"reason": "a\x00b"}}, "ab"),
        ({"json": {"unknown": 1}}, "operator"),
    ],
)
def test_the_estop_stops_whatever_it_is_sent(lab: Lab, kwargs: dict[str, Any], reason: str) -> None:
    assert lab.control is not None
    response = TestClient(lab.app, client=LAB).post("/api/control/estop", **kwargs)
    assert response.status_code == 200, response.text
    assert response.json()["sent"] is True
    assert lab.control.estops == [reason]
    assert audit_rows(lab)[-1]["after"]["reason"] == reason


def test_a_reason_of_any_length_stops_and_is_kept_to_the_column(lab: Lab) -> None:
    assert lab.control is not None
    long = "x" * 10_000
    response = TestClient(lab.app, client=LAB).post("/api/control/estop", json={"reason": long})
    assert response.status_code == 200
    (sent,) = lab.control.estops
    assert len(sent) == MAX_REASON
    assert sent.endswith("…")
    assert audit_rows(lab)[-1]["after"]["reason"] == sent


def test_a_huge_body_is_not_read_whole_and_still_stops(lab: Lab) -> None:
    assert lab.control is not None
    response = TestClient(lab.app, client=LAB).post(
        "/api/control/estop", content=b"y" * (8 * 1024 * 1024), headers={"Content-Type": "text/plain"}
    )
    assert response.status_code == 200
    assert len(lab.control.estops[0]) == MAX_REASON


def test_from_outside_the_lab_only_a_signed_in_operator_may_press_it(lab: Lab) -> None:
    assert lab.control is not None
    outsider = TestClient(lab.app, client=OUTSIDE)
    refused = outsider.post("/api/control/estop", json={"reason": "prank"})
    assert refused.status_code == 403
    assert "203.0.113.7" in refused.json()["detail"]
    assert lab.control.estops == []
    assert (
        outsider.post(
            "/api/control/estop", json={"reason": "x"}, headers={"Authorization": "Bearer forged.token"}
        ).status_code
        == 403
    )
    token = lab.api.token
    assert token
    allowed = outsider.post(
        "/api/control/estop", json={"reason": "remote operator"}, headers={"Authorization": f"Bearer {token}"}
    )
    assert allowed.status_code == 200
    assert lab.control.estops == ["remote operator"]
    assert audit_rows(lab)[-1]["actor"] == "estop@203.0.113.7"


def test_forwarded_for_names_the_caller_only_behind_a_trusted_proxy(lab: Lab) -> None:
    spoofed = TestClient(lab.app, client=LAB).post(
        "/api/control/estop", json={"reason": "r"}, headers={"X-Forwarded-For": "10.9.9.9"}
    )
    assert spoofed.status_code == 200
    assert audit_rows(lab)[-1]["actor"] == "estop@192.168.10.20"  # the header was not believed
    trusted = networks(["192.168.10.20"])
    assert caller_address("192.168.10.20", "198.51.100.4, 10.9.9.9", trusted) == "10.9.9.9"
    assert caller_address("192.168.10.20", "198.51.100.4, 192.168.10.20", trusted) == "198.51.100.4"
    assert caller_address("192.168.10.21", "10.9.9.9", trusted) == "192.168.10.21"
    assert caller_address("192.168.10.20", "not-an-ip", trusted) == "192.168.10.20"


def test_a_flood_of_estops_still_stops_but_is_latched_and_audited_at_the_callers_rate(
    tmp_path: Path, db_url: str
) -> None:
    # The rates per hour, not per second: however slowly this machine serves the 41 presses,
    # they all fall in one window (the default is 10 per second per caller, 20 in total).
    lab = Lab(tmp_path, db_url, estop_rate="10/hour", estop_rate_total="20/hour")
    try:
        _flood(lab)
    finally:
        lab.close()


def _flood(lab: Lab) -> None:
    assert lab.control is not None
    flood = TestClient(lab.app, client=LAB)
    codes = [flood.post("/api/control/estop", json={"reason": f"press {i}"}).status_code for i in range(40)]
    assert codes == [200] * 10 + [429] * 30  # the caller's rate, then refused (and still stopped)
    limited = flood.post("/api/control/estop", json={"reason": "again"})
    if limited.status_code == 429:
        assert int(limited.headers["Retry-After"]) >= 1
        assert limited.json()["sent"] is True
    assert len(lab.control.estops) == 41  # every press told the robot to stop
    assert len(audit_rows(lab)) == 10  # the audit log holds the rate, not the flood
    other = TestClient(lab.app, client=("192.168.10.21", 50000))
    assert other.post("/api/control/estop", json={"reason": "another console"}).status_code == 200  # per caller


def test_reasons_are_cleaned_and_bounded() -> None:
    assert clean("  hello\x07 world\n ") == "hello world"
    assert len(clean("é" * 2000)) == MAX_REASON
    assert reason_of(b'"just a string"', "application/json") == "just a string"
    assert reason_of(b"   ", None) == "operator"
    with pytest.raises(ValueError, match="not an address or network: 'lab'"):
        networks(["10.0.0.0/8", "lab"])
