"""Request bodies: lone surrogates and NaN/Infinity gave 500 (login and E-STOP among
them), and there was no size limit (100 MB bodies were accepted and echoed back)."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from server.api.body_guard import MAX_BODY_BYTES
from tests.server.conftest import Lab


@pytest.mark.parametrize(
    ("path", "raw", "fragment"),
    [
        ("/api/auth/login", b'{"username": "admin", "password": "\\ud800"}', "body.password: a lone surrogate"),
        ("/api/auth/login", b'{"username": "\\udfff", "password": "x"}', "lone surrogate"),
        ("/api/studies/hri/participants", b'{"note": NaN}', "NaN is not a JSON number"),
        ("/api/studies/hri/participants", b'{"x": [1, -Infinity]}', "-Infinity is not a JSON number"),
    ],
)
def test_non_finite_numbers_and_lone_surrogates_are_refused_with_422(
    lab: Lab, path: str, raw: bytes, fragment: str
) -> None:
    headers = {"Content-Type": "application/json", "Authorization": f"Bearer {lab.api.token}"}
    response = lab.http.post(path, content=raw, headers=headers)
    assert response.status_code == 422, response.text
    assert fragment in response.json()["detail"]


def test_an_oversized_body_is_refused_before_any_route_reads_it(lab: Lab) -> None:
    big = b'{"username": "admin", "password": "' + b"p" * MAX_BODY_BYTES + b'"}'
    response = lab.http.post("/api/auth/login", content=big, headers={"Content-Type": "application/json"})
    assert response.status_code == 413
    assert str(MAX_BODY_BYTES) in response.json()["detail"]

    def chunks():  # no Content-Length: counted as it arrives
        for _ in range(3):
            yield b"x" * (MAX_BODY_BYTES // 2)

    streamed = lab.http.post("/api/auth/login", content=chunks(), headers={"Content-Type": "application/json"})
    assert streamed.status_code == 413


def test_ordinary_requests_and_the_estop_pass_the_guard(lab: Lab) -> None:
    assert lab.http.post("/api/auth/login", json={"username": "admin", "password": "wrong"}).status_code == 401
    huge_estop = TestClient(lab.app, client=("127.0.0.1", 1)).post(
        "/api/control/estop", content=b"z" * (2 * MAX_BODY_BYTES), headers={"Content-Type": "text/plain"}
    )
    assert huge_estop.status_code == 200
    nan_estop = TestClient(lab.app, client=("127.0.0.1", 1)).post(
        "/api/control/estop", content=b'{"reason": NaN}', headers={"Content-Type": "application/json"}
    )
    assert nan_estop.status_code == 200


def test_csv_cells_that_would_run_as_formulas_are_neutralised(lab: Lab) -> None:
    """A note, reason or answer starting with =, +, -, @ opened in a spreadsheet ran as a formula."""
    import csv
    import io

    from server.crud.export import Col, csv_row, to_csv

    assert csv_row(
        {"a": '=HYPERLINK("http://x")', "b": "+1", "c": "-2+3", "d": "@SUM(A1)", "e": "fine", "f": -2.5, "g": None}
    ) == {
        "a": '\'=HYPERLINK("http://x")',
        "b": "'+1",
        "c": "'-2+3",
        "d": "'@SUM(A1)",
        "e": "fine",
        "f": -2.5,
        "g": None,
    }
    out = io.StringIO()
    to_csv([{"reason": "=cmd|' /C calc'!A0", "value": -1.0}], out, (Col("reason"), Col("value", "float")))
    (row,) = list(csv.DictReader(io.StringIO(out.getvalue())))
    assert row == {"reason": "'=cmd|' /C calc'!A0", "value": "-1.0"}


@pytest.mark.parametrize("media", ["application/merge-patch+json", "application/vnd.api+json", "text/plain", ""])
def test_json_is_checked_whatever_media_type_it_is_sent_as(lab: Lab, media: str) -> None:
    """NaN or a lone surrogate sent as ``application/merge-patch+json`` (or any ``+json``) was
    still a 500, on the unauthenticated sign-in among others."""
    for raw, fragment in (
        (b'{"username": "admin", "password": NaN}', "NaN is not a JSON number"),
        (b'{"username": "\\ud800", "password": "x"}', "lone surrogate"),
    ):
        response = lab.http.post("/api/auth/login", content=raw, headers={"Content-Type": media} if media else {})
        assert response.status_code == 422, (media, response.text)
        assert fragment in response.json()["detail"]


def test_a_body_that_never_arrives_is_answered_408_and_holds_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    """1,000 slow-body connections stayed open: now the whole body must be there in time."""
    import asyncio

    from server.api import body_guard

    monkeypatch.setattr(body_guard, "BODY_TIMEOUT_S", 0.2)
    reached: list[str] = []

    async def app(scope: object, receive: object, send: object) -> None:
        reached.append("route")

    sent: list[dict[str, object]] = []

    async def run() -> None:
        first = True

        async def receive() -> dict[str, object]:
            nonlocal first
            if first:
                first = False
                return {"type": "http.request", "body": b'{"username": "adm', "more_body": True}
            await asyncio.sleep(3600)  # the rest never comes
            return {"type": "http.disconnect"}

        async def send(message: dict[str, object]) -> None:
            sent.append(message)

        scope = {
            "type": "http",
            "method": "POST",
            "path": "/api/auth/login",
            "headers": [(b"content-type", b"application/json")],
        }
        await body_guard.BodyGuard(app)(scope, receive, send)  # type: ignore[arg-type]

    asyncio.run(run())
    assert reached == []
    assert sent[0]["status"] == 408
