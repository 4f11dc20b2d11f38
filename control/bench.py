"""Benchmarks of the control side, each printing JSON with ``--json``.

comanip bench sim --seconds 20 --json
"""

from __future__ import annotations

import contextlib
import math
import os
import platform
from pathlib import Path
from time import perf_counter, process_time
from typing import Any

import numpy as np

from control.backends.sim.backend import SimBackend
from control.backends.sim.lab import StepTimes
from control.config import LabConfig
from control.controllers import make_controller
from control.humans.leader import HumanLeader
from control.humans.params import ParticipantParams
from control.load import busy
from control.pipeline import FollowerPipeline
from control.runtime.loop import TrialLoop
from control.safety import SafetyLayer
from control.tasks import make_task
from control.validate import positive


def machine() -> dict[str, Any]:
    return {
        "python": platform.python_version(),
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
    }


def bench_sim(
    seconds: float = 20.0, *, seed: int = 0, controller: str = "admittance", config: LabConfig | None = None
) -> dict[str, Any]:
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
    t_setup = perf_counter()
    backend = SimBackend(cfg, seed=seed, start_pose=task.start)
    backend.connect()
    lab = backend.lab
    leader = HumanLeader(task, ParticipantParams.sample(rng), cfg.board, lab.height, rng, dt)
    backend.leader = leader
    backend.people_clock = perf_counter
    pipeline = FollowerPipeline(make_controller(controller), SafetyLayer())
    pipeline.reset()
    # The trial loop as every trial runs it (control/runtime/loop.py), timed by part, for a fixed
    # time: its end is not the leader's "done" (the leader is the backend's, not the loop's), nor
    # a safety stop.
    loop = TrialLoop(
        backend=backend, pipeline=pipeline, t_end=seconds - dt / 2, stop_grace_s=math.inf, cpu_clock=perf_counter
    )
    setup_s = perf_counter() - t_setup
    times = StepTimes()
    lab.times = times
    wall0, cpu0 = perf_counter(), process_time()
    try:
        loop.run()
    finally:
        wall = perf_counter() - wall0
        cpu = process_time() - cpu0
        backend.disconnect()
    steps = loop.ticks
    human_s = backend.people_s
    controller_s = loop.controller_s
    per = 1e6 / steps
    split = {
        "physics": times.physics * per,
        "human_model": human_s * per,
        "sensors": times.sensors * per,
        "robot_arms_and_base": times.robot * per,
        "controller": controller_s * per,  # the pipeline: the controller and the safety layer
    }
    split["other"] = max(0.0, wall * per - sum(split.values()))
    anchor = bare_pybullet_anchor(steps, cfg, seed=seed)
    return {
        "benchmark": "sim",
        "anchor": anchor,
        "tick_cost_vs_anchor": wall * per / anchor["tick_cost_us"],
        # The lab and its person without the stand-in follower (the admittance controller is not
        # part of the lab; bench controllers measures the paper's).
        "lab_tick_cost_vs_anchor": (wall - controller_s) * per / anchor["tick_cost_us"],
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


def bare_pybullet_anchor(steps: int, config: LabConfig | None = None, *, seed: int = 0) -> dict[str, Any]:
    """The lab-matched bare-pybullet anchor of ``bench sim``: the same world (the project's own
    rewritten Baxter URDF on its base, the board, the grips' handles; built by
    :class:`SimLab`), and each tick the same pybullet calls the lab makes for a robot trial (the
    leader's two hand forces; the joint states, gravity torques by inverse dynamics and the arms'
    torque command; both wrists' link states and rotation matrices, and the four grip forces and
    torques; the step; the board's pose, velocity and rotation matrix), with no project Python
    between them: constant forces that hold the board up (its weight shared by the four handles),
    the gravity torques as the arms' command. What the lab costs beyond this is its own Python."""
    cfg = config or LabConfig()
    backend = SimBackend(cfg, seed=seed, start_pose=(0.0, 0.0, 0.0))
    backend.connect()
    lab = backend.lab
    pb, client, robot, board = lab._pb, lab.client, lab.robot_id, lab.board_id
    world = pb.WORLD_FRAME
    share = [0.0, 0.0, cfg.board.mass_kg * 9.81 / 4.0]
    zero3 = [0.0, 0.0, 0.0]
    hand_points = [[float(v) for v in p] for p in lab.board_state.points_world(cfg.board.handle_points_b(-1))]
    grips = list(lab.grips.values())
    links = [g.link for g in grips]
    grip_points = [[float(v) for v in p] for p in lab.board_state.points_world(np.array([g.point for g in grips]))]
    movable, arm_joints, zeros = list(lab.movable), list(lab.arm_joints), list(lab.zeros)
    arm_index = [int(i) for i in lab.arm_index]
    torque = pb.TORQUE_CONTROL
    t0, c0 = perf_counter(), process_time()
    try:
        for _ in range(steps):
            pb.applyExternalForce(board, -1, share, hand_points[0], world, physicsClientId=client)
            pb.applyExternalForce(board, -1, share, hand_points[1], world, physicsClientId=client)
            q = [st[0] for st in pb.getJointStates(robot, movable, physicsClientId=client)]
            gravity = pb.calculateInverseDynamics(robot, q, zeros, zeros, physicsClientId=client)
            pb.setJointMotorControlArray(
                robot, arm_joints, torque, forces=[gravity[i] for i in arm_index], physicsClientId=client
            )
            for link, point in zip(links, grip_points, strict=True):
                state = pb.getLinkState(robot, link, computeLinkVelocity=1, physicsClientId=client)
                pb.getMatrixFromQuaternion(state[1])
                pb.applyExternalForce(board, -1, share, point, world, physicsClientId=client)
                pb.applyExternalTorque(board, -1, zero3, world, physicsClientId=client)
                pb.applyExternalForce(robot, link, zero3, point, world, physicsClientId=client)
                pb.applyExternalTorque(robot, link, zero3, world, physicsClientId=client)
            pb.stepSimulation(physicsClientId=client)
            _, quat = pb.getBasePositionAndOrientation(board, physicsClientId=client)
            pb.getBaseVelocity(board, physicsClientId=client)
            pb.getMatrixFromQuaternion(quat)
        wall, cpu = perf_counter() - t0, process_time() - c0
    finally:
        backend.disconnect()
    dt = cfg.physics.dt_s
    return {
        "what": "the same world and pybullet calls per tick, no project Python",
        "pybullet_calls_per_tick": 6 + 6 * len(grips) + 3,
        "tick_cost_us": wall / steps * 1e6,
        "cpu_tick_cost_us": cpu / steps * 1e6,
        "real_time_factor": steps * dt / wall,
    }


def record_observations(seconds: float, seed: int = 0, config: LabConfig | None = None) -> list[Any]:
    """Observations of a real closed-loop trial (the admittance stand-in following a leader)."""
    cfg = config or LabConfig()
    dt = cfg.physics.dt_s
    rng = np.random.default_rng(seed)
    task = make_task("translation", "left", timeout_s=seconds + 1.0)
    ctrl = make_controller("admittance")
    backend = SimBackend(cfg, seed=seed, start_pose=task.start)
    backend.connect()
    backend.leader = HumanLeader(task, ParticipantParams.sample(rng), cfg.board, backend.lab.height, rng, dt)
    out = []
    try:
        for _ in range(round(seconds / dt)):
            obs = backend.read()
            out.append(obs)
            backend.send(ctrl.step(obs, dt))
    finally:
        backend.disconnect()
    return out


def bench_controllers(seconds: float = 10.0, *, seed: int = 0, repeats: int = 3) -> dict[str, Any]:
    """Per-tick cost of every registered controller, estimation and safety layer included.

    The controllers replay the same recorded observations (so only their own cost is measured,
    not the physics); each tick is timed on its own. Reported in microseconds.
    """
    from control.controllers import CONTROLLERS
    from control.controllers.base import ControllerContext
    from control.pipeline import FollowerPipeline
    from control.safety import SafetyLayer

    positive("seconds", seconds)
    cfg = LabConfig()
    dt = cfg.physics.dt_s
    observations = record_observations(seconds, seed, cfg)
    context = ControllerContext(board=cfg.board, sensors=cfg.sensors, mecanum=cfg.mecanum)
    results: dict[str, Any] = {}
    for name, factory in CONTROLLERS.items():
        samples = []
        for _ in range(repeats):
            pipeline = FollowerPipeline(factory(context), SafetyLayer())
            pipeline.reset()
            for obs in observations:
                t0 = perf_counter()
                pipeline.tick(obs, dt)
                samples.append(perf_counter() - t0)
        us = np.array(samples) * 1e6
        results[name] = {
            "median_us": float(np.median(us)),
            "p99_us": float(np.percentile(us, 99)),
            "mean_us": float(us.mean()),
            "max_us": float(us.max()),
            "share_of_tick_p99": float(np.percentile(us, 99) / (dt * 1e6)),
        }
    return {
        "benchmark": "controllers",
        "includes": ["estimation", "controller", "safety"],
        "tick_budget_us": dt * 1e6,
        "ticks_per_controller": len(observations) * repeats,
        "controllers": results,
        "machine": machine(),
    }


def _drained_socketpair() -> tuple[Any, Any]:
    """A socket pair for a worker run in this process: its events on ``theirs`` are read and
    dropped by a thread."""
    import socket
    import threading

    ours, theirs = socket.socketpair()

    def drain() -> None:
        with contextlib.suppress(OSError), theirs.makefile("rb") as stream:
            for _ in stream:
                pass

    threading.Thread(target=drain, daemon=True).start()
    return ours, theirs


def _file_sizes(seconds: float, controller: str, seed: int) -> dict[str, Any]:
    """The trial file (format 2) against the same samples in format 1, its anchor (rows of a
    float64 list, zstd: the layout before 2026-12-20): one fast-mode trial recorded in both at
    once. Size per second of trial, the time to load each, and the largest relative difference
    between what the two give back (float32 against float64)."""
    import tempfile

    import pyarrow as pa

    from control.runtime import messages as msgs
    from control.runtime import worker as worker_module
    from control.runtime.recorder import TrialRecorder, load_trial

    class Format1(TrialRecorder):
        schema = pa.schema(
            [
                ("channel", pa.string()),
                ("t", pa.float64()),
                ("seq", pa.int64()),
                ("values", pa.list_(pa.float64())),
                ("text", pa.string()),
            ]
        )
        compression = "zstd"

        def _write(self, rows: Any) -> None:
            channel, t, seq, (lengths, flat), text = rows
            offsets = np.zeros(len(lengths) + 1, dtype=np.int32)
            np.cumsum(np.asarray(lengths, dtype=np.int32), out=offsets[1:])
            listed = pa.ListArray.from_arrays(pa.array(offsets), pa.array(flat, pa.float64()))
            arrays = [
                pa.array(channel, pa.string()),
                pa.array(np.asarray(t, dtype=np.float64)),
                pa.array(np.asarray(seq, dtype=np.int64)),
                listed,
                pa.array(text, pa.string()),
            ]
            self._writer.write_batch(pa.record_batch(arrays, schema=self._schema))
            self._file.flush()

    class Both(TrialRecorder):
        def __init__(self, path: Any, metadata: dict[str, Any], flush_interval_s: float = 0.5) -> None:
            super().__init__(path, metadata, flush_interval_s)
            self.anchor = Format1(Path(path).with_name("format1.arrows"), metadata, flush_interval_s)

        def record(
            self,
            channel: str,
            t: float,
            values: Any,
            seq: int = 0,
            text: str | None = None,
            *,
            trial_time: bool = False,
        ) -> None:
            super().record(channel, t, values, seq, text, trial_time=trial_time)
            self.anchor.record(channel, t, values, seq, text)

        def flush(self) -> None:
            super().flush()
            self.anchor.flush()

        def close(self) -> str:
            self.anchor.close()
            return super().close()

    ours, theirs = _drained_socketpair()
    original = worker_module.TrialRecorder
    worker_module.TrialRecorder = Both  # type: ignore[misc]
    try:
        with tempfile.TemporaryDirectory() as out:
            worker = worker_module.ControlWorker(worker_module.LineChannel(ours))
            worker.handle(msgs.Configure(controller=controller, realtime=False, out_dir=out, telemetry_hz=30.0), None)
            worker.handle(
                msgs.StartTrial(trial_id="files", task="translation", direction="left", seed=seed, timeout_s=seconds),
                None,
            )
            worker.serve_until_idle()
            new, old = Path(out) / "files.arrows", Path(out) / "format1.arrows"

            def load_ms(p: Path) -> float:
                load_trial(p)
                t0 = perf_counter()
                for _ in range(5):
                    load_trial(p)
                return (perf_counter() - t0) / 5 * 1000.0

            a, b = load_trial(new), load_trial(old)
            worst = max(
                float(np.max(np.abs(a.channels[c][k] - b.channels[c][k]) / np.maximum(np.abs(b.channels[c][k]), 1e-3)))
                for c in b.channels
                for k in b.channels[c]
            )
            size, size_old = new.stat().st_size, old.stat().st_size
            return {
                "kb_per_trial_s": size / 1000.0 / seconds,
                "format1_kb_per_trial_s": size_old / 1000.0 / seconds,
                "size_vs_format1": size / size_old,
                "load_ms": load_ms(new),
                "format1_load_ms": load_ms(old),
                "load_vs_format1": load_ms(new) / load_ms(old),
                "samples": sum(a.counts().values()),
                "largest_relative_difference": worst,
            }
    finally:
        worker_module.TrialRecorder = original  # type: ignore[misc]
        ours.close()
        theirs.close()


def _worst_second(times: list[float]) -> int:
    """The most of ``times`` (s) within any one second."""
    worst, first = 0, 0
    for last, t in enumerate(times):
        while t - times[first] > 1.0:
            first += 1
        worst = max(worst, last - first + 1)
    return worst


def _realtime_loop(seconds: float, controller: str, seed: int, out: str, *, fifo: bool = False) -> dict[str, Any]:
    """The worker's own real-time loop over a socket pair (its events read and dropped by a
    thread), a simulated leader and ``controller``, paced at 500 Hz for ``seconds``; ``fifo``:
    at SCHED_FIFO 40 (as the control process asks on hardware; given back afterwards). What the
    deadline budget would have done is said, not done (a benchmark is not stopped by it)."""
    import sys

    from control.runtime import messages as msgs
    from control.runtime import realtime as rt
    from control.runtime.worker import ControlWorker, LineChannel

    switch = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)  # as the worker process does
    got = (
        rt.request(rt.RealtimeConfig(scheduler="fifo", priority=40, lock_memory=False))
        if fifo
        else {"scheduler": "normal (not asked)"}
    )
    ours, theirs = _drained_socketpair()
    worker = ControlWorker(LineChannel(ours))
    worker.record_tick_starts = True
    miss_times: list[float] = []
    count = worker._count_deadline

    def counted(late_by: float, now: float) -> None:
        miss_times.append(now)
        count(late_by, now)

    worker._count_deadline = counted  # type: ignore[method-assign]
    try:
        configure = msgs.Configure(controller=controller, realtime=True, out_dir=out, telemetry_hz=30.0)
        worker.handle(configure, None)
        worker.handle(
            msgs.StartTrial(
                trial_id=f"bench-{'fifo' if fifo else 'normal'}",
                task="translation",
                direction="left",
                seed=seed,
                timeout_s=seconds,
            ),
            None,
        )
        worker.serve_until_idle()
    finally:
        ours.close()
        theirs.close()
        sys.setswitchinterval(switch)
        if fifo:
            rt.release()
    starts = np.array(worker.tick_starts)
    periods_us = np.diff(starts) * 1e6 if starts.size > 1 else np.zeros(1)
    worst = _worst_second(miss_times)
    return {
        "scheduler": got.get("scheduler"),
        "ticks": worker.ticks,
        "tick_period_target_us": 2000.0,
        "tick_period_p50_us": float(np.percentile(periods_us, 50)),
        "tick_period_p99_us": float(np.percentile(periods_us, 99)),
        "tick_period_max_us": float(periods_us.max()),
        "jitter_p99_us": float(np.percentile(np.abs(periods_us - 2000.0), 99)),
        "deadline_misses": worker.deadline_misses,
        "deadline_misses_worst_second": worst,
        # With enforce_deadlines (the hardware's default) more than this many misses in one
        # second stop the trial safely.
        "deadline_budget_per_s": configure.miss_budget_per_s,
        "budget_would_stop": worst > configure.miss_budget_per_s,
        "recorder_cost_per_tick_us": worker.record_seconds / max(worker.ticks, 1) * 1e6,
    }


def bench_runtime(seconds: float = 5.0, *, controller: str = "evic", seed: int = 0, load: int = 0) -> dict[str, Any]:
    """The worker's loop in real-time mode (jitter of the tick period, deadline misses), and the
    recorder.

    ``load``: that many busy processes beside it (a starved machine: what the suite's real-time
    tests must not depend on), and the loop run twice under it, at normal priority and at
    SCHED_FIFO 40 where this process may have it (``ratio``: each against the other). Without
    load it also measures the recorder's throughput and the trial file's size.
    """
    import tempfile

    from control.runtime.recorder import TrialRecorder
    from control.validate import integer

    positive("seconds", seconds)
    integer("load", load)
    if not 0 <= load <= 64:
        from control.errors import ConfigError

        raise ConfigError(f"--load must be within 0-64 busy processes, got {load}")
    with tempfile.TemporaryDirectory() as out:
        if load:
            with busy(load):
                normal = _realtime_loop(seconds, controller, seed, out)
                fifo = _realtime_loop(seconds, controller, seed, out, fifo=True)
            return {
                "benchmark": "runtime",
                "mode": "realtime",
                "controller": controller,
                "load": load,
                "normal": normal,
                "fifo": fifo,
                "ratio": {
                    "tick_period_p99_fifo_over_normal": fifo["tick_period_p99_us"] / normal["tick_period_p99_us"]
                    if normal["tick_period_p99_us"]
                    else None,
                    "deadline_misses_fifo_minus_normal": fifo["deadline_misses"] - normal["deadline_misses"],
                },
                "machine": machine(),
            }
        loop = _realtime_loop(seconds, controller, seed, out)
        # Recorder throughput on its own: the trial's channel mix, as fast as it goes.
        rec = TrialRecorder(Path(out) / "throughput.arrows", {"bench": True})
        n = 20000
        joint = np.zeros(42)
        ft = np.zeros(6)
        t0 = perf_counter()
        samples = 0
        for k in range(n):
            rec.record("joints", k * 0.002, joint, k)
            rec.record("base_cmd", k * 0.002, (0.0, 0.0, 0.0), k)
            samples += 2
            if k % 5 == 0:
                rec.record("ft_left", k * 0.002, ft, k)
                rec.record("ft_right", k * 0.002, ft, k)
                samples += 2
            if k % 2500 == 0:
                rec.flush()
        rec.close()
        throughput = samples / (perf_counter() - t0)
    files = _file_sizes(seconds, controller, seed)
    return {
        "benchmark": "runtime",
        "mode": "realtime",
        "controller": controller,
        "load": 0,
        **{k: v for k, v in loop.items() if k != "scheduler"},
        "recording_throughput_samples_per_s": throughput,
        "trial_file": files,
        "machine": machine(),
    }
