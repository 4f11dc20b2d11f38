"""``comanip hardware check --frames``: each F/T sensor's axes and signs, checked by pushing.

A sensor frame given wrongly in hardware.toml (``rotation_b``, ``sign``) makes the controllers
follow the opposite cue, and the per-trial bias hides it. So the operator pushes the board in
two named directions (at the handles towards the robot, then at its middle to the operator's
left), about 20 N each, and holds each push until told; the check reads both sensors in the board's
frame through the configuration, as the controllers do, and each must see the push along the
named axis with the expected sign and a fair share of the push (``SHARE``). Two horizontal axes
suffice: ``rotation_b`` must be a proper rotation (checked when the TOML is loaded), so with x
and y right, z is right too.

The convention (what a correctly configured backend reports): the grips' wrench on the board,
in the board frame, so a push towards the robot reads -x on both sensors.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from control.backends.hardware.backend import HardwareBackend, HardwareConfig
from control.backends.hardware.netft import DeviceError

# (name, direction in the board frame, what the operator is told)
# (name, direction in the board frame, where, what the operator is told). The sideways push is
# at the board's middle: at the leader's end it would load the grips with a couple whose share
# of each grip's sideways force depends on how square the board sits in them.
PUSHES: tuple[tuple[str, tuple[float, float, float], str, str], ...] = (
    (
        "+x",
        (1.0, 0.0, 0.0),
        "handles",
        "Push the board at your handles away from you, towards the robot, about 20 N, and hold it",
    ),
    (
        "+y",
        (0.0, 1.0, 0.0),
        "middle",
        "Push the middle of the board sideways to your left (the robot's right), about 20 N, and hold it",
    ),
)
# A correctly configured backend reports the grips' wrench on the board (what the controllers
# read as the partner's): - along the leader's push (measured on the SITL lab: a 20 N push
# towards the robot read -10.0 N x on each sensor).
REPORTED_SIGN = -1.0
MIN_PUSH_N = 8.0
HOLD_S = 0.3
# Each sensor must read at least this share of its part of the push along the named axis, and
# at least MIN_SHARE_N.
SHARE = 0.3
MIN_SHARE_N = 1.5


def check_frames(
    config: HardwareConfig,
    *,
    tell: Callable[[str], None],
    push: Callable[[tuple[float, float, float], str], None] | None = None,
    wait_s: float = 15.0,
    poll_s: float = 0.01,
) -> dict[str, Any]:
    """Bias at rest, then one push per :data:`PUSHES`; ``push`` (the SITL lab's) does the pushing
    instead of a person. ``ok`` only when every sensor agrees with every push."""
    backend = HardwareBackend(config, dry_run=True)
    backend.connect()
    names = list(backend.sensors)
    out: dict[str, Any] = {"ok": False, "pushes": [], "sensors": names}
    try:
        deadline = time.monotonic() + 3.0
        while any(s.latest() is None for s in backend.sensors.values()):
            if time.monotonic() > deadline:
                raise DeviceError("no samples from every F/T sensor within 3 s")
            time.sleep(poll_s)
        tell("Let go of the board (it rests in the grips) while the sensors are zeroed.")
        time.sleep(0.5)
        for sensor in backend.sensors.values():
            sensor.bias()
        for name, direction, where, words in PUSHES:
            tell(f"{words} until told to let go.")
            if push is not None:
                push(direction, where)
            means = _held_push(backend, names, wait_s, poll_s)
            tell("Let go.")
            if means is None:
                out["pushes"].append({"push": name, "seen": False})
                out["error"] = f"no push of {MIN_PUSH_N:g} N held {HOLD_S} s was seen within {wait_s:g} s ({name})"
                return out
            expected = np.array(direction) * REPORTED_SIGN
            total = float(sum(means.values()) @ expected)
            per_sensor = {}
            for label, force in means.items():
                # Along the named axis, with the expected sign, and a fair share of the push (a
                # sideways push at the leader's end also loads the grips with a couple along x).
                along = float(force @ expected)
                agrees = along >= max(MIN_SHARE_N, SHARE * abs(total) / len(means))
                per_sensor[label] = {
                    "force_n": [round(float(v), 2) for v in force],
                    "along_n": round(along, 2),
                    "agrees": agrees,
                }
            out["pushes"].append({"push": name, "seen": True, "along_n": round(total, 2), "sensors": per_sensor})
            # Let the push end before the next one.
            time.sleep(1.0 if push is None else 0.0)
            _until_released(backend, names, wait_s, poll_s)
        wrong = [
            f"{s} read {v['along_n']} N along the {p['push']} push (board frame: {v['force_n']})"
            for p in out["pushes"]
            for s, v in p["sensors"].items()
            if not v["agrees"]
        ]
        out["ok"] = not wrong
        if wrong:
            out["error"] = "; ".join(wrong) + ": check rotation_b and sign of those sensors in hardware.toml"
        return out
    finally:
        with contextlib.suppress(Exception):
            backend.disconnect()


def _forces(backend: HardwareBackend, names: list[str]) -> dict[str, np.ndarray] | None:
    obs = backend.read()
    if any(obs.ft.get(n) is None for n in names):
        return None
    return {n: np.asarray(obs.ft[n].force_n, dtype=float) for n in names}


def _held_push(
    backend: HardwareBackend, names: list[str], wait_s: float, poll_s: float
) -> dict[str, np.ndarray] | None:
    """Each sensor's mean force over the first HOLD_S in which their sum exceeded MIN_PUSH_N."""
    deadline = time.monotonic() + wait_s
    window: list[dict[str, np.ndarray]] = []
    since = math.inf
    while time.monotonic() < deadline:
        forces = _forces(backend, names)
        if forces is not None and float(np.linalg.norm(sum(forces.values()))) > MIN_PUSH_N:
            now = time.monotonic()
            since = min(since, now)
            window.append(forces)
            if now - since >= HOLD_S:
                return {n: np.mean([w[n] for w in window], axis=0) for n in names}
        else:
            window, since = [], math.inf
        time.sleep(poll_s)
    return None


def _until_released(backend: HardwareBackend, names: list[str], wait_s: float, poll_s: float) -> None:
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        forces = _forces(backend, names)
        if forces is not None and float(np.linalg.norm(sum(forces.values()))) < MIN_PUSH_N / 2:
            return
        time.sleep(poll_s)
