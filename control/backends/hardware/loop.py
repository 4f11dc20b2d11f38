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

from control.backends.hardware.backend import HardwareBackend, HardwareConfig
from control.backends.hardware.mocap import board_pose_problem
from control.backends.hardware.netft import DeviceError
from control.backends.hardware.timing import Pacer, loop_timing
from control.pipeline import FollowerPipeline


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
        pacer = Pacer()
        while time.monotonic() < end:
            obs = backend.read()
            if obs.joints is not None and obs.joints.t != last_joint_t:
                joint_updates += 1
                last_joint_t = obs.joints.t
            lateness.append(pacer.tick())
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
