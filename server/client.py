"""A small Python client of the REST API, for scripts and the virtual study.

from server.client import ComanipClient
with ComanipClient("http://127.0.0.1:8000") as api:
    api.login("admin", password)
    p = api.enrol("hri")
    api.consent(p["id"], "v1")
"""

from __future__ import annotations

import time
from typing import Any

import httpx


class ApiError(RuntimeError):
    def __init__(self, status: int, detail: Any) -> None:
        super().__init__(f"HTTP {status}: {detail}")
        self.status = status
        self.detail = detail


class ComanipClient:
    def __init__(self, base_url: str = "http://127.0.0.1:8000", *, token: str | None = None, timeout_s: float = 60.0, transport: httpx.BaseTransport | None = None) -> None:
        self.http = httpx.Client(base_url=base_url, timeout=timeout_s, transport=transport)
        self.token = token

    @classmethod
    def for_app(cls, http: Any) -> ComanipClient:
        """Wrap an existing httpx-compatible client (e.g. FastAPI's TestClient)."""
        client = cls.__new__(cls)
        client.http = http
        client.token = None
        return client

    def close(self) -> None:
        self.http.close()

    def __enter__(self) -> ComanipClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def request(self, method: str, path: str, **kwargs: Any) -> Any:
        headers = kwargs.pop("headers", {})
        if self.token:
            headers["Authorization"] = f"Bearer {self.token}"
        response = self.http.request(method, path, headers=headers, **kwargs)
        if response.status_code >= 400:
            try:
                detail = response.json().get("detail")
            except ValueError:
                detail = response.text
            raise ApiError(response.status_code, detail)
        if response.headers.get("content-type", "").startswith("application/json"):
            return response.json()
        return response.text

    # -- auth and studies -------------------------------------------------------------------------
    def login(self, username: str, password: str) -> dict[str, Any]:
        out = self.request("POST", "/api/auth/login", json={"username": username, "password": password})
        self.token = out["token"]
        return out

    def studies(self) -> list[dict[str, Any]]:
        return self.request("GET", "/api/studies")

    def enrol(self, study: str) -> dict[str, Any]:
        return self.request("POST", f"/api/studies/{study}/participants")

    def export(self, study: str, table: str, *, format: str = "json", personal: bool = False) -> Any:
        return self.request("GET", f"/api/studies/{study}/export/{table}", params={"format": format, "personal": str(personal).lower()})

    # -- participants and sessions -----------------------------------------------------------------
    def consent(self, participant_id: int, version: str) -> dict[str, Any]:
        return self.request("POST", f"/api/participants/{participant_id}/consent", json={"version": version})

    def demographics(self, participant_id: int, **values: Any) -> dict[str, Any]:
        return self.request("POST", f"/api/participants/{participant_id}/demographics", json=values)

    def link(self, participant_id: int) -> str:
        return self.request("GET", f"/api/participants/{participant_id}/link")["token"]

    def revoke_link(self, participant_id: int) -> str:
        """Revoke the participant's link; returns the new one's token."""
        return self.request("POST", f"/api/participants/{participant_id}/link/revoke")["token"]

    def session(self, session_id: int) -> dict[str, Any]:
        return self.request("GET", f"/api/sessions/{session_id}")

    def advance(self, session_id: int, to: str, note: str | None = None) -> dict[str, Any]:
        return self.request("POST", f"/api/sessions/{session_id}/transition", json={"to": to, "note": note})

    def start_trial(self, session_id: int, **body: Any) -> dict[str, Any]:
        return self.request("POST", f"/api/sessions/{session_id}/trials", json=body)

    def trial(self, attempt_id: int) -> dict[str, Any]:
        return self.request("GET", f"/api/trials/{attempt_id}")

    def stop_trial(self, attempt_id: int, reason: str = "operator") -> dict[str, Any]:
        return self.request("POST", f"/api/trials/{attempt_id}/stop", json={"reason": reason})

    def invalidate(self, attempt_id: int, reason: str) -> dict[str, Any]:
        return self.request("POST", f"/api/trials/{attempt_id}/invalidate", json={"reason": reason})

    def wait_trial(self, attempt_id: int, timeout_s: float = 120.0, poll_s: float = 0.1) -> dict[str, Any]:
        """Poll until the attempt is no longer running."""
        deadline = time.monotonic() + timeout_s
        while True:
            t = self.trial(attempt_id)
            if t["state"] != "running":
                return t
            if time.monotonic() > deadline:
                raise TimeoutError(f"trial {t['trial_key']} still running after {timeout_s} s")
            time.sleep(poll_s)

    def submit_survey(self, session_id: int, survey_index: int, answers: dict[str, int]) -> dict[str, Any]:
        return self.request("POST", f"/api/sessions/{session_id}/surveys", json={"survey_index": survey_index, "answers": answers})

    def control(self) -> dict[str, Any]:
        return self.request("GET", "/api/control")

    def estop(self, reason: str = "operator") -> dict[str, Any]:
        return self.request("POST", "/api/control/estop", json={"reason": reason})

    # -- a participant's link ----------------------------------------------------------------------
    def participant_survey(self, token: str) -> dict[str, Any]:
        return self.request("GET", f"/api/participant/{token}/survey")

    def participant_submit(self, token: str, survey_index: int, answers: dict[str, int]) -> dict[str, Any]:
        return self.request("POST", f"/api/participant/{token}/survey", json={"survey_index": survey_index, "answers": answers})

    def participant_instructions(self, token: str) -> dict[str, Any]:
        return self.request("GET", f"/api/participant/{token}/instructions")
