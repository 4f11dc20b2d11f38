"""The control loop on the hardware backend, and the preflight check.

:func:`run_loop` ticks a follower pipeline (controller, then safety layer) at ``rate_hz`` in real
time: read, decide, send. A device that fails hard (:class:`DeviceError`, e.g. rosbridge lost)
trips the safety layer and the loop holds the robot (arms in position hold, zero twist) if it
still can, then ends. Stale F/T or
motion-capture data is the safety layer's own rule (the drivers stamp samples on arrival).
"""

from __future__ import annotations

import contextlib
import gc
import time
from typing import Any

import numpy as np

from control.backends.hardware.backend import HardwareBackend, HardwareConfig
from control.backends.hardware.mocap import board_pose_problem
from control.backends.hardware.netft import DeviceError
from control.pipeline import FollowerPipeline
from control.runtime import messages as m


def run_loop(backend: HardwareBackend, pipeline: FollowerPipeline, seconds: float, rate_hz: float = 500.0, *, stop_on_safety: bool = True) -> dict[str, Any]:
    dt = 1.0 / rate_hz
    pipeline.reset()
    backend.robot.client.reset_send_gaps()
    # No collection while the loop runs: a full collection of a large heap (a process that has
    # loaded torch and the lab) pauses every thread, the devices' receivers included, for long
    # enough that their data looks stale. The loop's own garbage is freed by reference counting.
    collecting = gc.isenabled()
    gc.disable()
    start = time.perf_counter()
    try:
        ticks, misses, longest_s, fault = _tick_loop(backend, pipeline, seconds, dt, stop_on_safety)
    finally:
        if collecting:
            gc.enable()
    elapsed = time.perf_counter() - start
    return {
        "ticks": ticks,
        "elapsed_s": elapsed,
        "rate_hz": ticks / elapsed if elapsed > 0 else 0.0,
        "deadline_misses": misses,
        "longest_tick_gap_ms": round(1000 * longest_s, 2),
        "fault": fault,
        "safety_events": [e.to_json() for e in pipeline.safety.events],
        "devices": backend.status(),
    }


def _tick_loop(backend: HardwareBackend, pipeline: FollowerPipeline, seconds: float, dt: float, stop_on_safety: bool) -> tuple[int, int, float, str | None]:
    """Tick until ``seconds`` have passed, the safety layer stops, or a device fails; returns the
    ticks, the deadline misses, the longest time between two ticks' starts, and the fault."""
    ticks = misses = 0
    longest = 0.0
    fault: str | None = None
    start = time.perf_counter()
    next_tick = last = start
    while (now := time.perf_counter()) - start < seconds:
        if ticks:
            longest = max(longest, now - last)
        last = now
        try:
            obs = backend.read()
            backend.send(pipeline.tick(obs, dt))
        except DeviceError as exc:
            fault = str(exc)
            pipeline.safety.trip(backend.clock(), "device", fault)
            with contextlib.suppress(DeviceError):
                backend.hold()  # arms in position hold, zero twist while the link is up
            break
        ticks += 1
        if stop_on_safety and pipeline.safety.stopped:
            with contextlib.suppress(DeviceError):
                for _ in range(5):  # the safety layer ramps the twist down; hold zero a moment
                    backend.send(pipeline.tick(backend.read(), dt))
            break
        next_tick += dt
        delay = next_tick - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        else:
            misses += 1
            next_tick = time.perf_counter()
    return ticks, misses, longest, fault


# The control loop's period, the lateness that counts as a missed deadline, and the budget of
# misses in a second beyond which a trial is stopped (as the worker's, control/runtime/worker.py).
LOOP_DT_S = 0.002
MISS_TOLERANCE_S = float(m.Configure.model_fields["miss_tolerance_s"].default)
MISS_BUDGET_PER_S = int(m.Configure.model_fields["miss_budget_per_s"].default)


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
        "note": f"a trial is stopped at more than {MISS_BUDGET_PER_S} misses (a tick over {1000 * MISS_TOLERANCE_S:g} ms late) in a second",
    }


def preflight(config: HardwareConfig, seconds: float = 2.0) -> dict[str, Any]:
    """``comanip hardware check``: connect in dry run, read every device for ``seconds``, report."""
    backend = HardwareBackend(config, dry_run=True)
    out: dict[str, Any] = {"ok": False, "seconds": seconds}
    try:
        backend.connect()
    except DeviceError as exc:
        out["error"] = str(exc)
        with contextlib.suppress(Exception):
            backend.disconnect()
        return out
    lateness: list[float] = []
    try:
        end = time.monotonic() + seconds
        joint_updates = 0
        last_joint_t = None
        # Read at the loop's own 2 ms deadlines, so the check also says what rate this machine
        # keeps now (each tick's lateness, as the worker's deadline budget counts it).
        deadline = time.perf_counter()
        while time.monotonic() < end:
            obs = backend.read()
            if obs.joints is not None and obs.joints.t != last_joint_t:
                joint_updates += 1
                last_joint_t = obs.joints.t
            deadline += LOOP_DT_S
            delay = deadline - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            late = time.perf_counter() - deadline
            lateness.append(late)
            if late > MISS_TOLERANCE_S:
                deadline = time.perf_counter()  # re-anchored, as the worker does
        obs = backend.read()
    except DeviceError as exc:
        out["error"] = str(exc)
        obs = None
    finally:
        status = backend.status()
        backend.disconnect()
    now = backend.clock()
    devices: dict[str, Any] = {}
    for name, stats in status["netft"].items():
        sample = obs.ft.get(name) if obs else None
        devices[f"netft.{name}"] = {"ok": stats["rate_hz"] >= 95.0 and stats["status_errors"] == 0, "age_s": None if sample is None else now - sample.t, **stats}
    mocap = status["mocap"]
    pose_problem = board_pose_problem(obs.pose if obs else None)
    age = None if obs is None or obs.pose is None else now - obs.pose.t
    devices["mocap"] = {"ok": mocap["rate_hz"] >= 190.0 and pose_problem is None, "age_s": age, "board_pose": pose_problem or "plausible", **mocap}
    devices["ros"] = {"ok": status["ros"]["joint_states"] >= 14 and "error" not in out, "joint_state_rate_hz": joint_updates / seconds, **status["ros"]}
    out["devices"] = devices
    out["loop"] = loop_timing(lateness, seconds)
    out["ok"] = all(d["ok"] for d in devices.values()) and "error" not in out
    return out
