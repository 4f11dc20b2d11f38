"""One whole trial through the hardware backend, from the shell, and the loop's benchmark.

    comanip hardware run --config sitl/hardware.toml --controller evic \\
        --task translation --direction left --seed 1 --json

The trial runs in the control worker's own loop (the same code the console's trials run in),
in this process: the devices are connected, the trial is shown on the leader's tablet (when the
hardware TOML has one), the F/T boxes are biased at the resting load, and the 500 Hz loop runs
until the leader's tablet says "done" (the backend asks it, and the trial loop ends the trial, as
under ``comanip serve``), the operator's Ctrl-C (or SIGTERM, SIGHUP), a fault, or the timeout. The
result is computed from the trial file's motion capture with the same function as ``comanip sim
trial`` (:func:`control.results.pose_summary`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from control.backends.hardware.timing import MISS_BUDGET_PER_S
from control.results import pose_summary
from control.runtime import messages as m
from control.runtime.recorder import load_trial
from control.runtime.signals import stop_reason, stop_signals_as_interrupt
from control.tasks import make_task


class _Events:
    """The worker's events, read from its socket on a thread."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.items: list[Any] = []
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        with contextlib.suppress(OSError), self.sock.makefile("rb") as stream:
            for line in stream:
                with contextlib.suppress(m.ProtocolError):
                    self.items.append(m.decode_event(line))

    def send(self, message: Any) -> None:
        with contextlib.suppress(OSError):
            self.sock.sendall(m.encode(message))


def _close(*socks: socket.socket) -> None:
    """Shut the socket pair down so that both reader threads end, then close it."""
    for sock in socks:
        with contextlib.suppress(OSError):
            sock.shutdown(socket.SHUT_RDWR)
        sock.close()


def _in_process_worker() -> tuple[Any, _Events, socket.socket]:
    from control.runtime.worker import ControlWorker, LineChannel

    ours, theirs = socket.socketpair()
    return ControlWorker(LineChannel(ours)), _Events(theirs), ours


def _wait_ended(events: _Events, timeout_s: float = 2.0) -> m.TrialEnded | None:
    """The worker's TrialEnded, once the events' reader has it (within ``timeout_s``)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ended = next((e for e in events.items if isinstance(e, m.TrialEnded)), None)
        if ended is not None:
            return ended
        time.sleep(0.01)
    return None


def run_hardware_trial(
    config: str,
    *,
    controller: str,
    task: str,
    direction: str,
    seed: int,
    timeout_s: float = 40.0,
    out_dir: str | None = None,
    dry_run: bool = False,
    actions: list[tuple[float, Any]] | None = None,
    os_realtime: bool = False,
    miss_budget_per_s: int | None = None,
) -> dict[str, Any]:
    """Run one trial on the hardware described by ``config`` and report it like ``sim trial``.

    ``miss_budget_per_s``: deadline misses in one second before a safe stop (default: the
    control process's, :class:`control.runtime.messages.Configure`).

    ``os_realtime``: this process is the control process (``comanip hardware run``) and asks the
    OS for real-time scheduling (``[hardware.realtime]``; what it got is in ``devices.realtime``).

    ``actions``: ``(seconds after the start, message)`` sent to the worker as the server would
    (an ``EStop`` or ``StopTrial``); each one's wall time is reported in ``actions_sent``.

    Raises:
        ComanipError: a bad configuration, or a device that cannot be used (before anything moves).
    """
    the_task = make_task(task, direction, timeout_s=timeout_s)
    switch = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)  # as the worker process does
    worker, events, ours = _in_process_worker()
    worker.os_realtime = os_realtime
    keep = out_dir is not None
    out = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="comanip-hw-"))
    trial_id = f"hw-{task}-{direction}-s{seed}-{int(time.time())}"
    stop = threading.Event()
    sent_at: list[dict[str, Any]] = []
    try:
        worker._configure(
            m.Configure(
                backend="hardware",
                controller=controller,
                realtime=True,
                out_dir=str(out),
                hardware_config=str(config),
                dry_run=dry_run,
                miss_budget_per_s=MISS_BUDGET_PER_S if miss_budget_per_s is None else miss_budget_per_s,
            )
        )
        worker._start(m.StartTrial(trial_id=trial_id, task=task, direction=direction, seed=seed, timeout_s=timeout_s))

        started = time.monotonic()

        def act() -> None:
            for delay, message in sorted(actions or [], key=lambda a: a[0]):
                if stop.wait(max(0.0, started + delay - time.monotonic())):
                    return
                sent_at.append({"type": message.type, "t_monotonic": time.monotonic()})
                events.send(message)

        threading.Thread(target=act, daemon=True).start()
        try:
            # SIGTERM and SIGHUP stop the trial as Ctrl-C does: the robot held, the file closed.
            with stop_signals_as_interrupt():
                worker.serve_until_idle()
        except KeyboardInterrupt as exc:
            if worker.run is not None:
                worker.run.stop(stop_reason(exc), "stopped")
                worker._finish(worker.run.stop_outcome, worker.run.stop_reason or stop_reason(exc))
        stop.set()
        ended = _wait_ended(events)
        session = worker.setup.session
        status = session.status() if session is not None else {}
    finally:
        stop.set()
        worker.setup.close()
        _close(ours, events.sock)
        sys.setswitchinterval(switch)
    if ended is None:
        raise RuntimeError("the worker ended no trial")
    recorded = load_trial(ended.path) if ended.path else None
    result: dict[str, Any] = {
        "task": task,
        "direction": direction,
        "controller": controller,
        "seed": seed,
        "backend": "hardware",
        "status": ended.outcome,
        "reason": ended.reason,
    }
    mocap = recorded.channels.get("mocap") if recorded else None
    if mocap is not None and mocap["t"].size > 1:
        t = mocap["t"] - mocap["t"][0]
        summary = pose_summary(
            the_task,
            t,
            np.column_stack([mocap["x"], mocap["y"], mocap["z"]]),
            np.column_stack([mocap["qx"], mocap["qy"], mocap["qz"], mocap["qw"]]),
        )
        summary.pop("trajectory")
        result.update(summary)
        if ended.outcome != "completed":
            result["completion_time_s"] = None
    safety = recorded.texts.get("safety", []) if recorded else []
    result["safety_events"] = [text for _, text in safety]
    result["fault"] = ended.reason if ended.outcome == "aborted" else None
    result["samples"] = ended.samples
    result["deadline_misses"] = ended.deadline_misses
    result["trial_s"] = ended.sim_time_s
    result["path"] = ended.path if keep else None
    result["devices"] = status
    if actions:
        result["actions_sent"] = sent_at
    if not keep:
        with contextlib.suppress(OSError):
            for f in out.iterdir():
                f.unlink()
            out.rmdir()
    return result


def bench_hardware(config: str, *, seconds: float = 5.0, controller: str = "evic", load: int = 0) -> dict[str, Any]:
    """The worker's 500 Hz loop on the hardware backend with every device live (for the SITL lab:
    its leader holds the board still on a task shown on its tablet), against ``bench runtime``
    on the simulated backend in the same run. ``load``: that many busy processes beside it, and
    the hardware loop run twice, at normal priority and with the real-time scheduling this
    process may get (``[hardware.realtime]``'s scheduler, memory not locked: the bench runs in
    the caller's process)."""

    from control.bench import bench_runtime
    from control.load import busy
    from control.validate import integer, positive

    positive("seconds", seconds)
    integer("load", load)
    if not 0 <= load <= 64:
        from control.errors import ConfigError

        raise ConfigError(f"--load must be within 0-64 busy processes, got {load}")
    with busy(load):
        sim = bench_runtime(seconds, controller=controller)
        normal = _bench_hardware_loop(config, seconds, controller, realtime=False)
        fast = _bench_hardware_loop(config, seconds, controller, realtime=True) if load else None
    sim_rate = 1e6 / sim["tick_period_p50_us"] if sim.get("tick_period_p50_us") else 0.0
    rate, hw_p99 = normal["loop_rate_hz"], normal["tick_period_p99_us"]
    out: dict[str, Any] = {
        "benchmark": "hardware",
        "seconds": seconds,
        "controller": controller,
        "load": load,
        "hardware": normal,
        "sim_runtime": {
            "loop_rate_hz": sim_rate,
            "tick_period_p99_us": sim["tick_period_p99_us"],
            "deadline_misses": sim["deadline_misses"],
            "ticks": sim["ticks"],
        },
        "ratio": {
            "loop_rate_hardware_over_sim": rate / sim_rate if sim_rate else None,
            "tick_period_p99_hardware_over_sim": hw_p99 / sim["tick_period_p99_us"]
            if sim.get("tick_period_p99_us")
            else None,
            "deadline_misses_hardware_minus_sim": normal["deadline_misses"] - int(sim["deadline_misses"]),
        },
        "machine": sim.get("machine"),
    }
    if fast is not None:
        out["hardware_realtime"] = fast
        out["ratio"]["loop_rate_realtime_over_normal"] = fast["loop_rate_hz"] / rate if rate else None
        out["ratio"]["wire_gap_max_realtime_over_normal"] = (
            fast["wire_gap_max_ms"] / normal["wire_gap_max_ms"] if normal["wire_gap_max_ms"] else None
        )
    return out


def _bench_hardware_loop(config: str, seconds: float, controller: str, *, realtime: bool) -> dict[str, Any]:
    """One timed loop on the hardware backend; ``realtime``: under the scheduling
    ``[hardware.realtime]`` asks for (given back afterwards)."""
    from control.backends.hardware.backend import load_hardware_config
    from control.runtime import realtime as rt

    switch = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    got = (
        rt.request(dataclasses.replace(load_hardware_config(config).realtime, lock_memory=False))
        if realtime
        else {"scheduler": "normal (not asked)"}
    )
    worker, events, ours = _in_process_worker()
    worker.record_tick_starts = True
    out = tempfile.mkdtemp(prefix="comanip-bench-hw-")
    try:
        worker._configure(
            m.Configure(
                backend="hardware", controller=controller, realtime=True, out_dir=out, hardware_config=str(config)
            )
        )
        hardware: Any = worker.setup.session
        if hardware is not None:  # the bench measures the loop itself, under its load: no refusal before it
            hardware.config = dataclasses.replace(
                hardware.config, timing=dataclasses.replace(hardware.config.timing, probe_s=0.0)
            )
        worker._start(
            m.StartTrial(trial_id="bench-hw", task="translation", direction="left", seed=0, timeout_s=seconds)
        )
        tick_s: list[float] = []
        original = worker.tick

        def timed() -> None:
            t0 = time.perf_counter()
            original()
            tick_s.append(time.perf_counter() - t0)

        worker.tick = timed
        worker.serve_until_idle()
        ended = _wait_ended(events)
        starts = np.array(worker.tick_starts)
        status = hardware.status() if hardware is not None else {}
        gaps = (
            []
            if hardware is None
            else [
                g
                for topic, values in hardware.robot.client.send_gaps.items()
                if topic.endswith("/joint_command")
                for g in values
            ]
        )
        timeout_ms = 1000.0 * float(hardware.robot.active_timeout_s) if hardware is not None else None
        misses = worker.deadline_misses
        ticks = len(tick_s)
    finally:
        worker.setup.close()
        _close(ours, events.sock)
        sys.setswitchinterval(switch)
        for f in Path(out).iterdir():
            f.unlink()
        Path(out).rmdir()
        if realtime:
            rt.release()
    elapsed = float(starts[-1] - starts[0]) if starts.size > 1 else 0.0
    ticks_us = np.array(tick_s) * 1e6
    periods = np.diff(starts) * 1e6
    gap_ms = np.array(gaps) * 1000.0
    return {
        "scheduler": got.get("scheduler"),
        "ticks": ticks,
        "loop_rate_hz": (starts.size - 1) / elapsed if elapsed > 0 else 0.0,
        "tick_time_p50_us": float(np.median(ticks_us)) if ticks_us.size else 0.0,
        "tick_time_p99_us": float(np.percentile(ticks_us, 99)) if ticks_us.size else 0.0,
        "tick_period_p50_us": float(np.median(periods)) if periods.size else 0.0,
        "tick_period_p99_us": float(np.percentile(periods, 99)) if periods.size else 0.0,
        "deadline_misses": misses,
        "wire_gap_p99_ms": float(np.percentile(gap_ms, 99)) if gap_ms.size else 0.0,
        "wire_gap_max_ms": float(gap_ms.max()) if gap_ms.size else 0.0,
        "joint_command_timeout_ms": timeout_ms,
        "ended": {"outcome": ended.outcome, "reason": ended.reason}
        if ended is not None
        else None,  # "timeout": it ran its whole time
        "joint_commands_sent": status.get("ros", {}).get("commands_sent"),
        "netft_rate_hz": {k: v.get("rate_hz") for k, v in status.get("netft", {}).items()},
        "mocap_rate_hz": status.get("mocap", {}).get("rate_hz"),
    }
