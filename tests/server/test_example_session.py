"""The README's example script runs one participant's whole session through the client."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from experiments.examples.one_session import run_session
from tests.server.conftest import Lab
from tests.server.test_api import CAPPED


def test_the_example_runs_a_whole_session_and_a_failing_trial_does_not_stop_it(tmp_path: Path, db_url: str) -> None:
    lab = Lab(tmp_path, db_url, studies={"capped": CAPPED})
    stop = threading.Event()
    ended: list[str] = []

    def control_process() -> None:
        """Ends each trial as it starts: the second scheduled trial always times out."""
        while not stop.is_set():
            control = lab.control
            if control is not None and control.running is not None:
                key = control.running
                failing = "-t01-" in key
                control.finish(
                    "timeout" if failing else "completed", "no 'done' within 40 s" if failing else "leader said done"
                )
                ended.append(key)
            time.sleep(0.005)

    worker = threading.Thread(target=control_process, daemon=True)
    worker.start()
    lines: list[str] = []
    try:
        s = run_session(lab.api, "capped", say=lines.append)
    finally:
        stop.set()
        worker.join(timeout=5)
        lab.close()
    assert s["state"] == "complete"
    statuses = {t["index"]: t["status"] for t in s["trials"]}
    assert statuses[1] == "excluded"  # after the study's 2 attempts
    assert sum(1 for v in statuses.values() if v == "completed") == len(statuses) - 1
    assert sum(1 for k in ended if "-t01-" in k) == 2
    assert sum(1 for k in ended if "practice" in k) == 2
    assert any("survey 2 about partner" in line for line in lines)
