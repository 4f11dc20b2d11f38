"""A small, typed Python client of the REST API, for scripts and the virtual study.

    from server.client import ComanipClient
    with ComanipClient("http://127.0.0.1:8000") as api:
        api.login("admin", password)
        p = api.enrol("hri")
        api.consent(p["id"], "2024-01")
        session = api.session(p["session_id"])

Every method answers the API's JSON (typed below where the shape is fixed: an attempt, a
session, an enrolment) and raises :class:`ApiError` with the HTTP status and the server's
``detail`` for an error answer (401 not signed in, 403 not allowed, 404 not found, 409 not now:
the detail says why and what is allowed, 422 a malformed request). ``/docs`` on the server
lists every route. ``experiments/examples/one_session.py`` runs a whole session with it.
"""

from __future__ import annotations

import json
import time
from typing import Any

import httpx

from server.schemas import Attempt, Enrolment, EstopPressed, ScheduledTrial, SessionView, SignIn

__all__ = ["ApiError", "Attempt", "ComanipClient", "Enrolment", "ScheduledTrial", "SessionView", "SignIn"]


# How long a wait on the live stream goes without reading the attempt itself: a stream quiet for
# this long is opened again, and its hello makes the attempt be read.
RECHECK_S = 5.0


class ApiError(RuntimeError):
    """An error answer of the API: ``status`` (HTTP) and the server's ``detail``."""

    def __init__(self, status: int, detail: Any) -> None:
        super().__init__(f"HTTP {status}: {detail}")
        self.status = status
        self.detail = detail


class ComanipClient:
    """The REST API of one comanip server (``base_url``); :meth:`login` first."""

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8000",
        *,
        token: str | None = None,
        timeout_s: float = 60.0,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self.http = httpx.Client(base_url=base_url, timeout=timeout_s, transport=transport)
        self.token = token
        # Whether waits may hold the server's live stream open (not through an in-process app).
        self.live = transport is None

    @classmethod
    def for_app(cls, http: Any) -> ComanipClient:
        """Wrap an existing httpx-compatible client (e.g. FastAPI's TestClient)."""
        client = cls.__new__(cls)
        client.http = http
        client.token = None
        client.live = False
        return client

    def close(self) -> None:
        self.http.close()

    def __enter__(self) -> ComanipClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def request(self, method: str, path: str, **kwargs: Any) -> Any:
        """Any route: the JSON answer (or the text of another kind); :class:`ApiError` for an error."""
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
    def login(self, username: str, password: str) -> SignIn:
        """Sign in; the token is kept and sent with every later request."""
        out: SignIn = self.request("POST", "/api/auth/login", json={"username": username, "password": password})
        self.token = out["token"]
        return out

    def studies(self) -> list[dict[str, Any]]:
        """The registered studies (key, name, kind, seed, how many enrolled)."""
        return self.request("GET", "/api/studies")

    def enrol(self, study: str, *, enrolment_index: int | None = None, code: str | None = None) -> Enrolment:
        """Enrol a new participant (a dyad in a dyad study); their schedule is made once, now.
        ``enrolment_index``: take that index (409 if taken) instead of the next free one;
        ``code``: the participant's code instead of a random one (409 if taken)."""
        body = {
            key: value for key, value in (("enrolment_index", enrolment_index), ("code", code)) if value is not None
        }
        if not body:
            return self.request("POST", f"/api/studies/{study}/participants")
        return self.request("POST", f"/api/studies/{study}/participants", json=body)

    def export(self, study: str, table: str, *, format: str = "json", personal: bool = False) -> Any:
        """One table (participants, trials, metrics, surveys, audit): rows as JSON, or CSV text;
        ``personal`` adds demographics and consent (audited)."""
        return self.request(
            "GET", f"/api/studies/{study}/export/{table}", params={"format": format, "personal": str(personal).lower()}
        )

    # -- participants and sessions -----------------------------------------------------------------
    def consent(self, participant_id: int, version: str) -> Enrolment:
        """Record the participant's signed consent form (its ``version``)."""
        return self.request("POST", f"/api/participants/{participant_id}/consent", json={"version": version})

    def demographics(self, participant_id: int, **values: Any) -> Enrolment:
        """Record the demographics: age, gender, handedness, field_of_study, robot_familiarity (1-5)."""
        return self.request("POST", f"/api/participants/{participant_id}/demographics", json=values)

    def link(self, participant_id: int) -> str:
        """The token of the participant's own link (``/p/<token>``: their survey and instructions)."""
        return self.request("GET", f"/api/participants/{participant_id}/link")["token"]

    def revoke_link(self, participant_id: int) -> str:
        """Revoke the participant's link; returns the new one's token."""
        return self.request("POST", f"/api/participants/{participant_id}/link/revoke")["token"]

    def session(self, session_id: int) -> SessionView:
        """The session: its state, what it waits for, its schedule with every attempt."""
        return self.request("GET", f"/api/sessions/{session_id}")

    def advance(self, session_id: int, to: str | None, note: str | None = None) -> SessionView:
        """Move the session to its next state ``to`` (409 says what is allowed, and why not yet);
        ``to`` may be a session view's ``next``, which is None only once it is complete."""
        if to is None:
            raise ValueError(f"session {session_id} has no next state: it is complete")
        return self.request("POST", f"/api/sessions/{session_id}/transition", json={"to": to, "note": note})

    def start_trial(self, session_id: int, **body: Any) -> Attempt:
        """Start the block's next trial (or ``schedule_index=``), or in competency training a
        practice trial (``task=``, ``direction=``); answers the running attempt."""
        return self.request("POST", f"/api/sessions/{session_id}/trials", json=body)

    def trial(self, attempt_id: int) -> Attempt:
        """One attempt, with its metrics once it has ended."""
        return self.request("GET", f"/api/trials/{attempt_id}")

    def stop_trial(self, attempt_id: int, reason: str = "operator") -> Attempt:
        """Stop the running attempt (it ends as aborted, ``stopped``)."""
        return self.request("POST", f"/api/trials/{attempt_id}/stop", json={"reason": reason})

    def invalidate(self, attempt_id: int, reason: str) -> Attempt:
        """Mark an attempt invalid (it stays on record; the trial is run again)."""
        return self.request("POST", f"/api/trials/{attempt_id}/invalidate", json={"reason": reason})

    def exclude_trial(self, session_id: int, schedule_index: int, reason: str) -> SessionView:
        """Leave scheduled trial ``schedule_index`` of the current block out, with a reason
        (audited); answers the session. 409 while it runs or once it completed."""
        return self.request(
            "POST", f"/api/sessions/{session_id}/trials/{schedule_index}/exclude", json={"reason": reason}
        )

    def results(self, study: str) -> dict[str, Any]:
        """The study's results: per-controller and per-participant means of the analysed trials,
        and ``outcomes``, what became of every attempt and scheduled trial."""
        return self.request("GET", f"/api/studies/{study}/results")

    def wait_trial(self, attempt_id: int, timeout_s: float = 120.0, poll_s: float | None = None) -> Attempt:
        """Wait until the attempt is no longer running, and return it.

        The server says when: the wait holds its live stream open (``GET /api/live?events=changed``)
        and reads the attempt when the stream opens, on each ``changed`` event about its trial,
        and at least every :data:`RECHECK_S` (a lost event cannot hang it); no polling. With
        ``poll_s``, or through an in-process app (:meth:`for_app`), or where the stream is refused,
        it reads the attempt every ``poll_s`` (0.1 s) instead.
        """
        deadline = time.monotonic() + timeout_s
        t = self.trial(attempt_id)
        if t["state"] != "running":
            return t
        if poll_s is None and self.live:
            found = self._wait_live(attempt_id, str(t["trial_key"]), deadline)
            if found is not None:
                return found
        while True:
            t = self.trial(attempt_id)
            if t["state"] != "running":
                return t
            if time.monotonic() > deadline:
                raise TimeoutError(f"trial {t['trial_key']} still running after {timeout_s} s")
            time.sleep(poll_s or 0.1)

    def _wait_live(self, attempt_id: int, trial_key: str, deadline: float) -> Attempt | None:
        """The live-stream wait of :meth:`wait_trial`: the ended attempt, or None to poll instead."""
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        while True:
            checked = time.monotonic()
            try:
                with self.http.stream(
                    "GET",
                    "/api/live",
                    params={"events": "changed"},
                    headers=headers,
                    timeout=httpx.Timeout(10.0, read=RECHECK_S),
                ) as response:
                    if response.status_code != 200:
                        return None  # an older server, or not signed in: poll
                    event = ""
                    for line in response.iter_lines():
                        if line.startswith("event:"):
                            event = line[6:].strip()
                            continue
                        about = line.startswith("data:") and (
                            event == "hello" or json.loads(line[5:]).get("trial_key") == trial_key
                        )
                        if about or time.monotonic() - checked >= RECHECK_S:
                            checked = time.monotonic()
                            t = self.trial(attempt_id)
                            if t["state"] != "running":
                                return t
                        if time.monotonic() > deadline:
                            raise TimeoutError(f"trial {trial_key} still running")
            except httpx.ReadTimeout:
                pass  # a quiet stream: open it again (its hello makes the attempt be read)
            except (httpx.RemoteProtocolError, httpx.ConnectError):
                time.sleep(0.2)  # a dropped stream, a server restarting
            if time.monotonic() > deadline:
                raise TimeoutError(f"trial {trial_key} still running")

    def submit_survey(self, session_id: int, survey_index: int, answers: dict[str, int]) -> dict[str, Any]:
        """Enter the participant's answers (statement id -> 1..5) to survey ``survey_index``."""
        return self.request(
            "POST", f"/api/sessions/{session_id}/surveys", json={"survey_index": survey_index, "answers": answers}
        )

    def control(self) -> dict[str, Any]:
        """The control process: running, state, controller, 3D view port, site, E-STOP latch."""
        return self.request("GET", "/api/control")

    def estop(self, reason: str = "operator") -> EstopPressed:
        """Stop the robot now (latches until an operator resets it)."""
        return self.request("POST", "/api/control/estop", json={"reason": reason})

    # -- a participant's link ----------------------------------------------------------------------
    def participant_survey(self, token: str) -> dict[str, Any]:
        """What a participant's link shows: the survey due now (``survey_index``, ``label``,
        ``instrument`` with its items), or ``survey_index`` None."""
        return self.request("GET", f"/api/participant/{token}/survey")

    def participant_submit(self, token: str, survey_index: int, answers: dict[str, int]) -> dict[str, Any]:
        """Submit the answers through the participant's link, as their tablet does."""
        return self.request(
            "POST", f"/api/participant/{token}/survey", json={"survey_index": survey_index, "answers": answers}
        )

    def participant_instructions(self, token: str) -> dict[str, Any]:
        """The leader's instructions for the next trial (task, start and goal poses)."""
        return self.request("GET", f"/api/participant/{token}/instructions")
