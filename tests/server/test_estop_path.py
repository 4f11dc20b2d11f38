"""The E-STOP path that nothing on the server can slow: its own listener, a
latch on disk, an audit that waits for the database instead of the press, and only the
console's own pages among browser pages.

Reproduced first: with the database locked the E-STOP answered 503 after 10 s and was never
audited, and its latch lived in memory only; any page in the lab's browser latched it; the
per-caller rate let 50 addresses write 566 audit rows in 10 s."""

from __future__ import annotations

import json
import sqlite3
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
import sqlalchemy
from fastapi.testclient import TestClient
from limits import parse as parse_rate

from server.core.estop_journal import JOURNAL
from tests.server.conftest import Lab

LAB = ("192.168.10.20", 50000)


def press(
    url: str, body: bytes = b'{"reason": "pedal"}', headers: dict[str, str] | None = None
) -> tuple[int, dict[str, Any], dict[str, str]]:
    request = urllib.request.Request(
        url, data=body, method="POST", headers={"Content-Type": "application/json", **(headers or {})}
    )
    try:
        with urllib.request.urlopen(request, timeout=30) as response:
            return response.status, json.loads(response.read()), dict(response.headers)
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read()), dict(exc.headers)


@contextmanager
def database_locked(lab: Lab) -> Iterator[None]:
    """Another program holds the database's write lock (SQLite) or the audit table (PostgreSQL)."""
    url = lab.settings.resolved_database_url
    if url.startswith("sqlite"):
        conn = sqlite3.connect(url.removeprefix("sqlite:///"), timeout=0, isolation_level=None)
        conn.execute("BEGIN EXCLUSIVE")
        try:
            yield
        finally:
            conn.execute("ROLLBACK")
            conn.close()
        return
    engine = sqlalchemy.create_engine(url)
    try:
        with engine.connect() as c:
            transaction = c.begin()
            c.execute(sqlalchemy.text("LOCK TABLE audit_log IN ACCESS EXCLUSIVE MODE"))
            try:
                yield
            finally:
                transaction.rollback()
    finally:
        engine.dispose()


def noted(lab: Lab, timeout_s: float = 30.0) -> None:
    """Wait until the server has learnt of the listener process's press (it latches; the press
    itself was answered without it)."""
    deadline = time.monotonic() + timeout_s
    while not lab.app.state.trials.estop_state()["latched"]:
        assert time.monotonic() < deadline, "the server never learnt of the press"
        time.sleep(0.02)


def estop_audit(lab: Lab) -> list[dict[str, Any]]:
    assert lab.app.state.trials.audits.flush(30.0)
    return [
        e for e in lab.api.request("GET", "/api/audit", params={"entity": "control"}) if e["action"] == "control.estop"
    ]


def test_the_listener_stops_the_robot_latches_on_disk_and_audits(estop_lab: Lab) -> None:
    lab = estop_lab
    assert lab.control is not None
    url = lab.api.control()["estop_url"]
    assert url.startswith("http://127.0.0.1:")
    status, answer, _ = press(url)
    assert status == 200
    assert lab.control.estops == ["pedal"]
    noted(lab)
    assert answer["estop"]["latched"] is True
    assert answer["journal"] == "written"
    assert answer["stop_ms"] >= 0.0  # how long after the request was read the robot was told
    # This server has no control worker (a fake runner): the listener process had the server send it.
    assert answer["via"] == "server (no control process line)"
    lines = [json.loads(line) for line in (lab.settings.data_dir / JOURNAL).read_text().splitlines()]
    assert [(e["action"], e["reason"], e["by"]) for e in lines] == [("estop", "pedal", "estop@127.0.0.1")]
    assert ((lab.settings.data_dir / JOURNAL).stat().st_mode & 0o777) == 0o600
    rows = estop_audit(lab)
    assert rows[-1]["after"]["journal_id"] == lines[0]["id"]
    assert rows[-1]["after"]["via"] == answer["via"]
    assert lab.api.control()["estop"]["latched"] is True
    assert press(url.replace("/estop", "/nothing"))[0] == 404
    # The reset releases, in the control worker, the very press the listener sent on its line
    # (the worker refuses every start while it holds one: tests/control/runtime/test_stopline.py).
    assert lines[0]["press_id"]
    lab.api.request("POST", "/api/control/estop/reset", json={"reason": "robot checked"})
    assert lab.control.released == [[lines[0]["press_id"]]]


def test_browser_pages_other_than_the_console_cannot_press_it(estop_lab: Lab) -> None:
    lab = estop_lab
    assert lab.control is not None
    url = lab.api.control()["estop_url"]
    listener_host = url.split("/")[2]
    console = f"http://127.0.0.1:{lab.settings.port}"
    for origin in ("http://evil.example", "http://127.0.0.1:9999", "null"):
        status, answer, _ = press(url, headers={"Origin": origin})
        assert status == 403, origin
        assert "refused" in answer["detail"]
        refused = TestClient(lab.app, client=LAB).post(
            "/api/control/estop", content=b"reason=prank", headers={"Origin": origin, "Content-Type": "text/plain"}
        )
        assert refused.status_code == 403, origin
    assert lab.control.estops == []  # nothing stopped, nothing latched
    assert lab.api.control()["estop"]["latched"] is False
    status, _answer, headers = press(url, headers={"Origin": console, "Host": listener_host})
    assert status == 200
    assert headers["Access-Control-Allow-Origin"] == console  # the console may read the answer
    own = TestClient(lab.app, client=LAB).post(
        "/api/control/estop", json={"reason": "console"}, headers={"Origin": "http://testserver"}
    )
    assert own.status_code == 200
    assert lab.control.estops == ["pedal", "console"]


def test_with_the_database_locked_the_estop_answers_at_once_and_is_audited_when_it_frees(estop_lab: Lab) -> None:
    lab = estop_lab
    assert lab.control is not None
    url = lab.api.control()["estop_url"]
    with database_locked(lab):
        status, answer, _ = press(url, b'{"reason": "db locked, listener"}')
        noted(lab)  # (its audit row is queued before the route's)
        route = TestClient(lab.app, client=LAB).post("/api/control/estop", json={"reason": "db locked, route"})
        assert status == 200
        assert route.status_code == 200  # was: 503 after 10.2 s, never audited
        assert answer["audit"] == route.json()["audit"] == "queued"
        assert lab.app.state.trials.audits.pending >= 1
    assert lab.control.estops == ["db locked, listener", "db locked, route"]
    assert [r["after"]["reason"] for r in estop_audit(lab)] == ["db locked, listener", "db locked, route"]


def test_the_latch_and_its_unwritten_audit_survive_a_restart(
    tmp_path: Path, db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    from server import app

    monkeypatch.setattr(app, "AUDIT_FLUSH_AT_SHUTDOWN_S", 0.1)  # the row cannot be written: no need to wait
    first = Lab(tmp_path, db_url)
    audits = first.app.state.trials.audits

    def unreachable(row: dict[str, Any]) -> None:
        raise OSError("the database is unreachable")

    audits.write, audits.retry_s = unreachable, 0.05  # the database gone until the server stops
    try:
        assert (
            TestClient(first.app, client=LAB)
            .post("/api/control/estop", json={"reason": "before the crash"})
            .status_code
            == 200
        )
    finally:
        first.close()  # stops with the row unwritten: the journal has it
    assert audits.pending == 1
    second = Lab(tmp_path, db_url)
    try:
        latch = second.api.control()["estop"]
        assert latch["latched"] is True
        assert latch["reason"] == "before the crash"
        rows = estop_audit(second)
        assert [(r["after"]["reason"], r["after"].get("recovered")) for r in rows] == [("before the crash", True)]
        second.api.request("POST", "/api/control/estop/reset", json={"reason": "robot checked"})
    finally:
        second.close()
    third = Lab(tmp_path, db_url)
    try:
        assert third.api.control()["estop"]["latched"] is False  # the reset is in the journal too
        assert len(estop_audit(third)) == 1  # and nothing is audited twice
    finally:
        third.close()


def test_all_callers_together_are_held_to_a_total_rate(lab: Lab) -> None:
    assert lab.control is not None
    lab.app.state.estop_gate.total_rate = parse_rate("5/minute")
    codes = [
        TestClient(lab.app, client=(f"192.168.10.{i}", 50000))
        .post("/api/control/estop", json={"reason": f"caller {i}"})
        .status_code
        for i in range(1, 9)
    ]
    assert codes == [200] * 5 + [429] * 3  # each caller under its own rate; together over theirs
    assert len(lab.control.estops) == 8  # every press stopped the robot
    assert len(estop_audit(lab)) == 5


def test_the_listener_answers_while_the_servers_event_loop_is_blocked(estop_lab: Lab) -> None:
    lab = estop_lab
    assert lab.control is not None
    url = lab.api.control()["estop_url"]
    answered = threading.Event()
    blocking = threading.Event()

    async def hog() -> None:  # the event loop busy: 500 streams, a large download
        blocking.set()
        answered.wait(60.0)  # blocks the loop itself until the listener has answered

    portal = lab.http.portal
    assert portal is not None
    hogger = threading.Thread(target=lambda: portal.call(hog))
    hogger.start()
    assert blocking.wait(10.0)
    status, answer, _ = press(url, b'{"reason": "loop blocked"}')
    loop_still_blocked = hogger.is_alive()
    answered.set()
    hogger.join(10.0)
    assert status == 200
    assert loop_still_blocked
    assert answer["estop"]["latched"] is True
    assert lab.control.estops == ["loop blocked"]
