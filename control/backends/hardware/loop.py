"""The control loop on the hardware backend, and the preflight check.

:func:`run_loop` runs the trial loop (:mod:`control.runtime.loop`: read, decide, send) at
``rate_hz`` in real time, with no trial. A device that fails hard (a :class:`DeviceError`, e.g.
rosbridge lost) trips the safety layer and the loop holds the robot (arms in position hold, zero
twist) if it still can, then ends. Stale F/T or motion-capture data is the safety layer's own
rule (the drivers stamp samples on arrival).
"""

from __future__ import annotations

import contextlib
import gc
import math
import time
from typing import Any

from control.backends.hardware.backend import HardwareBackend, HardwareConfig
from control.backends.hardware.mocap import board_pose_problem
from control.backends.hardware.netft import DeviceError
from control.backends.hardware.timing import Pacer, loop_timing
from control.pipeline import FollowerPipeline
from control.runtime.loop import DeadlinePacer, TrialLoop


def run_loop(
    backend: HardwareBackend,
    pipeline: FollowerPipeline,
    seconds: float,
    rate_hz: float = 500.0,
    *,
    stop_on_safety: bool = True,
) -> dict[str, Any]:
    """``comanip hardware loop``: the trial loop (:mod:`control.runtime.loop`) with no trial,
    paced at ``rate_hz`` for ``seconds``; a safety stop ends it five ticks on (the safety layer
    ramps the twist down; ``stop_on_safety=False``: it goes on, holding)."""
    dt = 1.0 / rate_hz
    pipeline.reset()
    backend.robot.client.reset_send_gaps()
    backend.start_trial_clock()
    loop = TrialLoop(
        backend=backend, pipeline=pipeline, t_end=seconds, stop_grace_s=5 * dt if stop_on_safety else math.inf
    )
    pacer = DeadlinePacer(dt)
    # No collection while the loop runs: a full collection of a large heap (a process that has
    # loaded torch and the lab) pauses every thread, the devices' receivers included, for long
    # enough that their data looks stale. The loop's own garbage is freed by reference counting.
    collecting = gc.isenabled()
    gc.disable()
    start = time.perf_counter()
    try:
        loop.run(pacer)
    finally:
        if collecting:
            gc.enable()
    elapsed = time.perf_counter() - start
    return {
        "ticks": loop.ticks,
        "elapsed_s": elapsed,
        "rate_hz": loop.ticks / elapsed if elapsed > 0 else 0.0,
        "deadline_misses": pacer.misses,
        "longest_tick_gap_ms": round(1000 * pacer.longest_gap_s, 2),
        "fault": loop.fault,
        "safety_events": [e.to_json() for e in pipeline.safety.events],
        "devices": backend.status(),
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
        devices[f"netft.{name}"] = {
            "ok": stats["rate_hz"] >= 95.0 and stats["status_errors"] == 0,
            "age_s": None if sample is None else now - sample.t,
            **stats,
        }
    mocap = status["mocap"]
    pose_problem = board_pose_problem(obs.pose if obs else None)
    age = None if obs is None or obs.pose is None else now - obs.pose.t
    devices["mocap"] = {
        "ok": mocap["rate_hz"] >= 190.0 and pose_problem is None,
        "age_s": age,
        "board_pose": pose_problem or "plausible",
        **mocap,
    }
    devices["ros"] = {
        "ok": status["ros"]["joint_states"] >= 14 and "error" not in out,
        "joint_state_rate_hz": joint_updates / seconds,
        **status["ros"],
    }
    out["devices"] = devices
    out["loop"] = loop_timing(lateness, seconds)
    out["ok"] = all(d["ok"] for d in devices.values()) and "error" not in out
    return out
