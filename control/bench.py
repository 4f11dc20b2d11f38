"""Benchmarks of the control side, each printing JSON with ``--json``.

comanip bench sim --seconds 20 --json
"""

from __future__ import annotations

import os
import platform
from time import perf_counter, process_time
from typing import Any

import numpy as np

from control.backends.sim.backend import SimBackend
from control.backends.sim.lab import StepTimes
from control.config import LabConfig
from control.controllers import make_controller
from control.humans.leader import HumanLeader
from control.humans.params import ParticipantParams
from control.tasks import make_task
from control.validate import positive


def machine() -> dict[str, Any]:
    return {"python": platform.python_version(), "cpu": platform.processor() or platform.machine(), "cores": os.cpu_count()}


def bench_sim(seconds: float = 20.0, *, seed: int = 0, controller: str = "admittance", config: LabConfig | None = None) -> dict[str, Any]:
    """Run the full closed loop (Baxter, base, board, human leader, 500 Hz) for ``seconds``.

    The leader performs lateral translations; a stand-in follower controller drives the base.
    Returns the real-time factor (simulated seconds per wall second, one process on one core)
    and the mean cost per tick of each part.
    """
    positive("seconds", seconds)
    cfg = config or LabConfig()
    dt = cfg.physics.dt_s
    rng = np.random.default_rng(seed)
    task = make_task("translation", "left", timeout_s=seconds + 1.0)
    ctrl = make_controller(controller)
    t_setup = perf_counter()
    backend = SimBackend(cfg, seed=seed, start_pose=task.start)
    backend.connect()
    lab = backend.lab
    leader = HumanLeader(task, ParticipantParams.sample(rng), cfg.board, lab.height, rng, dt)
    setup_s = perf_counter() - t_setup
    times = StepTimes()
    lab.times = times
    steps = round(seconds / dt)
    human_s = 0.0
    controller_s = 0.0
    wall0, cpu0 = perf_counter(), process_time()
    try:
        for _ in range(steps):
            a = perf_counter()
            command = ctrl.step(backend.read(), dt)
            b = perf_counter()
            hands = leader.step(lab.t, lab.board_state, lab.history)
            c = perf_counter()
            lab.step([hands], command.twist)
            controller_s += b - a
            human_s += c - b
    finally:
        wall = perf_counter() - wall0
        cpu = process_time() - cpu0
        backend.disconnect()
    per = 1e6 / steps
    split = {
        "physics": times.physics * per,
        "human_model": human_s * per,
        "sensors": times.sensors * per,
        "robot_arms_and_base": times.robot * per,
        "controller": controller_s * per,
    }
    split["other"] = max(0.0, wall * per - sum(split.values()))
    return {
        "benchmark": "sim",
        "sim_seconds": steps * dt,
        "wall_seconds": wall,
        "cpu_seconds": cpu,
        "real_time_factor": steps * dt / wall,
        "tick_hz": cfg.physics.rate_hz,
        "tick_cost_us": wall * per,
        "tick_cost_split_us": {k: round(v, 2) for k, v in split.items()},
        "setup_seconds": setup_s,
        "solver_iterations": cfg.physics.solver_iterations,
        "controller": controller,
        "leader_done": leader.done,
        "machine": machine(),
    }
