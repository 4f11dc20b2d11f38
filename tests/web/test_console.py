"""The console, the participant survey and the leader's view, in real headless Chromium."""

from __future__ import annotations

import csv
import re
import time
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.web.conftest import ADMIN_PASSWORD, ARTIFACTS, ConsoleServer, Offline, screenshot

TRIAL_S = 90_000  # ms: a simulated trial, including a control process busy on 2 cores


def expect(locator: Any) -> Any:
    from playwright.sync_api import expect as _expect

    return _expect(locator)


def new_page(browser: Any, offline: Offline, *, tablet: bool = False, **kw: Any) -> tuple[Any, list[str]]:
    viewport = {"width": 1024, "height": 1366} if tablet else {"width": 1400, "height": 1000}
    context = offline.attach(browser.new_context(viewport=viewport, has_touch=tablet, accept_downloads=True, **kw))
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    return page, errors


def sign_in(page: Any) -> None:
    expect(page.locator("#login")).to_be_visible()
    page.fill("#password", ADMIN_PASSWORD)
    page.click("#login button[type=submit]")
    expect(page.locator("#who")).to_have_text("admin")


# Whether a simulated participant completes a trial with EVIC is the people model's prediction,
# so the console is driven as an operator would: a trial that did not complete is run again.
TRIES = 4


def run_trial(page: Any, index: int, first_attempt: int = 1) -> int:
    """Run the schedule's trial ``index`` until an attempt completes; returns that attempt's number."""
    row = page.locator(f'#schedule tr[data-index="{index}"]')
    for attempt in range(first_attempt, first_attempt + TRIES):
        page.click("#start-trial")
        expect(row).to_contain_text(re.compile(rf"a{attempt} (completed|aborted|timed out)"), timeout=TRIAL_S)
        if f"a{attempt} completed" in row.inner_text():
            expect(row.locator("td:nth-child(7) .pill")).to_have_text("completed")
            return attempt
    raise AssertionError(f"trial {index}: no attempt completed in {TRIES}")


def run_practice(page: Any) -> None:
    """Practise until an attempt completes (as competency training does)."""
    summary = page.locator("#practice-summary")
    before = int((summary.inner_text().split(" ")[0]) or 0) if summary.count() else 0
    for k in range(1, TRIES + 1):
        page.click("#start-trial")
        expect(summary).to_contain_text(f"{before + k} practice trial(s)", timeout=TRIAL_S)
        expect(summary).not_to_contain_text("running", timeout=TRIAL_S)
        if summary.inner_text().rstrip().endswith("completed"):
            return
    raise AssertionError(f"no practice attempt completed in {TRIES}")


def consent_and_demographics(page: Any, *, age: int, gender: str, handedness: str, field: str) -> None:
    """Tick the signed consent, then fill and save the demographics."""
    page.check("#consent-signed")
    page.click("#consent-form button[type=submit]")
    expect(page.locator("#demographics-form")).to_be_visible()
    page.fill("#age", str(age))
    page.fill("#gender", gender)
    page.select_option("#handedness", handedness)
    page.fill("#field", field)
    page.click("#demographics-form button[type=submit]")


def answer_survey(tab: Any, value: int) -> None:
    items = tab.locator("fieldset.item")
    expect(items.first).to_be_visible()
    for i in range(items.count()):
        items.nth(i).locator("label").nth(value - 1).click()


@pytest.mark.slow
def test_a_full_session_runs_through_the_console_and_the_participant_link(
    browser: Any, fast_server: ConsoleServer
) -> None:
    offline = Offline()
    page, errors = new_page(browser, offline)
    page.goto(fast_server.url + "/")
    screenshot(page, "01-sign-in")
    sign_in(page)
    expect(page.locator("#studies")).to_contain_text("Console test study")
    screenshot(page, "02-studies")
    page.click("text=Console test study")
    expect(page.locator("#enrol")).to_be_visible()
    page.click("#enrol")

    # Consent (refused until the form is ticked), then demographics.
    expect(page.locator("#consent-form")).to_be_visible()
    screenshot(page, "03-session-consent")
    page.click("#consent-form button[type=submit]")
    expect(page.locator("#banner")).to_contain_text("Tick")
    consent_and_demographics(page, age=29, gender="female", handedness="left", field="mechanical engineering")

    # Competency training on both controllers, on the simulated lab; the live 3D view is embedded
    # (shown with a click: this Chromium renders in software, where it starts hidden).
    expect(page.locator("#practice-task")).to_be_visible()
    page.click("#viser-toggle")
    expect(page.frame_locator("#viser").locator("canvas").first).to_be_attached(timeout=60_000)
    for n in (1, 2):
        page.select_option("#practice-task", "translation")
        page.click("#start-trial")
        # Live telemetry reaches the plots while the trial runs (a fast simulated trial takes a
        # few seconds of wall time, so this is checked as it streams, not after it ended).
        expect(page.locator("#plot-torque")).not_to_have_attribute("data-samples", "0", timeout=TRIAL_S)
        expect(page.locator("#plot-twist")).not_to_have_attribute("data-samples", "0", timeout=TRIAL_S)
        # This partner's first attempt is on the page (the plots may still show the last
        # partner's trial), and it has ended.
        expect(page.locator("#practice-summary")).to_contain_text(
            re.compile(r"^1 practice trial\(s\)"), timeout=TRIAL_S
        )
        expect(page.locator("#practice-summary")).not_to_contain_text("running", timeout=TRIAL_S)
        if not page.locator("#practice-summary").inner_text().rstrip().endswith("completed"):
            run_practice(page)
        if n == 1:
            screenshot(page, "04-session-competency")
        page.click("#advance")
    expect(page.locator("#action h2")).to_contain_text("Block 1")
    session_url = page.url

    # Block 1, with one trial marked invalid and repeated.
    done = run_trial(page, 0)
    page.click('[data-invalidate="0"]')
    page.fill('#schedule tr[data-index="0"] input', "participant stumbled")
    page.click('[data-confirm="0"]')
    expect(page.locator('#schedule tr[data-index="0"]')).to_contain_text(f"a{done} invalid")
    again = run_trial(page, 0, first_attempt=done + 1)
    expect(page.locator('#schedule tr[data-index="0"]')).to_contain_text(f"a{again} completed")
    run_trial(page, 1)
    screenshot(page, "05-session-block")
    page.click("#advance")
    expect(page.locator("#action h2")).to_contain_text("Survey 1")

    # The participant's tablet: the survey from the link (validation first), then a thank-you.
    link = page.get_attribute("#survey-link", "href")
    assert link
    assert "/p/" in link
    expect(page.locator("#qr")).to_have_js_property("complete", True)
    assert (
        page.locator("#qr").evaluate("img => img.naturalWidth") >= 250
    )  # the QR code drew (its size follows the link's length)
    tab, tab_errors = new_page(browser, offline, tablet=True)
    tab.goto(link)
    expect(tab.locator("#survey h1")).to_have_text("Your partner")
    tab.click("#submit")
    expect(tab.locator("#form-error")).to_contain_text("Please answer every statement (12 left)")
    answer_survey(tab, 4)
    screenshot(tab, "06-participant-survey")
    tab.click("#submit")
    expect(tab.locator("#message")).to_contain_text("Thank you")
    screenshot(tab, "07-participant-thanks")
    token = link.rsplit("/p/", 1)[1]
    survey_api = f"{fast_server.url}/api/participant/{token}/survey"

    # The console follows without a reload: the survey moved the session on to block 2.
    expect(page.locator("#action h2")).to_contain_text("Block 2")

    # The leader's tablet view shows the next task with the coloured walls.
    tab.goto(link + "/leader")
    expect(tab.locator("#instruction")).to_have_text("Move the table to your LEFT")
    expect(tab.locator("#start .wall-green")).to_be_attached()
    expect(tab.locator("#end .wall-purple")).to_be_attached()
    screenshot(tab, "08-leader-instructions")

    # The server restarts; the console reconnects by itself and keeps the operator's place.
    fast_server.restart()
    expect(page.locator("#connection")).to_have_text("live", timeout=60_000)
    assert page.url == session_url
    # The embedded 3D view follows the restarted control process to its new port.
    status = fast_server.control_status()
    assert status is not None
    port = status["viser_port"]
    expect(page.locator("#viser")).to_have_attribute("src", re.compile(rf":{port}/$"), timeout=30_000)
    expect(page.locator("#action h2")).to_contain_text("Block 2")
    expect(page.locator("#login")).to_have_count(0)

    run_trial(page, 2)
    run_trial(page, 3)
    page.click("#advance")
    tab.goto(link)
    answer_survey(tab, 2)
    tab.click("#submit")
    expect(tab.locator("#message")).to_contain_text("Thank you")
    # A survey cannot be submitted twice: a different second answer is refused.
    second = tab.request.post(survey_api, data={"survey_index": 2, "answers": dict.fromkeys(_items(fast_server), 5)})
    assert second.status == 409, second.text()
    tab.reload()
    expect(tab.locator("#message")).to_contain_text("Nothing to answer")

    expect(page.locator("#action h2")).to_have_text("Debrief")
    page.click("#advance")
    expect(page.locator("#action h2")).to_have_text("Session complete")
    page.fill("#note", "Participant asked for a break after block 1.")
    page.click("#add-note")
    expect(page.locator(".notes li")).to_contain_text("asked for a break")
    screenshot(page, "09-session-complete")

    # The study page: participants, progress, balance, results; an export downloaded.
    page.goto(fast_server.url + "/#/study/uitest")
    expect(page.locator("#participants")).to_contain_text("complete")
    expect(page.locator("#results-study tbody tr")).to_have_count(2)
    screenshot(page, "10-study-results")
    with page.expect_download() as download:
        page.click('[data-table="trials"]')
    target = ARTIFACTS / "exports" / "uitest_trials.csv"
    target.parent.mkdir(parents=True, exist_ok=True)
    download.value.save_as(str(target))
    with target.open() as f:
        rows = list(csv.DictReader(f))
    # Every attempt is exported, whatever became of it: 2+ practice, 4 completed trials, the
    # invalidated one, and any that did not complete (run again).
    states = [r["state"] for r in rows]
    assert states.count("invalid") == 1
    assert sum(1 for r in rows if r["state"] == "completed" and int(r["schedule_index"]) >= 0) == 4
    assert sum(1 for r in rows if int(r["schedule_index"]) < 0 and r["state"] == "completed") == 2
    assert set(states) <= {"completed", "invalid", "aborted"}

    assert errors == []
    assert tab_errors == []
    assert offline.outside == [], f"the pages reached outside this machine: {offline.outside[:5]}"


def test_a_session_starts_in_the_console_and_its_practice_trial_streams_live(
    browser: Any, fast_server: ConsoleServer
) -> None:
    """The cheaper twin of the full session above (which is ``slow``): sign in, enrol, consent,
    demographics, one practice trial with live telemetry and the 3D view, its outcome listed."""
    offline = Offline()
    page, errors = new_page(browser, offline)
    page.goto(fast_server.url + "/")
    sign_in(page)
    page.click("text=Console test study")
    page.click("#enrol")
    consent_and_demographics(page, age=41, gender="male", handedness="right", field="nursing")
    expect(page.locator("#practice-task")).to_be_visible()
    # The controllers' names are hidden behind the blinded labels until the operator shows them.
    schedule = page.locator("#schedule")
    expect(schedule).to_contain_text("A")
    for hidden in (schedule, page.locator("#control")):
        expect(hidden).not_to_contain_text(re.compile(r"evic|nnpc|bmvic|passive|admittance"))
    page.check("#show-controllers")
    expect(schedule).to_contain_text(re.compile(r"evic|nnpc|bmvic|passive|admittance"))
    page.uncheck("#show-controllers")
    expect(schedule).not_to_contain_text(re.compile(r"evic|nnpc|bmvic|passive|admittance"))
    # The partner's operating instructions, as the study file words them, or that it gives none.
    expect(page.locator("#operating")).to_contain_text(
        re.compile(r"Lift the handle away from where you walk|gives no operating instructions for partner B")
    )
    # Headless Chromium renders WebGL in software: the 3D view starts hidden, not loaded, and the
    # light 2D top view takes its place.
    expect(page.locator("#live-top")).to_be_visible()
    expect(page.locator("#viser")).to_be_hidden()
    assert page.locator("#viser").get_attribute("src") is None
    expect(page.locator("#viser-toggle")).to_contain_text("renders it in software")
    page.select_option("#practice-task", "rotation")
    page.select_option("#practice-direction", "ccw")
    page.click("#start-trial")
    expect(page.locator("#plot-torque")).not_to_have_attribute("data-samples", "0", timeout=TRIAL_S)
    summary = page.locator("#practice-summary")
    expect(summary).to_contain_text(re.compile(r"^1 practice trial\(s\)"), timeout=TRIAL_S)
    expect(summary).not_to_contain_text("running", timeout=TRIAL_S)
    expect(summary).to_contain_text(re.compile(r"(completed|aborted|timeout)$"))
    expect(page.locator("#start-trial")).to_be_enabled()
    assert int(page.locator("#live-top").get_attribute("data-points") or 0) > 0  # drawn from the telemetry
    page.click("#viser-toggle")  # one click shows the 3D view
    expect(page.frame_locator("#viser").locator("canvas").first).to_be_attached(timeout=60_000)
    expect(page.locator("#live-top")).to_be_hidden()
    page.click("#viser-toggle")  # and hides it again (for the next pages of this browser too)
    # How the trial kept up with the wall: this server runs its trials as fast as they go.
    expect(page.locator("#real-time")).to_have_text("not paced (faster than real time)")
    expect(page.locator('#card-numbers dd[data-metric="real_time_factor"]')).to_contain_text(
        re.compile(r"^[0-9.]+× real time \(not paced\)$")
    )
    assert errors == []
    assert offline.outside == [], f"the pages reached outside this machine: {offline.outside[:5]}"


def _card_number(page: Any, metric: str) -> str:
    return page.locator(f'#card-numbers dd[data-metric="{metric}"]').inner_text().strip()


def _shown(value: Any, digits: int, unit: str) -> str:
    return "–" if value is None else f"{value:.{digits}f}{f' {unit}' if unit else ''}"


REASON = "the partner cannot finish in time: the board stalled halfway twice and the participant asked to go on"


def test_a_session_with_a_failing_controller_gets_through_with_cards_replay_and_downloads(
    browser: Any, fast_server: ConsoleServer
) -> None:
    """A controller whose block trials cannot complete, through the whole session: each
    attempt's card says why it ended, the operator excludes one trial with a reason and the
    attempt limit excludes the others, the blocks end, the outcomes count them; a trial replays
    (scrubbed to a time, the plots and the 3D view follow) and its file downloads as a CSV with
    units; a missing file is said so, and nothing breaks."""
    offline = Offline()
    p = fast_server.session_in_competency("uifail")
    token = fast_server.token()
    page, errors = new_page(browser, offline)
    page.goto(f"{fast_server.url}/#/session/{p['session_id']}")
    sign_in(page)
    expect(page.locator("#practice-task")).to_be_visible()
    # "Competent" only after practice with the partner.
    expect(page.locator("#advance")).to_be_disabled()
    expect(page.locator("#advance-why")).to_contain_text("after a practice trial with partner")
    page.click("#start-trial")
    summary = page.locator("#practice-summary")
    expect(summary).to_contain_text(re.compile(r"^1 practice trial\(s\)"), timeout=TRIAL_S)
    expect(summary).not_to_contain_text("running", timeout=TRIAL_S)
    expect(page.locator("#advance")).to_be_enabled()

    # The practice attempt's card: the numbers are the attempt's stored metrics.
    practice = fast_server.api("GET", f"/api/sessions/{p['session_id']}", token=token)["practice"][0]
    m = fast_server.api("GET", f"/api/trials/{practice['id']}", token=token)["metrics"]
    expect(page.locator("#card-key")).to_have_text(practice["trial_key"])
    expect(page.locator("#mode-timeline")).to_be_visible(timeout=TRIAL_S)
    if practice["state"] == "completed":
        assert _card_number(page, "completion_time_s") == _shown(m["completion_time_s"], 2, "s")
    else:
        assert _card_number(page, "completion_time_s") == "none: not completed"
    # The paper's sums with their units (a translation practised: metres).
    assert practice["spec"]["task"] == "translation"
    assert _card_number(page, "mje") == _shown(m.get("mje"), 1, "m × samples")
    assert _card_number(page, "mtm") == _shown(m.get("mtm"), 0, "(N·m/s)² × samples")
    assert _card_number(page, "final_position_error_m") == _shown(m["final_position_error_m"], 3, "m")
    assert _card_number(page, "final_angle_error_rad") == _shown(m["final_angle_error_rad"], 3, "rad")
    screenshot(page, "11-trial-card")

    # Replay: scrubbed to 1.0 s, the clock, the plots and the mode follow.
    expect(page.locator("#replay-scrub")).to_be_visible()
    page.locator("#replay-scrub").evaluate("el => { el.value = '1.0'; el.dispatchEvent(new Event('input')); }")
    expect(page.locator("#replay-time")).to_have_text("1.00 s")
    expect(page.locator("#timer")).to_have_text("1.0 s")
    expect(page.locator("#mode")).to_contain_text("(replay)")
    # The live 3D view follows the replay between trials.
    page.locator("#replay-scrub").evaluate("el => el.dispatchEvent(new Event('change'))")
    expect(page.locator("#viser + p, .card p.inline.muted").first).to_contain_text("at 1.0 s (replay)")
    samples = int(page.locator("#plot-torque").get_attribute("data-samples") or 0)
    assert samples > 10  # the torques recorded in the first second, drawn
    page.locator("#replay-scrub").evaluate("el => { el.value = '0.5'; el.dispatchEvent(new Event('input')); }")
    expect(page.locator("#replay-time")).to_have_text("0.50 s")
    assert int(page.locator("#plot-torque").get_attribute("data-samples") or 0) < samples
    page.select_option("#replay-speed", "4")  # four times as fast: the rest of the trial in a quarter of its time
    page.click("#replay-play")
    expect(page.locator("#replay-play")).to_have_text("▶ Replay", timeout=TRIAL_S)  # played to its end
    screenshot(page, "12-trial-replay")

    # Its file, downloaded as a CSV: units in the column names.
    with page.expect_download() as download:
        page.click('#trial-card [data-download="csv"]')
    target = ARTIFACTS / "exports" / f"{practice['trial_key']}.csv"
    target.parent.mkdir(parents=True, exist_ok=True)
    download.value.save_as(str(target))
    with target.open() as f:
        rows = list(csv.DictReader(f))
    assert {"channel", "t_s", "x_m", "y_m", "fx_n", "tz_nm"} <= set(rows[0])
    assert {r["channel"] for r in rows} >= {"mocap", "ft_left", "ft_right"}

    # Block 1: every trial times out. The first is excluded by the operator, with a reason.
    page.click("#advance")
    expect(page.locator("#action h2")).to_contain_text("Competency training 2")
    page.click("#start-trial")  # one practice trial with the other partner, whatever its outcome
    expect(page.locator("#practice-summary")).to_contain_text(re.compile(r"^1 practice trial\(s\)"), timeout=TRIAL_S)
    expect(page.locator("#practice-summary")).not_to_contain_text("running", timeout=TRIAL_S)
    page.click("#advance")
    expect(page.locator("#action h2")).to_contain_text("Block 1")
    first = page.locator('#schedule tr[data-index="0"]')
    page.click("#start-trial")
    expect(first).to_contain_text("a1 timed out", timeout=TRIAL_S)
    expect(page.locator("#card-status")).to_have_text("timed out")
    expect(page.locator('#card-numbers dd[data-metric="completion_time_s"]')).to_have_text("none: not completed")
    page.click('[data-exclude="0"]')
    page.click('[data-confirm-exclude="0"]')  # no reason: refused
    expect(page.locator("#banner")).to_contain_text("Not excluded")
    page.click('[data-exclude="0"]')
    page.fill('[data-exclude-reason="0"]', REASON)
    page.click('[data-confirm-exclude="0"]')
    expect(first.locator(".pill").first).to_have_text("excluded")
    expect(first).to_contain_text(f"admin: {REASON}")
    # On a lab PC's screen the row with its reason keeps its attempts in the card (on one line
    # the reason pushed them out of it).
    page.set_viewport_size({"width": 1280, "height": 800})
    card = page.locator("#schedule").locator("xpath=..").bounding_box()
    cell = first.locator("td.attempts").bounding_box()
    assert card is not None
    assert cell is not None
    assert cell["x"] + cell["width"] <= card["x"] + card["width"] + 1, (cell, card)
    page.set_viewport_size({"width": 1400, "height": 1000})
    # The second reaches the study's attempt limit (2) and is excluded; the block can end.
    second = page.locator('#schedule tr[data-index="1"]')
    for attempt in (1, 2):
        page.click("#start-trial")
        expect(second).to_contain_text(f"a{attempt} timed out", timeout=TRIAL_S)
    expect(second).to_contain_text("attempt limit: 2 attempts did not complete")
    expect(page.locator("#advance")).to_be_enabled()
    screenshot(page, "13-excluded-trials")

    # A trial whose file is gone: the card says so, the page goes on working.
    attempts = fast_server.api("GET", f"/api/sessions/{p['session_id']}", token=token)["trials"][1]["attempts"]
    gone = fast_server.api("GET", f"/api/trials/{attempts[0]['id']}", token=token)["trial_file"]
    Path(gone).unlink()
    page.click(f'#schedule [data-attempt="{attempts[0]["id"]}"]')
    expect(page.locator("#card-error")).to_contain_text("is missing")
    page.click(f'#schedule [data-attempt="{attempts[1]["id"]}"]')
    expect(page.locator("#replay-scrub")).to_be_visible()

    # The whole session gets through: survey 1 (answered on the participant's link), block 2
    # (every trial fails again, and the attempt limit excludes it), survey 2, debrief, complete.
    link = fast_server.api("GET", f"/api/participants/{p['id']}/link", token=token)["token"]
    items = [i["id"] for i in fast_server.api("GET", f"/api/participant/{link}/survey")["instrument"]["items"]]
    for survey in (1, 2):
        page.click("#advance")
        expect(page.locator("#action h2")).to_contain_text(f"Survey {survey}")
        fast_server.api(
            "POST", f"/api/participant/{link}/survey", {"survey_index": survey, "answers": dict.fromkeys(items, 3)}
        )
        if survey == 2:
            break
        expect(page.locator("#action h2")).to_contain_text("Block 2")
        for index in (2, 3):
            row = page.locator(f'#schedule tr[data-index="{index}"]')
            for attempt in (1, 2):
                page.click("#start-trial")
                expect(row).to_contain_text(f"a{attempt} timed out", timeout=TRIAL_S)
        expect(page.locator("#advance")).to_be_enabled()
    expect(page.locator("#debrief")).to_be_visible()
    page.click("#advance")
    expect(page.locator("#action h2")).to_have_text("Session complete")

    # The study's outcomes count every attempt and both exclusions.
    page.goto(f"{fast_server.url}/#/study/uifail")
    trials = fast_server.api("GET", f"/api/sessions/{p['session_id']}", token=token)["trials"]
    first, second = trials[0]["controller"], trials[2]["controller"]
    for condition, attempts in ((first, "3"), (second, "4")):
        row = page.locator(f'#outcomes tr[data-condition="{condition}"][data-task="translation"]')
        expect(row.locator('[data-key="attempts"]')).to_have_text(attempts)
        expect(row.locator('[data-key="timed_out"]')).to_have_text(attempts)
        expect(row.locator('[data-key="excluded"]')).to_have_text("2")
        expect(row.locator('[data-key="completed"]')).to_have_text("0")
    screenshot(page, "14-study-outcomes")
    assert errors == []
    assert offline.outside == [], f"the pages reached outside this machine: {offline.outside[:5]}"


def test_the_api_docs_render_with_nothing_loaded_from_outside(browser: Any, fast_server: ConsoleServer) -> None:
    """Swagger UI and ReDoc, from this server's own assets, on a machine with no way out."""
    offline = Offline()
    page, errors = new_page(browser, offline)
    page.goto(fast_server.url + "/docs")
    expect(page.locator(".swagger-ui .info .title")).to_contain_text("comanip")
    expect(
        page.locator(".opblock-summary-path", has_text="/api/sessions/{session_id}/trials/{schedule_index}/exclude")
    ).to_be_visible()
    expect(page.locator(".btn.authorize")).to_be_visible()  # the bearer scheme
    screenshot(page, "15-api-docs")
    page.goto(fast_server.url + "/redoc")
    expect(page.locator("h1", has_text="comanip")).to_be_visible()
    screenshot(page, "16-api-redoc")
    assert errors == []
    assert offline.outside == [], f"the docs reached outside this machine: {offline.outside[:5]}"


def _items(server: ConsoleServer) -> list[str]:
    from server.protocol.instruments import bundled_instrument

    return [item.id for item in bundled_instrument("comanip-partner-12").items]


def test_estop_stops_a_running_trial_with_ten_consoles_open_on_the_session(
    browser: Any, realtime_server: ConsoleServer
) -> None:
    offline = Offline()
    p = realtime_server.session_in_competency("uitest")
    url = f"{realtime_server.url}/#/session/{p['session_id']}"
    first, errors = new_page(browser, offline)
    first.goto(url)
    sign_in(first)
    expect(first.locator("#practice-task")).to_be_visible()
    state = first.context.storage_state()
    pages = [first]
    for _ in range(9):
        page, more = new_page(browser, offline, storage_state=state)
        errors += more
        page.goto(url)
        pages.append(page)
    for page in pages:
        expect(page.locator("#practice-task")).to_be_visible()
        expect(page.locator("#connection")).to_have_text("live")

    # The trial is led interactively (the operator drives the leader; nobody does here), so it
    # runs until it is stopped: a simulated participant could finish before the tenth console
    # on a busy machine had shown it running. Started through the API as a script would; every
    # console learns of it from the server.
    t0 = time.monotonic()
    realtime_server.api(
        "POST",
        f"/api/sessions/{p['session_id']}/trials",
        {"task": "translation", "direction": "left", "leader": "interactive"},
        token=realtime_server.token(),
    )
    for page in pages:  # every console learns of the start and receives telemetry
        expect(page.locator("#stop-trial")).to_be_enabled(timeout=30_000)
        expect(page.locator("#plot-torque")).not_to_have_attribute("data-samples", "0", timeout=30_000)
    all_live_s = time.monotonic() - t0
    expect(pages[0].locator("#mode")).not_to_have_text("–")
    # Paced in real time: its factor and deadline misses show live (their values are the machine's).
    expect(pages[0].locator("#real-time")).to_contain_text(re.compile(r"× real time · \d+ deadline misses"))
    screenshot(pages[0], "11-session-running-realtime")

    pages[6].click("#estop")
    # The press's answer ("E-STOP sent") and the control process's safety event, which comes over
    # the live stream, may reach the banner in either order: either says the robot was told.
    expect(pages[6].locator("#banner")).to_contain_text(
        re.compile(r"E-STOP sent|Safety: estop: operator pressed E-STOP")
    )
    estop_url = realtime_server.api("GET", "/api/control", token=realtime_server.token())["estop_url"]
    assert httpx.get(estop_url.replace("/estop", "/health")).json()["presses"] == 1  # through the E-STOP's own listener
    for page in pages:  # the E-STOP latches on every open console: no trial can start
        expect(page.locator("#practice-summary")).to_contain_text("aborted", timeout=30_000)
        expect(page.locator("#latch")).to_be_visible(timeout=30_000)
        expect(page.locator("#latch-text")).to_contain_text("operator pressed E-STOP in the console (signed in: admin)")
        expect(page.locator("#start-trial")).to_be_disabled()
    screenshot(pages[6], "12-session-after-estop")
    # The latch stays in sight however far the page is scrolled (a short window, scrolled to its end).
    pages[1].set_viewport_size({"width": 900, "height": 320})
    pages[1].evaluate("window.scrollTo(0, document.body.scrollHeight)")
    assert pages[1].evaluate("window.scrollY") > 0  # the page did scroll
    box = pages[1].locator("#latch").bounding_box()
    assert box is not None
    assert 0 <= box["y"] < 320, box
    pages[2].once("dialog", lambda dialog: dialog.accept("participant rested, robot checked"))
    pages[2].click("#latch-reset")
    for page in pages:  # one operator's reset, with its reason, releases every console
        expect(page.locator("#latch")).to_be_hidden(timeout=30_000)
        expect(page.locator("#start-trial")).to_be_enabled()
    screenshot(pages[2], "12b-session-after-estop-reset")
    audit = realtime_server.api("GET", "/api/audit", token=realtime_server.token())
    assert [e["action"] for e in audit if e["action"].startswith("control.estop")][-2:] == [
        "control.estop",
        "control.estop_reset",
    ]
    session = realtime_server.api("GET", f"/api/sessions/{p['session_id']}", token=realtime_server.token())
    (attempt,) = session["practice"]
    assert attempt["state"] == "aborted"
    assert "e-stop" in attempt["reason"]
    assert attempt["metrics"]["samples"]["ft_left"] > 0  # what was recorded before the stop is kept
    print(f"10 consoles showed the running trial with telemetry {all_live_s:.2f} s after Start")
    assert errors == []
    assert offline.outside == []


def test_an_unauthenticated_visitor_is_sent_to_sign_in_and_then_back(browser: Any, fast_server: ConsoleServer) -> None:
    offline = Offline()
    page, errors = new_page(browser, offline)
    page.goto(fast_server.url + "/#/study/uitest")
    expect(page.locator("#login")).to_be_visible()
    assert re.search(r"next=%23%2Fstudy%2Fuitest", page.url)
    expect(page.locator("#estop")).to_be_visible()  # the E-STOP is there before signing in too
    page.fill("#password", "wrong password")
    page.click("#login button[type=submit]")
    expect(page.locator("#login-error")).to_have_text("Wrong username or password.")
    sign_in(page)
    expect(page.locator("#enrol")).to_be_visible()
    assert page.url.endswith("#/study/uitest")
    expect(page.locator("#who")).to_have_text("admin")
    expect(page.locator("#connection")).to_have_text("live")
    # Signing out leaves no operator, Sign out or "live" in the header.
    page.click("#signout")
    expect(page.locator("#login")).to_be_visible()
    expect(page.locator("#who")).to_have_text("")
    expect(page.locator("#signout")).to_be_hidden()
    expect(page.locator("#connection")).to_have_text("signed out")
    assert errors == []


def participant_tablet(
    browser: Any, offline: Offline, server: ConsoleServer
) -> tuple[dict[str, Any], dict[str, Any], Any, list[str]]:
    """A participant in competency training and their link open on a tablet: (participant, link, tab, page errors)."""
    p = server.session_in_competency("uitest")
    link = server.api("GET", f"/api/participants/{p['id']}/link", token=server.token())
    tab, errors = new_page(browser, offline, tablet=True)
    tab.goto(server.url + link["path"])
    expect(tab.locator("#message")).to_contain_text("Nothing to answer")
    return p, link, tab, errors


def test_a_participant_link_cannot_open_the_console(browser: Any, fast_server: ConsoleServer) -> None:
    offline = Offline()
    p, link, tab, errors = participant_tablet(browser, offline, fast_server)
    tab.goto(f"{fast_server.url}/#/session/{p['session_id']}")
    expect(tab.locator("#login")).to_be_visible()
    for path in ("/api/studies", f"/api/sessions/{p['session_id']}", "/api/live"):
        assert (
            tab.request.get(fast_server.url + path, headers={"Authorization": f"Bearer {link['token']}"}).status == 401
        )
    tab.goto(fast_server.url + "/p/not-a-real-token")
    expect(tab.locator("#message")).to_contain_text("This link is not valid")
    screenshot(tab, "13-participant-bad-link")
    assert errors == []


def test_the_operator_issues_a_new_link_and_the_old_one_stops_opening(browser: Any, fast_server: ConsoleServer) -> None:
    offline = Offline()
    p, old, tab, tab_errors = participant_tablet(browser, offline, fast_server)
    page, errors = new_page(browser, offline)
    page.goto(f"{fast_server.url}/#/session/{p['session_id']}")
    sign_in(page)
    expect(page.locator("#survey-link")).to_have_attribute("href", fast_server.url + old["path"])
    page.once("dialog", lambda dialog: dialog.accept())
    page.click("#revoke-link")
    expect(page.locator("#banner")).to_contain_text("New link issued")
    expect(page.locator("#survey-link")).not_to_have_attribute("href", fast_server.url + old["path"])
    tab.reload()
    expect(tab.locator("#message")).to_contain_text("This link is not valid")
    tab.goto(page.locator("#survey-link").get_attribute("href"))
    expect(tab.locator("#message")).to_contain_text("Nothing to answer")
    assert errors == []
    assert tab_errors == []
    assert offline.outside == []


def test_a_request_to_outside_this_machine_is_recorded_and_fails(browser: Any, fast_server: ConsoleServer) -> None:
    """The check every page test ends with can fail: a fetch from outside is caught."""
    offline = Offline()
    page, _ = new_page(browser, offline)
    from playwright.sync_api import Error

    with pytest.raises(Error, match="ERR_NAME_NOT_RESOLVED"):
        page.goto("https://cdn.example.org/lib.js")
    assert offline.outside == ["https://cdn.example.org/lib.js"]
