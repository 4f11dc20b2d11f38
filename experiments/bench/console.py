"""``comanip bench console``: is the console still responsive with many browsers on one session?

A real server (real-time simulated lab, as with a participant) and Debian's headless Chromium
driven by playwright. One practice trial runs with no browser open while the API's latency is
sampled (the baseline); then ``browsers`` consoles open the session, one of them starts a trial,
and the same latency is sampled again while every console receives the live stream. Reported:
the API latency with and without the browsers (and their ratio), how long after Start every
console shows the running trial, the live telemetry rate each console receives, and how long
after E-STOP every console shows the trial aborted.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from control.errors import ComanipError
from experiments.localserver import LocalServer

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
PASSWORD = "bench-console-password"


def _latency(server: LocalServer, path: str, token: str, samples: int) -> list[float]:
    out = []
    for _ in range(samples):
        t0 = time.perf_counter()
        server.api("GET", path, token=token)
        out.append((time.perf_counter() - t0) * 1000.0)
    return out


def _summary(ms: list[float]) -> dict[str, float]:
    ordered = sorted(ms)
    return {
        "median_ms": statistics.median(ordered),
        "p99_ms": ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))],
        "samples": len(ordered),
    }


def _wait(predicate: Any, timeout_s: float) -> float:
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout_s:
            raise ComanipError(f"timed out after {timeout_s} s")
        time.sleep(0.02)
    return time.monotonic() - t0


def bench_console(browsers: int = 10, samples: int = 200, telemetry_window_s: float = 3.0) -> dict[str, Any]:
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        raise ComanipError("bench console needs playwright (a dev dependency: pip install -e '.[dev]')") from None
    if not Path(CHROMIUM).exists():
        raise ComanipError(f"bench console needs Debian's chromium at {CHROMIUM} (`make test` installs it)")
    with (
        tempfile.TemporaryDirectory(prefix="comanip-bench-console-") as tmp,
        LocalServer(Path(tmp), password=PASSWORD, realtime=True, viser=False) as server,
    ):
        token = server.token()
        p = server.session_in_competency("hri")
        sid = p["session_id"]
        view = f"/api/sessions/{sid}"

        def running() -> dict[str, Any] | None:
            return server.api("GET", view, token=token)["running"]

        # Baseline: a trial running, no browser open.
        first = server.api(
            "POST", f"/api/sessions/{sid}/trials", {"task": "translation", "direction": "left"}, token=token
        )
        baseline = _latency(server, view, token, samples)
        server.api("POST", f"/api/trials/{first['id']}/stop", {"reason": "bench: baseline done"}, token=token)
        _wait(lambda: running() is None, 30.0)

        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            context = browser.new_context()
            page0 = context.new_page()
            page0.goto(f"{server.url}/#/session/{sid}")
            page0.fill("#password", PASSWORD)
            page0.click("#login button[type=submit]")
            page0.wait_for_selector("#start-trial:not([disabled])")
            state = context.storage_state()
            pages = [page0] + [browser.new_context(storage_state=state).new_page() for _ in range(browsers - 1)]
            for page in pages[1:]:
                page.goto(f"{server.url}/#/session/{sid}")
            for page in pages:
                page.wait_for_selector("#start-trial:not([disabled])")
                page.wait_for_function("document.querySelector('#connection').textContent === 'live'")

            t0 = time.monotonic()
            page0.click("#start-trial")
            for page in pages:
                page.wait_for_selector("#stop-trial:not([disabled])", timeout=30_000)
            start_to_all = time.monotonic() - t0
            counts0 = [int(page.get_attribute("#plot-torque", "data-samples") or 0) for page in pages]
            t_window = time.monotonic()
            loaded = _latency(server, view, token, samples)
            time.sleep(max(0.0, telemetry_window_s - (time.monotonic() - t_window)))
            window = time.monotonic() - t_window
            counts1 = [int(page.get_attribute("#plot-torque", "data-samples") or 0) for page in pages]
            rates = [(b - a) / window for a, b in zip(counts0, counts1, strict=True)]

            t0 = time.monotonic()
            pages[len(pages) // 2].click("#estop")
            for page in pages:
                page.wait_for_function(
                    "(document.querySelector('#practice-summary') || {textContent: "
                    "''}).textContent.includes('aborted')",
                    timeout=30_000,
                )
            estop_to_all = time.monotonic() - t0
            browser.close()
        base, with_browsers = _summary(baseline), _summary(loaded)
        return {
            "browsers": browsers,
            "machine": {"cpus": os.cpu_count()},
            "api_session_view": {
                "no_browsers": base,
                "with_browsers": with_browsers,
                "ratio_median": with_browsers["median_ms"] / base["median_ms"],
                "ratio_p99": with_browsers["p99_ms"] / base["p99_ms"],
            },
            "start_to_all_consoles_running_s": start_to_all,
            "telemetry_hz_per_console": {"min": min(rates), "median": statistics.median(rates)},
            "estop_to_all_consoles_aborted_s": estop_to_all,
        }


def _step_s(page: Any, click: str, then: str) -> float:
    t0 = time.perf_counter()
    page.click(click)
    page.wait_for_selector(then, state="visible", timeout=180_000)
    return time.perf_counter() - t0


def bench_console_view(participants: int = 3) -> dict[str, Any]:
    """``comanip bench console --view``: the click-to-next-step latency of a session's protocol
    steps (consent -> demographics, demographics -> competency training) in one headless
    Chromium (software WebGL, as on a PC without a GPU) with the embedded 3D view shown and
    hidden (the console's default where it detects a software renderer), on a real-time server
    that serves the view. The goal: every step under 1 s with the default."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        raise ComanipError("bench console needs playwright (a dev dependency: pip install -e '.[dev]')") from None
    if not Path(CHROMIUM).exists():
        raise ComanipError(f"bench console needs Debian's chromium at {CHROMIUM} (`make test` installs it)")
    steps: dict[str, list[float]] = {"hidden": [], "shown": []}
    renderer = None
    with (
        tempfile.TemporaryDirectory(prefix="comanip-bench-view-") as tmp,
        LocalServer(Path(tmp), password=PASSWORD, realtime=True, viser=True) as server,
        sync_playwright() as pw,
    ):
        token = server.token()
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        for mode in ("hidden", "shown") * participants:
            context = browser.new_context(viewport={"width": 1366, "height": 768})
            context.add_init_script(f"localStorage.setItem('comanip.view3d', '{'on' if mode == 'shown' else 'off'}')")
            page = context.new_page()
            p = server.api("POST", "/api/studies/hri/participants", token=token)
            page.goto(f"{server.url}/#/session/{p['session_id']}")
            page.fill("#password", PASSWORD)
            page.click("#login button[type=submit]")
            page.wait_for_selector("#consent-signed", timeout=60_000)
            if mode == "shown":  # the view loaded and rendering before the steps are timed
                page.frame_locator("#viser").locator("canvas").first.wait_for(state="attached", timeout=120_000)
                time.sleep(2.0)
            renderer = renderer or page.evaluate(
                "(() => { const gl = document.createElement('canvas').getContext('webgl'); if (!gl) return null; "
                "const i = gl.getExtension('WEBGL_debug_renderer_info'); "
                "return String(gl.getParameter(i ? i.UNMASKED_RENDERER_WEBGL : gl.RENDERER)); })()"
            )
            page.check("#consent-signed")
            steps[mode].append(_step_s(page, "#consent-form button[type=submit]", "#demographics-form"))
            page.fill("#age", "30")
            page.fill("#gender", "female")
            page.select_option("#handedness", "right")
            page.fill("#field", "physics")
            steps[mode].append(_step_s(page, "#demographics-form button[type=submit]", "#practice-task"))
            context.close()
        browser.close()
    summary = {mode: {"median_s": statistics.median(v), "max_s": max(v), "steps": len(v)} for mode, v in steps.items()}
    return {
        "benchmark": "console view",
        "renderer": renderer,
        "steps": "consent -> demographics, demographics -> competency training",
        "view_hidden": summary["hidden"],
        "view_shown": summary["shown"],
        "shown_over_hidden_median": summary["shown"]["median_s"] / summary["hidden"]["median_s"],
        "goal_s": 1.0,
        "default_within_goal": summary["hidden"]["max_s"] <= 1.0,
        "machine": {"cpus": os.cpu_count()},
    }
