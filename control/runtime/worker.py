"""The control worker: one process that owns the backend and runs the 500 Hz loop.

    # as the supervisor starts it (comanip control-worker is the same)
    python -m control.runtime.worker --fd 3 --stop-fd 4

Commands arrive as JSON lines on the socket (see :mod:`control.runtime.messages`); a reader
thread queues them and the loop drains the queue between ticks, so a bad message is answered with
an ``error`` event and never disturbs the loop. In real-time mode each tick has a 2 ms deadline
(a tick that starts more than ``miss_tolerance_s`` late is a miss; with ``enforce_deadlines``
more than ``miss_budget_per_s`` misses in one second is a safe stop); otherwise the loop runs as
fast as it can (simulated participants).
"""

from __future__ import annotations

import contextlib
import gc
import os
import queue
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from control.backends.base import Backend
from control.config import LabConfig
from control.controllers import make_controller
from control.controllers.base import ControllerContext
from control.errors import ComanipError
from control.estimation.estimator import Estimator
from control.humans.body import Leader
from control.humans.interactive import LeaderInput
from control.labconfig_io import load_lab_config
from control.pipeline import FollowerPipeline
from control.runtime import messages as m
from control.runtime.loop import DeadlinePacer, TrialLoop, sleep_until
from control.runtime.recorder import TrialRecorder
from control.runtime.setups import TRIAL_SETUPS, SimulatedTrials, TrialSetup
from control.runtime.signals import on_stop_signals
from control.runtime.stopline import PressLatch, StopLine
from control.safety import SafetyEvent, SafetyLayer
from control.tasks import Task, dyad_pivot_x_m, make_task
from control.types import Command, Observation

if TYPE_CHECKING:
    from control.runtime.view import LabView  # (viser is imported only when a view is asked for)


class LineChannel:
    """JSON lines over a stream socket: a reader thread queues parsed commands (or errors).

    The reader cannot die silently: whatever a line holds becomes a command or an error reply,
    and if the reader itself ends for any reason the channel is closed, which the loop treats as
    the server gone (a running trial stops, the robot holds, the worker exits). ``failure`` says
    why it ended when that was not the socket closing."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.inbox: queue.Queue[tuple[Any, str | None]] = queue.Queue()
        self._lock = threading.Lock()
        self.closed = threading.Event()
        self.failure: str | None = None
        self._thread = threading.Thread(target=self._read, name="worker-reader", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            with contextlib.suppress(OSError), self.sock.makefile("rb") as stream:
                for line in m.read_lines(stream):
                    if isinstance(line, m.ProtocolError):
                        self.inbox.put((line, None))
                        continue
                    if not line.strip():
                        continue
                    try:
                        self.inbox.put((m.decode_command(line), None))
                    except m.ProtocolError as exc:
                        self.inbox.put((exc, line[:200].decode(errors="replace").strip()))
                    except Exception as exc:  # nothing a line holds may end the reader
                        self.inbox.put(
                            (
                                m.ProtocolError(f"unreadable message: {type(exc).__name__}: {exc}"),
                                line[:200].decode(errors="replace").strip(),
                            )
                        )
        except BaseException as exc:
            self.failure = f"the command reader failed: {type(exc).__name__}: {exc}"
        finally:
            self.closed.set()

    def send(self, message: Any) -> None:
        data = m.encode(message)
        with self._lock, contextlib.suppress(OSError):
            self.sock.sendall(data)


class EStopHeld(ValueError):
    """A trial start refused: the worker holds E-STOP presses (``press_ids``) that no reset has
    released."""

    def __init__(self, message: str, press_ids: list[str]) -> None:
        super().__init__(message)
        self.press_ids = press_ids


# How often the heartbeat thread tells the supervisor the process lives and how far its loop got.
HEARTBEAT_S = 0.5
# Put on the loop's inbox by the stop line's reader thread: wakes a loop that waits between trials
# for the press it has just latched.
WAKE = object()


@dataclass(kw_only=True)
class TrialRun(TrialLoop):
    """One trial inside the worker: the trial loop (:mod:`control.runtime.loop`) and the start
    it came from."""

    spec: m.StartTrial
    recorder: TrialRecorder  # every trial of the worker's is recorded
    started_wall: float = field(default_factory=time.monotonic)


class ControlWorker:
    def __init__(self, channel: LineChannel) -> None:
        self.channel = channel
        self.parent_pid = os.getppid()  # the server; when it is gone (re-parented) the worker ends
        self._parent_checked = 0.0
        self.config: m.Configure | None = None
        self.lab: LabConfig | None = None
        self.run: TrialRun | None = None
        self.state: m.WorkerState = "idle"
        self.ticks = 0
        self.deadline_misses = 0
        self.misses_window: list[float] = []
        self.shutdown = False
        # Whether this process may ask the OS for real-time scheduling on hardware (the control
        # process itself, not an in-process caller such as a test: control/runtime/realtime.py).
        self.os_realtime = False
        self.view: LabView | None = None
        self.leader_input = LeaderInput()
        # How the configured backend kind's trials are set up (control/runtime/setups.py); the
        # simulated lab's until a configuration says otherwise.
        self.setup: TrialSetup = SimulatedTrials(self.leader_input)
        self._last_state = 0.0
        self._last_telemetry = 0.0
        self.tick_starts: list[float] = []
        self.record_tick_starts = False
        self.record_seconds = 0.0
        # The E-STOP listener's own line (control/runtime/stopline.py), when the supervisor gave
        # one, and the presses that came on it.
        self.stop_line: StopLine | None = None
        self.presses = PressLatch()
        # The real-time pacing's clock and its sleep (tests give a clock of their own).
        self.pace_clock: Callable[[], float] = time.perf_counter
        self.loop_iterations = 0  # the serve loop's passes (the heartbeat's measure of progress)
        self.streams: Any = None  # the Lab Streaming Layer's outlets (Configure.lsl), kept across trials
        self._wall_t0 = 0.0  # the running trial's start on pace_clock
        self.pace_sleep: Callable[[float], None] = sleep_until

    # -- messages -------------------------------------------------------------------------
    def send_state(self) -> None:
        self._last_state = time.monotonic()
        run = self.run
        self.channel.send(
            m.State(
                state=self.state,
                trial_id=run.spec.trial_id if run else None,
                sim_time_s=run.now() if run else 0.0,
                ticks=self.ticks,
                deadline_misses=self.deadline_misses,
                viser_port=self.view.port if self.view else None,
                pid=os.getpid(),
                estop_held=len(self.presses.unreleased),
            )
        )

    def on_press(self, press: m.EStop) -> None:
        """A press on the worker's own line (its reader thread): latched for the loop, which takes
        it before its next tick or at once between trials. With a simulated lab (or none yet)
        the press is answered here: that robot moves only in the loop's physics steps, and no
        step starts before the loop has taken the press. On hardware the loop answers once the
        robot is held."""
        self.presses.press(press)
        if self.setup.session is None and press.press_id is not None and self.stop_line is not None:
            self.stop_line.ack(press.press_id, self.state)
        self.channel.inbox.put((WAKE, None))

    def _take_presses(self) -> None:
        """Act on the presses latched since the last look (the loop's thread)."""
        presses = self.presses.take()
        for press in presses:
            self._estop(press)
            if self.setup.session is not None and press.press_id is not None and self.stop_line is not None:
                self.stop_line.ack(press.press_id, self.state)  # the robot is told: the press is answered
        if presses:
            self.send_state()

    def handle(self, item: Any, raw: str | None) -> None:
        if item is WAKE:
            self._take_presses()
            return
        if isinstance(item, m.ProtocolError):
            self.channel.send(m.Error(message=str(item), received=raw))
            return
        try:
            self._dispatch(item)
        except (ComanipError, ValueError, KeyError, OSError) as exc:  # OSError: an unwritable out_dir, a full disk
            held = exc.press_ids[-m.MAX_RELEASED_PRESSES :] if isinstance(exc, EStopHeld) else []
            self.channel.send(
                m.Error(
                    message=f"{item.type}: {exc}",
                    about=item.type,
                    trial_id=getattr(item, "trial_id", None),
                    code="estop_held" if held else None,
                    press_ids=held,
                )
            )

    def _dispatch(self, msg: Any) -> None:
        if isinstance(msg, m.Ping):
            self.channel.send(m.Pong(nonce=msg.nonce))
        elif isinstance(msg, m.Configure):
            if self.run is not None:
                raise ValueError("cannot configure while a trial runs")
            self._configure(msg)
        elif isinstance(msg, m.StartTrial):
            self._start(msg)
        elif isinstance(msg, m.StopTrial):
            if self.run is None:
                raise ValueError("no trial is running")
            self.run.stop(msg.reason, "completed" if msg.completed else "stopped")
        elif isinstance(msg, m.EStop):  # the server's way (its route, or a press it relays)
            self._estop(msg)
            if msg.press_id is not None and self.stop_line is not None:
                self.stop_line.ack(msg.press_id, self.state)
            self.send_state()
        elif isinstance(msg, m.ReleaseEStop):
            self.presses.release(msg.press_ids)
            self.send_state()
        elif isinstance(msg, m.ShowPose):
            if self.view is not None and self.run is None:
                self.view.show_replay(
                    np.asarray(msg.board_pose[:3]),
                    np.asarray(msg.board_pose[3:]),
                    None if msg.base_pose is None else np.asarray(msg.base_pose),
                    msg.trial_id,
                    msg.t,
                )
        elif isinstance(msg, m.Shutdown):
            self.shutdown = True
            if self.run is not None:
                self.run.stop("shutdown", "stopped")

    def _estop(self, msg: m.EStop) -> None:
        if self.run is not None:
            self.run.pipeline.safety.estop(self.run.now(), msg.reason)
            self.run.stop(f"e-stop: {msg.reason}", "aborted")
            self._hold(self.run.backend)  # this instant, not at the next tick
        elif self.setup.session is not None:
            self._hold(self.setup.session)  # between trials too: arms in position hold, base at zero

    def stop_signal(self, name: str) -> None:
        """A stop signal (SIGTERM, SIGHUP, SIGINT): the loop ends the trial at its next tick, with
        the robot held, and the process exits."""
        self.shutdown = True
        if self.run is not None:
            self.run.stop(f"the control process was told to stop ({name})", "stopped", first=True)

    def _hold(self, backend: Backend) -> None:
        """Arms in position hold, the base at zero, this instant (a simulated robot stops at the
        loop's next step); a device that cannot be reached is reported, and the robot's own
        timeouts hold it."""
        try:
            backend.hold()
        except ComanipError as exc:
            self._hold_failed(exc)

    def _hold_failed(self, exc: ComanipError) -> None:
        self.channel.send(
            m.Error(
                message=f"hold: {exc} (Baxter's joint command timeout and the base's watchdog stop the robot)",
                about="hold",
            )
        )

    def _configure(self, msg: m.Configure) -> None:
        make_controller(msg.controller, params=msg.controller_params)  # validates the name and the parameters
        _check_writable(msg.out_dir)
        self.lab = load_lab_config(None, msg.lab_overrides)
        kind = TRIAL_SETUPS[msg.backend]
        if not isinstance(self.setup, kind):
            self.setup.close()
            self.setup = kind(self.leader_input)
        self.setup.configure(msg, self.lab, os_realtime=self.os_realtime)
        self.config = msg
        if msg.viser and self.view is None:
            from control.runtime.view import LabView

            self.view = LabView(self.lab.board, port=msg.viser_port, leader_input=self.leader_input)
        if msg.lsl and self.streams is None:
            from control.runtime.lsl import LslStreams

            self.streams = LslStreams()  # once: LabRecorder keeps recording the same outlets
        self.state = "configured"
        self.send_state()

    def _start(self, spec: m.StartTrial) -> None:
        if self.config is None or self.lab is None:
            raise ValueError("configure the worker before starting a trial")
        if self.run is not None:
            raise ValueError(f"trial {self.run.spec.trial_id!r} is still running")
        held = self.presses.unreleased
        if held:
            # A start that was on its way when the E-STOP was pressed: the press wins.
            message = (
                f"the E-STOP was pressed ({len(held)} press(es) on the control process's own line, the last "
                f"{held[-1]}) and no reset has released it"
            )
            raise EStopHeld(f"{message}: reset the E-STOP, then start again", held)
        cfg, lab = self.config, self.lab
        pivot = dyad_pivot_x_m(spec.task, lab.board.length_m) if spec.follower == "human" else 0.0
        task = make_task(spec.task, spec.direction, timeout_s=spec.timeout_s, pivot_x_m=pivot)
        if cfg.realtime or TRIAL_SETUPS[cfg.backend].always_realtime:
            # Everything made so far (modules, models) moves out of the collector's sight: a full
            # collection of a large heap would otherwise pause the 500 Hz loop for milliseconds.
            # Done before anything of the trial starts: on hardware the devices stream on, and a
            # collection between the leader's "go" and the first tick made their data look stale.
            # (Fast runs need no deadline, and skip the collection's cost.)
            gc.collect()
            gc.freeze()
        opened = self.setup.open(spec, task, cfg, lab)
        self._open_run(spec, task, opened.backend, opened.controller, opened.leader, opened.metadata)

    def _open_run(
        self,
        spec: m.StartTrial,
        task: Task,
        backend: Backend,
        controller: str,
        leader: Leader | None,
        metadata: dict[str, Any],
    ) -> None:
        """The trial's pipeline, recorder and state (its file's metadata: the trial's description,
        ``metadata``, and where the recorded F/T sensors hold the board); tell the server."""
        cfg, lab = self.config, self.lab
        assert cfg is not None
        assert lab is not None
        context = ControllerContext(board=lab.board, sensors=lab.sensors, mecanum=lab.mecanum)
        params = cfg.controller_params if controller == cfg.controller else {}  # (a dyad's passive one has none)
        pipeline = FollowerPipeline(make_controller(controller, context, params), SafetyLayer(backend.safety_config()))
        pipeline.reset()
        metadata = {
            "trial_id": spec.trial_id,
            "task": spec.task,
            "direction": spec.direction,
            "seed": spec.seed,
            "start_pose": task.start,
            "goal_pose": task.goal,
            **metadata,
            "controller_params": dict(params),
            "sensor_points_b": {name: [float(v) for v in p] for name, p in backend.recorded_sensor_points_b.items()},
            "board": {"mass_kg": lab.board.mass_kg, "length_m": lab.board.length_m, "width_m": lab.board.width_m},
            **spec.metadata,
        }
        path = Path(cfg.out_dir) / f"{spec.trial_id}.arrows"
        recorder = TrialRecorder(path, metadata, cfg.flush_interval_s)
        own = getattr(pipeline.controller, "estimator", None)
        watcher = None if isinstance(own, Estimator) else Estimator(lab.board, lab.sensors)
        backend.start_trial_clock()
        recorder.t0 = backend.time_origin()
        self.run = TrialRun(
            spec=spec,
            backend=backend,
            pipeline=pipeline,
            recorder=recorder,
            leader=leader,
            t_end=task.timeout_s,
            telemetry_estimator=watcher,
            on_safety_event=self._safety_event,
            on_hold_failed=self._hold_failed,
            cpu_clock=time.thread_time if backend.splits_cpu else TrialRun.cpu_clock,
            streams=self.streams if self.config is not None and self.config.lsl else None,
        )
        if self.run.streams is not None:
            self.run.streams.marker("trial", None, f"start {spec.trial_id}")
        self.deadline_misses = 0
        self._wall_t0 = self.pace_clock()  # the trial's wall time, beside its own (real time or not)
        self.misses_window.clear()
        self.state = "running"
        if self.view is not None:
            backend.attach_view(self.view, task)
        self.channel.send(m.TrialStarted(trial_id=spec.trial_id, path=str(path)))
        self.send_state()

    # -- the loop ---------------------------------------------------------------------------
    def tick(self) -> None:
        """One tick of the running trial (:meth:`TrialLoop.tick`), then its telemetry."""
        run = self.run
        assert run is not None
        ticked = run.tick()
        if ticked is None:  # a device failed: the loop held the robot; say so if it could not
            return
        self.ticks += 1
        clock = run.cpu_clock
        t_tel = clock()
        self._telemetry(run, *ticked)
        run.telemetry_s += clock() - t_tel

    def _safety_event(self, event: SafetyEvent) -> None:
        run = self.run
        assert run is not None
        self.channel.send(m.SafetyEventMsg(trial_id=run.spec.trial_id, **event.to_json()))  # type: ignore[arg-type]

    def _telemetry(self, run: TrialRun, obs: Observation, sent: Command) -> None:
        assert self.config is not None
        now = time.monotonic()
        if self.view is not None:
            run.backend.draw(self.view, run.leader)
        if now - self._last_telemetry < 1.0 / self.config.telemetry_hz:
            return
        self._last_telemetry = now
        est = run.telemetry_estimator or getattr(run.pipeline.controller, "estimator", None)
        est_state = est.est if est is not None else None
        pose = obs.pose
        board_pose = [*pose.position_m.tolist(), *pose.quaternion_xyzw.tolist()] if pose is not None else []
        intent = run.leader.intent() if run.leader is not None else {}
        self.channel.send(
            m.Telemetry(
                trial_id=run.spec.trial_id,
                t=obs.t,
                board_pose=board_pose,
                board_twist=est_state.twist.tolist() if est_state is not None else [],
                wrench=est_state.partner_wrench.tolist() if est_state is not None else [],
                base_twist=[sent.twist.vx_mps, sent.twist.vy_mps, sent.twist.wz_radps],
                mode=sent.mode,
                leader_intent={k: v for k, v in intent.items() if isinstance(v, (int, float, str, bool))},
                wall_s=self.pace_clock() - self._wall_t0,
                deadline_misses=self.deadline_misses,
                realtime=self._realtime(),
            )
        )

    def _realtime(self) -> bool:
        cfg = self.config
        return cfg is not None and bool(cfg.realtime or TRIAL_SETUPS[cfg.backend].always_realtime)

    def _timing(self, sim_s: float) -> dict[str, Any]:
        """How the trial's own time kept up with the wall's: a real-time trial whose factor is
        below 1 ran slower than real time (a starved machine), and its deadline misses say how
        often a tick started late."""
        wall = self.pace_clock() - self._wall_t0
        return {
            "realtime": self._realtime(),
            "wall_time_s": wall,
            "real_time_factor": sim_s / wall if wall > 0 else None,
            "deadline_misses": self.deadline_misses,
        }

    def _check_end(self) -> tuple[m.Outcome, str] | None:
        assert self.run is not None
        return self.run.check_end()

    def _finish(self, outcome: m.Outcome, reason: str) -> None:
        run = self.run
        assert run is not None
        backend, rec = run.backend, run.recorder
        end_t = run.now()
        devices: dict[str, Any] = {}
        try:
            devices = backend.status()  # before the hold: the gaps are the trial's
        except Exception as exc:  # a report, not the stop: the robot is held next all the same
            devices = {"error": f"the devices' status could not be read: {exc}"}
        self._hold(backend)  # the robot still (on hardware; the simulated one has stopped)
        held = backend.last_joint_command
        if held is not None:
            rec.take(held)
        backend.end_trial()  # hardware: the devices stay connected for the next trial; a lab is torn down
        rec.record("mode", end_t, (), text=f"end:{outcome}", trial_time=True)
        if run.streams is not None:
            run.streams.marker("trial", None, f"end {run.spec.trial_id} {outcome}")
        checksum: str | None
        try:
            checksum = rec.close()
        except OSError as exc:  # no space left, the drive gone: the trial ends aborted, the worker lives on
            checksum = None
            if outcome != "aborted" or "could not be written" not in reason:
                reason = f"the trial file could not be written ({exc}); it ended {outcome}: {reason}"
            outcome = "aborted"
        gc.unfreeze()  # what the trial froze can be collected again once it is garbage
        self.record_seconds += run.record_wall_s
        dyad = run.spec.follower == "human"
        extra: dict[str, Any] = {"controller": "human" if dyad else self.config.controller if self.config else None}
        if outcome == "aborted":
            extra["abort_reason"] = reason
        result: dict[str, Any] = {}
        try:
            result = backend.result(run.leader, run.pipeline.mode_timeline, extra)
        except Exception as exc:  # the trial and its file stand; its metrics are said to be missing, and why
            print(
                f"trial {run.spec.trial_id}: its result could not be computed: {type(exc).__name__}: {exc}",
                file=sys.stderr,
                flush=True,
            )
            reason = f"{reason} (its result could not be computed: {type(exc).__name__}: {exc})"
        if result and backend.splits_cpu:
            result["cpu_s"] = run.cpu_split()
        result = {**result, **self._timing(end_t)}
        self.channel.send(
            m.TrialEnded(
                trial_id=run.spec.trial_id,
                outcome=outcome,
                reason=reason,
                path=str(rec.path),
                checksum=checksum,
                samples=dict(rec.counts),
                deadline_misses=self.deadline_misses,
                sim_time_s=end_t,
                result=result,
                devices=devices,
            )
        )
        self.run = None
        self.state = "configured"
        self.send_state()

    def _count_deadline(self, late_by: float, now: float) -> None:
        self.deadline_misses += 1
        self.misses_window.append(now)
        cutoff = now - 1.0
        while self.misses_window and self.misses_window[0] < cutoff:
            self.misses_window.pop(0)
        cfg = self.config
        enforce = cfg is not None and (
            cfg.enforce_deadlines if cfg.enforce_deadlines is not None else TRIAL_SETUPS[cfg.backend].always_realtime
        )
        if enforce and cfg is not None and len(self.misses_window) > cfg.miss_budget_per_s and self.run is not None:
            self.run.pipeline.safety.trip(
                self.run.now(),
                "deadline_budget",
                f"{len(self.misses_window)} deadline misses in 1 s (budget {cfg.miss_budget_per_s})",
            )

    def server_gone(self) -> bool:
        """The channel closed (or its reader failed), or the server process is gone (checked at
        most every 0.2 s: a re-parented worker has lost its server even if the socket lingers)."""
        if self.channel.closed.is_set() and self.channel.inbox.empty():
            return True
        now = time.monotonic()
        if now - self._parent_checked >= 0.2:
            self._parent_checked = now
            if os.getppid() != self.parent_pid:
                self.channel.failure = self.channel.failure or "the server process is gone"
                return True
        return False

    def beat(self, period_s: float = HEARTBEAT_S) -> None:
        """The heartbeat thread: a :class:`~control.runtime.messages.Heartbeat` every ``period_s``
        with the loop's progress, until the worker shuts down or the server is gone."""
        while not self.shutdown and not self.channel.closed.is_set():
            self.channel.send(m.Heartbeat(loop_iterations=self.loop_iterations, ticks=self.ticks))
            self.channel.closed.wait(period_s)

    def serve(self) -> None:
        self.send_state()
        pacer: DeadlinePacer | None = None
        while not self.shutdown:
            self.loop_iterations += 1
            if self.server_gone():
                if self.run is not None:
                    self.run.stop(self.channel.failure or "server connection lost", "aborted")
                else:
                    break
            self._drain()
            if self.run is None:
                pacer = None
                self._idle_wait()
                continue
            if pacer is None:
                pacer = self._pacer()
            if not self._step(pacer):
                pacer = None
                continue
            if time.monotonic() - self._last_state >= 1.0:
                self.send_state()
        if self.run is not None:
            run = self.run
            self._finish(run.stop_outcome if run.stop_reason is not None else "stopped", run.stop_reason or "shutdown")
        self.setup.close()  # on hardware: a zero twist, then the devices are released
        if self.view is not None:
            self.view.stop()

    def serve_until_idle(self) -> None:
        """Run the loop until the current trial ends (benchmarks, in-process use)."""
        pacer = self._pacer()
        while self.run is not None:
            self._drain()
            if self.run is None or not self._step(pacer):
                break

    def _step(self, pacer: DeadlinePacer | None) -> bool:
        """One tick of the running trial, then its end if it ended (False) or the wait for the
        next deadline in real time."""
        if self.record_tick_starts:
            self.tick_starts.append(time.perf_counter())
        self.tick()
        ended = self._check_end()
        if ended is not None:
            self._finish(*ended)
            return False
        if pacer is not None:
            pacer.wait()
        return True

    def _pacer(self) -> DeadlinePacer | None:
        """The running trial's real-time pacing (a 2 ms deadline a tick; a miss is a tick that
        starts more than ``miss_tolerance_s`` late, counted against the deadline budget), or
        none: a fast run goes as fast as it can."""
        cfg, run = self.config, self.run
        if cfg is None or run is None or not (cfg.realtime or TRIAL_SETUPS[cfg.backend].always_realtime):
            return None
        pacer = DeadlinePacer(
            run.dt, cfg.miss_tolerance_s, clock=self.pace_clock, sleep=self.pace_sleep, on_miss=self._count_deadline
        )
        pacer.start()
        return pacer

    def _drain(self) -> None:
        if self.presses.waiting:
            self._take_presses()
        while True:
            try:
                item, raw = self.channel.inbox.get_nowait()
            except queue.Empty:
                return
            self.handle(item, raw)

    def _idle_wait(self) -> None:
        try:
            item, raw = self.channel.inbox.get(timeout=0.05)
        except queue.Empty:
            pass
        else:
            self.handle(item, raw)
        if time.monotonic() - self._last_state >= 1.0:
            self.send_state()


def _check_writable(out_dir: str) -> None:
    """The trial files' folder can be made and written to (else a ``ValueError`` naming it)."""
    try:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out_dir, prefix=".comanip-probe-"):
            pass
    except OSError as exc:
        raise ValueError(
            f"out_dir {out_dir}: the trial files cannot be written there ({exc.strerror or exc})"
        ) from None


def main(fd: int, stop_fd: int | None = None) -> int:
    # Hand the GIL back to the loop quickly when the recorder's writer thread or viser holds it.
    sys.setswitchinterval(0.0005)
    sock = socket.socket(fileno=fd)
    channel = LineChannel(sock)
    worker = ControlWorker(channel)
    if stop_fd is not None:
        # A press on its own line is latched for the loop, which acts on it before its next tick.
        worker.stop_line = StopLine(socket.socket(fileno=stop_fd), worker.on_press)
    worker.os_realtime = True  # the control process itself: on hardware it asks for real-time scheduling
    # SIGTERM, SIGHUP and SIGINT end a running trial as the operator's stop does (the robot held,
    # the trial file closed), then the process (control/runtime/signals.py).
    on_stop_signals(worker.stop_signal)
    threading.Thread(target=worker.beat, name="worker-heartbeat", daemon=True).start()
    try:
        worker.serve()
    finally:
        with contextlib.suppress(OSError):
            sock.close()
        if worker.stop_line is not None:
            worker.stop_line.close()
    return 0


def cli(argv: list[str] | None = None) -> int:
    """``python -m control.runtime.worker --fd N [--stop-fd M]``: how the supervisor starts the
    control process (from ``control/``: it loads nothing of the server); ``comanip
    control-worker`` is the same."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m control.runtime.worker", description="the 500 Hz control process (started by the supervisor)"
    )
    parser.add_argument("--fd", type=int, required=True, help="file descriptor of the socket to the server")
    parser.add_argument(
        "--stop-fd",
        type=int,
        default=None,
        help="file descriptor of the E-STOP listener's own line (a datagram socket)",
    )
    args = parser.parse_args(argv)
    return main(args.fd, args.stop_fd)


if __name__ == "__main__":
    # Run the module under its own name (not as ``__main__``): anything that imports it in this
    # process then gets this same module, not a second copy with its own globals.
    from control.runtime.worker import cli as _cli

    sys.exit(_cli())
