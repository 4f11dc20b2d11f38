"""What the whole suite shares: which tests keep real time.

``make test`` runs the suite in two passes: the tests that do not depend on wall-clock timing
on two processes at once (pytest-xdist, ``-n 2``), then, alone, the ones that do (marked
``realtime`` here: a 500 Hz loop, real-time servers, browsers), so that nothing else competes
with them for this machine's two cores.
"""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
REALTIME = (
    "tests/control/test_sitl.py",
    "tests/control/test_hardware.py",
    "tests/control/runtime/test_worker.py",
    "tests/control/runtime/test_worker_protocol.py",
    "tests/control/runtime/test_stopline.py",
    "tests/server/test_trial_ends.py",
    "tests/server/test_control_integration.py",
    "tests/web/",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        where = Path(str(item.fspath)).resolve().relative_to(ROOT).as_posix()
        if any(where == p or (p.endswith("/") and where.startswith(p)) for p in REALTIME):
            item.add_marker(pytest.mark.realtime)
