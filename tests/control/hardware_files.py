"""Hardware files for the tests that run the hardware path end to end: a lab's ``[hardware]``
table written as TOML, and the same table with its timing-dependent limits at their widest.

Those tests are about the control process and the devices' protocols running a trial, not about
this machine's speed (the limits themselves are tested with injected clocks, and how a busy
machine treats the loop is measured by ``comanip bench runtime --load N`` and ``comanip bench
hardware``): with their limits at the widest the configuration allows, a pause of a busy 2-core
machine is not taken for a fault of the robot, and their outcome does not depend on the machine.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

# The deadline budget (misses in one second before a safe stop) of the unhurried trials: the
# whole second's ticks, i.e. never (the budget's rule is tested with an injected clock in
# tests/control/runtime/test_worker.py).
UNHURRIED_MISS_BUDGET_PER_S = 500


def unhurried(table: dict[str, Any], *, monitor: bool = True) -> dict[str, Any]:
    """``table`` (a ``[hardware]`` table) with its timing-dependent limits at the widest allowed:
    the stale-data limits, Baxter's command timeout (its default, 0.2 s, with the wire's gap
    check under it), the age of ``/robot/state``, how long a message may wait to be sent and,
    unless ``monitor`` is false (a test of the monitor's own timing), the safety monitor's
    silence."""
    out = {
        **table,
        "stale_joints_s": 0.5,
        "stale_ft_s": 0.5,
        "stale_pose_s": 0.5,
        "ros": {
            **table.get("ros", {}),
            "joint_command_timeout_s": 0.2,
            "robot_state_max_age_s": 0.5,
            "send_wait_max_s": 0.5,
        },
        "timing": {**table.get("timing", {}), "timeout_max_s": 0.2},
    }
    if monitor:
        out["safety_monitor"] = {**table.get("safety_monitor", {}), "silence_s": 0.5}
    return out


def write_hardware_toml(path: Path, table: dict[str, Any], *, dry_run: bool | None = None) -> Path:
    """``table`` as a hardware file: ``[hardware]``'s values, then each of its tables (nested
    ones, the F/T boxes', as ``[hardware.netft.left]``)."""
    values = {**table, **({} if dry_run is None else {"dry_run": dry_run})}
    lines: list[str] = []

    def section(name: str, body: dict[str, Any]) -> None:
        lines.append(f"[{name}]")
        lines.extend(f"{k} = {json.dumps(v)}" for k, v in body.items() if not isinstance(v, dict))
        for k, v in body.items():
            if isinstance(v, dict):
                section(f"{name}.{k}", v)

    section("hardware", values)
    path.write_text("\n".join(lines) + "\n")
    return path


def unhurried_copy(config: str | Path, *, monitor: bool = True) -> str:
    """A copy of the hardware file ``config``, beside it, with :func:`unhurried` limits."""
    source = Path(config)
    table = tomllib.loads(source.read_text())["hardware"]
    name = "hardware-unhurried.toml" if monitor else "hardware-unhurried-monitor-as-is.toml"
    return str(write_hardware_toml(source.with_name(name), unhurried(table, monitor=monitor)))
