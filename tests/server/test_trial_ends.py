"""A trial's end is stored by a path that cannot be lost: on PostgreSQL a 500-character
stop reason overflowed its column once "stopped: " was prefixed, and any failed write at a trial's
end left the attempt "running" for good, every later start refused."""

from __future__ import annotations

import time

import pytest

import server.crud.trials as trials_module
from server.crud.trials import fit
from tests.server.conftest import Lab
from tests.server.test_api import enrolled_in_block_1


def test_a_stop_reason_of_the_apis_maximum_length_is_stored_and_the_next_trial_starts(lab: Lab) -> None:
    p = enrolled_in_block_1(lab)
    first = lab.api.start_trial(p["session_id"])
    lab.api.stop_trial(first["id"], "r" * 500)
    stored = lab.api.request("GET", f"/api/trials/{first['id']}")
    assert stored["state"] == "aborted"
    assert stored["reason"].startswith("stopped: rrr")
    assert len(stored["reason"]) == 500
    assert stored["reason"].endswith("…")
    assert lab.api.start_trial(p["session_id"])["state"] == "running"


def test_a_trial_end_the_database_refuses_is_kept_and_stored_when_it_can_be(
    lab: Lab, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert lab.control is not None
    monkeypatch.setattr(trials_module, "END_RETRY_S", 0.05)
    service = lab.app.state.trials
    real = service._store_end
    failures = {"left": 3}

    def flaky(outcome):
        if failures["left"] > 0:
            failures["left"] -= 1
            raise RuntimeError("database is locked")
        real(outcome)

    monkeypatch.setattr(service, "_store_end", flaky)
    p = enrolled_in_block_1(lab)
    started = lab.api.start_trial(p["session_id"])
    lab.control.finish("completed", "leader said done")  # the first write fails: nothing raised to the reader
    pending = lab.api.control()["trial_ends_pending"]
    assert pending == [{"trial_key": started["trial_key"], "error": "database is locked"}]
    deadline = time.monotonic() + 5.0
    while lab.api.control()["trial_ends_pending"] and time.monotonic() < deadline:
        time.sleep(0.02)
    assert lab.api.control()["trial_ends_pending"] == []
    stored = lab.api.request("GET", f"/api/trials/{started['id']}")
    assert stored["state"] == "completed"
    assert stored["checksum"] == "ab" * 32
    assert lab.api.start_trial(p["session_id"])["state"] == "running"  # and nothing is stuck


def test_fit_keeps_short_text_and_cuts_long_text() -> None:
    assert fit("short") == "short"
    assert fit("x" * 600) == "x" * 499 + "…"


def test_twenty_simultaneous_starts_get_one_trial_and_no_server_error(tmp_path) -> None:
    """16 or more simultaneous starts exhausted the connection pool (each waiting for the start
    lock held a connection): 500s after ~30 s and the worker killed. Now each waiting start holds
    none, a concurrent one fails fast with 409, and a full pool would be a 503."""
    import concurrent.futures
    import os

    import httpx

    from experiments.localserver import LocalServer

    server = LocalServer(tmp_path, password="pool-test-password", realtime=True, viser=False)
    server.env.update(COMANIP_DB_POOL_SIZE="2", COMANIP_DB_POOL_TIMEOUT_S="2")
    with server:
        p = server.session_in_competency("hri")
        token = server.token()

        def start(_: int) -> tuple[int, float]:
            t0 = time.monotonic()
            response = httpx.post(
                f"{server.url}/api/sessions/{p['session_id']}/trials",
                json={"task": "translation", "direction": "left"},
                headers={"Authorization": f"Bearer {token}"},
                timeout=60,
            )
            return response.status_code, time.monotonic() - t0

        with concurrent.futures.ThreadPoolExecutor(20) as pool:
            results = list(pool.map(start, range(20)))
        codes = sorted(code for code, _ in results)
        assert codes.count(201) == 1, codes
        assert set(codes) <= {201, 409}, codes
        assert max(s for _, s in results) < 15.0, results
        control = server.api("GET", "/api/control", token=token)
        assert control["running"] is True
        assert control["crashes"] == []  # the worker was not killed
        assert os.environ.get("COMANIP_DB_POOL_SIZE") is None


def test_a_script_waits_for_a_trials_end_on_the_live_stream_not_by_polling(tmp_path) -> None:
    """wait_trial polled every 0.1 s (~90 reads a trial in a virtual study); it now holds
    ``/api/live?events=changed`` open and reads the attempt when told it changed."""
    import httpx

    from experiments.localserver import LocalServer
    from server.client import ComanipClient

    server = LocalServer(tmp_path, password="live-wait-password", realtime=False, viser=False)
    with server:
        p = server.session_in_competency("hri")
        reads: list[str] = []
        with ComanipClient(server.url) as api:
            api.login("admin", "live-wait-password")
            api.http.event_hooks["request"] = [lambda request: reads.append(f"{request.method} {request.url.path}")]
            started = api.start_trial(p["session_id"], task="translation", direction="left")
            t0 = time.monotonic()
            ended = api.wait_trial(started["id"], timeout_s=120)
            waited = time.monotonic() - t0
            assert ended["state"] in ("completed", "timeout", "aborted")
            attempt_reads = reads.count(f"GET /api/trials/{started['id']}")
            # the first read, one when the stream opens (again after each quiet 5 s), one for the
            # trial's start and two for its end (ended, then stored): not one per 0.1 s
            assert attempt_reads <= 4 + 2 * waited / 5.0, (attempt_reads, waited, reads)
            assert attempt_reads < waited / 0.1 / 4
            assert waited > 0.5  # a trial ran: polling would have read it every 0.1 s
            assert reads.count("GET /api/live") >= 1
            # the stream takes only known event types
            r = httpx.get(
                f"{server.url}/api/live",
                params={"events": "changed,gossip"},
                headers={"Authorization": f"Bearer {api.token}"},
                timeout=10,
            )
            assert r.status_code == 422
            assert "gossip" in r.text
