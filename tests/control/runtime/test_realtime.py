"""Real-time scheduling: asked for in a process of its own (never in the test process), and what
it got reported whatever the privileges."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from control.errors import ConfigError
from control.runtime.realtime import RealtimeConfig

ASK = """
import json, os
from control.runtime.realtime import RealtimeConfig, request, release
got = request(RealtimeConfig(**json.loads({config!r})))
got["policy_now"] = os.sched_getscheduler(0)
release()
got["policy_after_release"] = os.sched_getscheduler(0)
print(json.dumps(got))
"""


def _ask(config: dict[str, object]) -> dict[str, object]:
    done = subprocess.run(
        [sys.executable, "-c", ASK.format(config=json.dumps(config))],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    out: dict[str, object] = json.loads(done.stdout)
    return out


def test_the_control_process_says_what_scheduling_it_got() -> None:
    import os

    got = _ask({"scheduler": "fifo", "priority": 30, "lock_memory": True})
    if got["scheduler"] == "SCHED_FIFO 30":
        assert got["policy_now"] == os.SCHED_FIFO
    else:  # no privilege: the reason is given, and the highest priority it may is taken
        assert "fifo_refused" in got
        assert got["scheduler"] == "normal" or str(got["scheduler"]).startswith("nice ")
    assert got["memory_locked"] is True or "lock_refused" in got
    assert got["policy_after_release"] == os.SCHED_OTHER


def test_none_asks_for_nothing() -> None:
    import os

    got = _ask({"scheduler": "none", "lock_memory": False})
    assert got["scheduler"] == "normal"
    assert "fifo_refused" not in got
    assert got["memory_locked"] is False
    assert got["policy_now"] == os.SCHED_OTHER


@pytest.mark.parametrize(
    ("values", "match"),
    [({"scheduler": "rr"}, "unknown 'rr'"), ({"priority": 99}, "1-98"), ({"cpu": -2}, "core number")],
)
def test_the_realtime_configuration_is_checked(values: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        RealtimeConfig(**values)  # type: ignore[arg-type]
