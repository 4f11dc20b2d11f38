"""The hardware loop's timing before a trial: the 2 ms pacer, the miss budget, and Baxter's
joint command timeout sized in missed cycles (control/backends/hardware/timing.py)."""

from __future__ import annotations

import pytest

from control.backends.hardware.timing import (
    MISS_BUDGET_PER_S,
    Pacer,
    TimingConfig,
    command_timeout,
    loop_timing,
    probe_loop,
)
from control.errors import ConfigError


class FakeClock:
    """A clock that sleeps exactly, and wakes ``oversleep`` late on the ticks listed."""

    def __init__(self, oversleep: dict[int, float]) -> None:
        self.t = 100.0
        self.sleeps = 0
        self.oversleep = oversleep

    def __call__(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += seconds + self.oversleep.get(self.sleeps, 0.0)
        self.sleeps += 1


def test_the_pacer_reports_each_ticks_lateness_and_re_anchors_after_a_miss() -> None:
    clock = FakeClock({3: 0.0003, 5: 0.004})
    lateness = probe_loop(0.02, Pacer(clock=clock, sleep=clock.sleep))
    assert len(lateness) == 10
    assert lateness[3] == pytest.approx(0.0003)  # late, within the 0.5 ms tolerance: no re-anchor
    assert lateness[4] == pytest.approx(0.0)  # ... so the next tick is on time again
    assert lateness[5] == pytest.approx(0.004)  # a miss: the schedule starts afresh from now
    assert lateness[6:] == pytest.approx([0.0] * 4)
    assert clock.t == pytest.approx(100.0 + 0.02 + 0.0003 + 0.004 - 0.0003)


def quiet(late_s: float, misses: int = 0, ticks: int = 250) -> dict[str, object]:
    """0.5 s of ticks ``late_s`` late, ``misses`` of them 3 ms late."""
    return loop_timing([late_s] * (ticks - misses) + [0.003] * misses, ticks * 0.002)


def test_baxters_timeout_is_sized_in_missed_cycles_with_a_floor_and_a_ceiling() -> None:
    config = TimingConfig()
    assert command_timeout({"ticks": 0}, 0.05, config) == (0.05, None)  # no probe: the floor
    assert command_timeout(quiet(0.0001), 0.05, config) == (0.05, None)  # 10 x 2.1 ms: under the floor
    timeout, refused = command_timeout(quiet(0.0004), 0.02, config)  # a low floor: 10 x 2.4 ms
    assert refused is None
    assert timeout == pytest.approx(0.024)
    timeout, refused = command_timeout(quiet(0.0004), 0.05, TimingConfig(timeout_missed_cycles=25))
    assert timeout == pytest.approx(0.06)  # 25 cycles of 2.4 ms
    assert refused is None
    # Late, within the miss budget (12 of 250 ticks is 24 a second), but a p99 of 3 ms: 10 x 5 ms.
    timeout, refused = command_timeout(quiet(0.0004, misses=12), 0.02, TimingConfig(timeout_max_s=0.04))
    assert refused is not None
    assert "would need a 50 ms joint command timeout, over the 40 ms limit" in refused


def test_a_machine_over_the_miss_budget_is_refused_a_trial() -> None:
    timing = quiet(0.0001, misses=MISS_BUDGET_PER_S // 2 + 2)  # 14 misses in 0.5 s: 28 a second
    assert timing["within_budget"] is False
    _timeout, refused = command_timeout(timing, 0.05, TimingConfig())
    assert refused is not None
    assert "missed 14 deadlines in the last 0.5 s before the trial (28 deadline misses a second, budget 25)" in refused


@pytest.mark.parametrize(
    ("fields", "match"),
    [
        ({"probe_s": -1.0}, "probe_s must be within 0-10 s"),
        ({"timeout_missed_cycles": 1}, "timeout_missed_cycles must be within 2-100"),
        ({"timeout_max_s": 0.5}, r"timeout_max_s must be within 0.02-0.2 s"),
    ],
)
def test_timing_settings_are_checked(fields: dict[str, float], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        TimingConfig(**fields)  # type: ignore[arg-type]
