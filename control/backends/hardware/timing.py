"""The hardware loop's timing: its 2 ms deadlines, how well this machine keeps them now, and
Baxter's joint command timeout sized from that.

Before every hardware trial the backend paces ``probe_s`` of empty 2 ms ticks on the thread that
will run the loop (:func:`probe_loop`): a machine that misses more deadlines a second than the
loop's budget (a tick more than 0.5 ms late is a miss; more than 25 in a second stops a trial)
in each of ``probe_tries`` probes (a busy moment passes) does not start the trial. The ticks do no
work: what they measure is how late this machine wakes the loop now (other load, scheduling), the
part of a tick's lateness a trial cannot control.

From the same ticks, Baxter's ``joint_command_timeout`` is sized in missed cycles
(:func:`command_timeout`): ``timeout_missed_cycles`` ticks at the period the loop keeps (2 ms
plus its 99th-percentile lateness), never below ``[hardware.ros] joint_command_timeout_s`` (the
floor, 50 ms), and a machine that would need more than ``timeout_max_s`` does not start the
trial: a longer timeout leaves an arm on its last torque longer when commands stop.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from control.errors import ConfigError
from control.runtime import messages as m

# The control loop's period, the lateness that counts as a missed deadline, and the budget of
# misses in a second beyond which a trial is stopped (as the worker's, control/runtime/worker.py).
LOOP_DT_S = 0.002
MISS_TOLERANCE_S = float(m.Configure.model_fields["miss_tolerance_s"].default)
MISS_BUDGET_PER_S = int(m.Configure.model_fields["miss_budget_per_s"].default)


@dataclass(frozen=True)
class TimingConfig:
    """``[hardware.timing]``."""

    probe_s: float = 0.5
    probe_tries: int = 3
    timeout_missed_cycles: int = 10
    timeout_max_s: float = 0.1

    def __post_init__(self) -> None:
        if not 0.0 <= self.probe_s <= 10.0:
            raise ConfigError(f"hardware.timing.probe_s must be within 0-10 s (0: no probe), got {self.probe_s}")
        if not 1 <= self.probe_tries <= 10:
            raise ConfigError(f"hardware.timing.probe_tries must be within 1-10, got {self.probe_tries}")
        if not 2 <= self.timeout_missed_cycles <= 100:
            raise ConfigError(
                f"hardware.timing.timeout_missed_cycles must be within 2-100, got {self.timeout_missed_cycles}"
            )
        if not 0.02 <= self.timeout_max_s <= 0.2:
            raise ConfigError(
                "hardware.timing.timeout_max_s must be within 0.02-0.2 s (Baxter's own default is 0.2), got "
                f"{self.timeout_max_s}"
            )


class Pacer:
    """2 ms deadlines: :meth:`tick` sleeps to the next and returns how late it woke (s). A tick
    more than ``MISS_TOLERANCE_S`` late re-anchors the schedule, as the worker's loop does."""

    def __init__(
        self,
        dt: float = LOOP_DT_S,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.dt = dt
        self.clock = clock
        self.sleep = sleep
        self.deadline = clock()

    def tick(self) -> float:
        self.deadline += self.dt
        delay = self.deadline - self.clock()
        if delay > 0:
            self.sleep(delay)
        late = max(0.0, self.clock() - self.deadline)
        if late > MISS_TOLERANCE_S:
            self.deadline = self.clock()
        return late


def probe_loop(seconds: float, pacer: Pacer | None = None) -> list[float]:
    """Each empty tick's lateness over ``seconds`` of 2 ms deadlines."""
    pacer = pacer or Pacer()
    ticks = round(seconds / pacer.dt)
    return [pacer.tick() for _ in range(ticks)]


def loop_timing(lateness: list[float], seconds: float) -> dict[str, Any]:
    """What rate a 2 ms loop kept, from each tick's lateness past its deadline (s)."""
    if not lateness or seconds <= 0:
        return {"ticks": 0}
    late = np.array(lateness)
    misses = int(np.sum(late > MISS_TOLERANCE_S))
    per_s = misses / seconds
    return {
        "ticks": int(late.size),
        "rate_hz": round(late.size / seconds, 1),
        "late_p99_ms": round(float(np.percentile(late, 99)) * 1000.0, 3),
        "late_max_ms": round(float(late.max()) * 1000.0, 3),
        "misses": misses,
        "misses_per_s": round(per_s, 1),
        "within_budget": per_s <= MISS_BUDGET_PER_S,
        "note": f"a trial is stopped at more than {MISS_BUDGET_PER_S} misses (a tick over {1000 * MISS_TOLERANCE_S:g} "
        "ms late) in a second",
    }


def command_timeout(timing: dict[str, Any], floor_s: float, config: TimingConfig) -> tuple[float, str | None]:
    """Baxter's joint command timeout for a loop that kept ``timing`` (:func:`loop_timing`):
    ``timeout_missed_cycles`` periods of 2 ms plus its p99 lateness, at least ``floor_s``; and
    why no trial may start (misses over the budget, or a timeout that would pass
    ``timeout_max_s``), else None."""
    if not timing.get("ticks"):
        return floor_s, None
    cycle_s = LOOP_DT_S + float(timing["late_p99_ms"]) / 1000.0
    needed = config.timeout_missed_cycles * cycle_s
    if not timing["within_budget"]:
        return floor_s, (
            f"the 2 ms loop missed {timing['misses']} deadlines in the last {timing['ticks'] * LOOP_DT_S:.1f} s before "
            f"the trial ({timing['misses_per_s']:g} deadline misses a second, "
            f"budget {MISS_BUDGET_PER_S}): this machine cannot keep the loop now; no trial"
        )
    if needed > config.timeout_max_s:
        return floor_s, (
            f"the 2 ms loop ran {1000 * cycle_s:.1f} ms cycles before the trial (p99): {config.timeout_missed_cycles} "
            f"missed cycles would need a {1000 * needed:.0f} ms joint command timeout, "
            f"over the {1000 * config.timeout_max_s:.0f} ms limit; no trial"
        )
    return max(floor_s, needed), None
