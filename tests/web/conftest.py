"""Browser tests: a real `comanip serve` (with its supervised sim control process) driven by
Debian's headless Chromium through playwright. Screenshots of every page go to
``build/test-artifacts/screenshots`` (``COMANIP_TEST_ARTIFACTS`` to move them)."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import pytest

from experiments.bench.console import CHROMIUM, CHROMIUM_ARGS
from experiments.localserver import ROOT
from experiments.localserver import LocalServer as ConsoleServer

ADMIN_PASSWORD = "console-test-password"
ARTIFACTS = Path(os.environ.get("COMANIP_TEST_ARTIFACTS", ROOT / "build" / "test-artifacts"))
# A short version of the paper's HRI study: the same protocol (consent, demographics, competency
# training on both controllers, two blocks, a survey after each), two trials a block. B is the
# admittance baseline so that every simulated trial completes and the test is about the console.
UI_STUDY = """
kind = "hri"
name = "Console test study"
seed = 11
competency_training = true
analysed_last_trials_per_task_type = 1

[controllers]
A = "evic"
B = "admittance"

[[task_types]]
name = "translation"
first_direction = "left"
trials_per_direction = 1

[survey]
instrument = "comanip-partner-12"
after_each_controller = true

[instructions.A]
translate = "Push the table sideways and lift the handle on that side."
rotate = "Lift the handle away from where you walk."
"""


# A study whose block trials cannot complete (1.5 s to do a translation): the operator must be
# able to get through it (an attempt limit of 2, and excluding a trial with a reason).
FAILING_STUDY = """
kind = "hri"
name = "Failing controller study"
seed = 12
competency_training = true
analysed_last_trials_per_task_type = 1
max_attempts_per_trial = 2

[controllers]
A = "admittance"
B = "evic"

[[task_types]]
name = "translation"
first_direction = "left"
trials_per_direction = 1
timeout_s = 1.5

[survey]
instrument = "comanip-partner-12"
after_each_controller = true
"""


def _server(tmp_path_factory: pytest.TempPathFactory, name: str, **kw: Any) -> Iterator[ConsoleServer]:
    server = ConsoleServer(
        tmp_path_factory.mktemp(name),
        password=ADMIN_PASSWORD,
        studies={"uitest": UI_STUDY, "uifail": FAILING_STUDY},
        **kw,
    )
    server.start()
    yield server
    server.stop()


@pytest.fixture(scope="module")
def fast_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ConsoleServer]:
    """Trials run as fast as the simulation goes; the live 3D view is on."""
    yield from _server(tmp_path_factory, "console-fast", realtime=False, viser=True)


@pytest.fixture(scope="module")
def realtime_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ConsoleServer]:
    """Trials run in real time (time to press E-STOP); no 3D view (ten browsers share 2 cores)."""
    yield from _server(tmp_path_factory, "console-realtime", realtime=True, viser=False)


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    if not Path(CHROMIUM).exists() or shutil.which("chromium") is None:
        if os.environ.get("CI"):
            pytest.fail(f"{CHROMIUM} is missing: `make test` installs Debian's chromium")
        pytest.skip(f"{CHROMIUM} is missing (`make test` installs Debian's chromium)")
    from playwright.sync_api import expect, sync_playwright

    # What a page shows after an action, waited for up to 20 s (Playwright's default is 5 s): on
    # a 2-core box the browser renders the live 3D view in software, on the cores the server
    # and the control process also need, and one busy moment is not a failure of the page.
    expect.set_options(timeout=20_000)
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=[*CHROMIUM_ARGS, *OFFLINE_ARGS])
        yield b
        b.close()


@pytest.fixture(autouse=True)
def _close_pages(request: pytest.FixtureRequest) -> Iterator[None]:
    """Each test's pages close when it ends: left open, a test's consoles (their live streams,
    the 3D view rendering in software) would take the cores the next tests need, and hold the
    servers' connections open at shutdown."""
    yield
    if "browser" in request.fixturenames:
        for context in list(request.getfixturevalue("browser").contexts):
            context.close()


# Chromium resolves no host name but localhost: a page that tried to load anything from outside
# this machine fails to, and the attempt is recorded (no request is intercepted: routing every
# request through the test process stalled the live event stream).
OFFLINE_ARGS = ["--host-resolver-rules=MAP * ~NOTFOUND , EXCLUDE localhost , EXCLUDE 127.0.0.1"]


class Offline:
    """Records every request a page makes that leaves this machine (there must be none)."""

    def __init__(self) -> None:
        self.outside: list[str] = []

    def attach(self, context: Any) -> Any:
        def outside(url: str) -> bool:
            return not url.startswith(("data:", "blob:", "about:")) and (urlparse(url).hostname or "") not in (
                "127.0.0.1",
                "localhost",
                "::1",
            )

        context.on("request", lambda request: self.outside.append(request.url) if outside(request.url) else None)
        return context


def screenshot(page: Any, name: str) -> Path:
    path = ARTIFACTS / "screenshots" / f"{name}.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(path), full_page=True)
    return path
