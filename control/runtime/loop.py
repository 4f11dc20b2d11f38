"""One trial loop for every trial: read, pipeline (controller, then safety layer), send, record,
end. The control worker (the console's trials, ``comanip hardware run``, the benchmarks through
the worker), ``comanip sim trial`` and the calibration's in-process trials, and ``comanip
hardware loop`` all run their ticks here, over the backend contract of
:mod:`control.backends.base`; nothing here asks which backend it has.

A tick (:meth:`TrialLoop.tick`)::

    obs = backend.read()                      # the newest sample of every stream
    command = pipeline.tick(obs, dt)          # controller, then the safety layer
    sent = backend.send(command)              # as applied (the backend's own clamping)
    pipeline.applied(obs.t, sent)             # the mode timeline, of what was applied
    recorder: the devices' new samples, the commands, the mode, the leader's intent, safety events

A device that fails hard (a :class:`ComanipError` from ``read`` or ``send``) trips the safety
layer, holds the robot at once and ends the trial aborted. The end (:meth:`TrialLoop.check_end`),
in this order: a stop asked of the trial (the operator, an E-STOP, a signal), a trial file that
cannot be written, the leader's "done" (the simulated leader's, or the one the backend heard: the
hardware's tablet), a safety stop held for ``stop_grace_s`` (the
robot ramps to zero first; a backend without a robot, a human-human dyad, is not stopped by the
robot's limits), the timeout.

Real time is a :class:`DeadlinePacer` (a 2 ms deadline per tick, a miss counted when a tick
starts more than its tolerance late); without one the loop runs as fast as it can (simulated
participants, whose time is the simulation's).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from control.backends.base import Backend
from control.errors import ComanipError
from control.estimation.estimator import Estimator
from control.humans.body import Leader
from control.pipeline import FollowerPipeline
from control.runtime.lsl import LslStreams
from control.runtime.messages import Outcome
from control.runtime.recorder import TrialRecorder
from control.safety import SafetyEvent
from control.types import Command, JointSample, Observation

# A safety stop ends the trial once the robot has had this long to ramp to zero and hold.
SAFETY_STOP_GRACE_S = 1.0


def _no_clock() -> float:
    return 0.0


def sleep_until(deadline: float) -> None:
    """Sleep until ``time.perf_counter()`` reaches ``deadline`` (its last 0.2-0.3 ms spun: a
    sleep's wake-up is later than that)."""
    remaining = deadline - time.perf_counter()
    if remaining > 0.0003:
        time.sleep(remaining - 0.0002)
    while time.perf_counter() < deadline:
        pass


@dataclass
class DeadlinePacer:
    """Real-time pacing at ``dt``: each tick has a deadline; a tick that starts more than
    ``tolerance_s`` past it is a miss (``on_miss(late_by, now)``) and the schedule re-anchors at
    it. The ticks are not run back to back to catch up: they would read the same device data, and
    one stall of the machine would count as a miss per tick of catch-up (a single 18 ms pause was
    nine misses, three of them in a second a safety stop, where a 30 ms pause was one). A loop
    that cannot keep ``dt`` misses every tick. ``clock`` and ``sleep`` are injected in tests."""

    dt: float
    tolerance_s: float = 0.0
    clock: Callable[[], float] = time.perf_counter
    sleep: Callable[[float], None] = sleep_until
    on_miss: Callable[[float, float], None] | None = None
    misses: int = 0
    longest_gap_s: float = 0.0
    _next: float | None = None
    _last_start: float | None = None

    def start(self) -> None:
        """The schedule begins now (its first deadline one period on)."""
        self._next = self.clock()
        self._last_start = None

    def tick_started(self) -> None:
        """Note a tick's start (the longest gap between two ticks' starts)."""
        now = self.clock()
        if self._last_start is not None:
            self.longest_gap_s = max(self.longest_gap_s, now - self._last_start)
        self._last_start = now

    def wait(self) -> None:
        """Sleep to the next deadline; count a miss when already past it."""
        if self._next is None:
            self.start()
        assert self._next is not None
        self._next += self.dt
        now = self.clock()
        if now > self._next:
            if now - self._next > self.tolerance_s:
                self.misses += 1
                if self.on_miss is not None:
                    self.on_miss(now - self._next, now)
                self._next = now
            return
        self.sleep(self._next)


@dataclass(kw_only=True)
class TrialLoop:
    """One trial on one backend: what its ticks need and what they keep (see the module)."""

    backend: Backend
    pipeline: FollowerPipeline
    t_end: float
    # The simulated leader (its "done" ends the trial, its intent is recorded); none on hardware,
    # where the operator (or the leader's tablet, through the worker) says when it is done.
    leader: Leader | None = None
    recorder: TrialRecorder | None = None
    # The Lab Streaming Layer's outlets (control/runtime/lsl.py: COMANIP_LSL=1), fed with what is
    # recorded; none by default.
    streams: LslStreams | None = None
    stop_grace_s: float = SAFETY_STOP_GRACE_S
    # The console plots the board's twist and the partner's wrench whatever the controller: a
    # controller without an estimator of its own (the admittance stand-in) gets one for telemetry.
    telemetry_estimator: Estimator | None = None
    # Told of each safety event as it happens (the worker sends it to the server), and of a hold
    # that could not reach the robot (its own timeouts then hold it).
    on_safety_event: Callable[[SafetyEvent], None] | None = None
    on_hold_failed: Callable[[ComanipError], None] | None = None
    # Where a simulated trial's CPU went (the loop thread's CPU seconds, time.thread_time: ~0.9 us
    # a call, four a tick): ``cpu_split``. A hardware trial reads no CPU clock.
    cpu_clock: Callable[[], float] = _no_clock
    ticks: int = 0
    stopped_at: float | None = None
    # A stop asked of the trial (its reason, and the outcome it ends with): see ``stop``.
    stop_reason: str | None = None
    stop_outcome: Outcome = "stopped"
    events_sent: int = 0
    fault: str | None = None  # the device failure that ended the trial
    controller_s: float = 0.0
    send_s: float = 0.0
    record_s: float = 0.0
    telemetry_s: float = 0.0
    record_wall_s: float = 0.0
    cpu0: float = field(default_factory=time.process_time)

    def stop(self, reason: str, outcome: Outcome, *, first: bool = False) -> None:
        """End the trial at the loop's next check as ``outcome``, saying ``reason``. An abort is
        never turned into a milder outcome by a stop that comes after it; ``first``: only when
        no stop was asked yet (a cause that follows another is not the trial's)."""
        if self.stop_reason is not None and (first or (self.stop_outcome == "aborted" and outcome != "aborted")):
            return
        self.stop_reason, self.stop_outcome = reason, outcome

    def now(self) -> float:
        """Trial time (the backend's: the simulation's clock, or the hardware's since the start)."""
        return self.backend.trial_time()

    @property
    def dt(self) -> float:
        return self.backend.dt

    def device_failed(self, exc: Exception) -> None:
        """A device failed hard: the safety layer trips, the trial ends aborted, the robot is held
        now (a hold that cannot reach the robot is left to its own timeouts)."""
        self.fault = self.fault or str(exc)
        self.pipeline.safety.trip(self.now(), "device", str(exc))
        self.stop(f"device: {exc}", "aborted", first=True)
        try:
            self.backend.hold()
        except ComanipError as failed:
            if self.on_hold_failed is not None:
                self.on_hold_failed(failed)

    def tick(self) -> tuple[Observation, Command] | None:
        """One tick; the observation and the command as applied (None: a device failed)."""
        backend = self.backend
        try:
            obs = backend.read()
        except ComanipError as exc:
            self.device_failed(exc)
            return None
        clock = self.cpu_clock
        t_ctrl = clock()
        pipeline = self.pipeline
        command = pipeline.tick(obs, self.dt)
        if self.telemetry_estimator is not None:
            self.telemetry_estimator.update(obs)
        t_send = clock()
        self.controller_s += t_send - t_ctrl
        try:
            sent = backend.send(command)
        except ComanipError as exc:
            self.device_failed(exc)
            return None
        t_rec_cpu = clock()
        self.send_s += t_rec_cpu - t_send
        changed = pipeline.applied(obs.t, sent)
        rec = self.recorder
        if rec is not None:
            t_rec = time.perf_counter()
            self._record(rec, obs, sent, changed)
        self.ticks += 1
        events = pipeline.safety.events
        for event in events[self.events_sent :]:
            if self.on_safety_event is not None:
                self.on_safety_event(event)
            if rec is not None:
                rec.record("safety", event.t, (), text=f"{event.rule}: {event.detail} ({event.action})")
        self.events_sent = len(events)
        if pipeline.safety.stopped and self.stopped_at is None:
            self.stopped_at = self.now()
        if rec is not None:
            rec.maybe_flush(self.now())
            self.record_wall_s += time.perf_counter() - t_rec
        self.record_s += clock() - t_rec_cpu
        return obs, sent

    def _record(self, rec: TrialRecorder, obs: Observation, sent: Command, mode_changed: bool) -> None:
        n = self.ticks  # this tick's number in the trial, from 0: the sequence of the loop's own channels
        streams = self.streams
        if streams is not None and n == 0:
            streams.anchor(obs.t)
        for channel, sample in self.backend.samples(obs):  # the devices, at their own rates
            values = sample.values()  # (once: the recorder copies it, the outlets' thread reads it)
            rec.record(channel, sample.t, values, sample.seq)
            if streams is not None:
                streams.sample(channel, sample.t, values)
        if obs.joints is not None:
            rec.record(JointSample.CHANNEL, obs.joints.t, obs.joints.values(), n)  # the tick's number as its seq
        raw = self.pipeline.last_controller_command
        if raw is not None:  # (plain tuples: no array made for three numbers a tick)
            tw = raw.twist
            rec.record("controller_cmd", obs.t, (tw.vx_mps, tw.vy_mps, tw.wz_radps), n)
        tw = sent.twist
        rec.record("base_cmd", obs.t, (tw.vx_mps, tw.vy_mps, tw.wz_radps), n)
        rec.record("base_pose", obs.t, obs.base_pose_world, n)
        if mode_changed:
            rec.record("mode", obs.t, (), text=sent.mode)
            if streams is not None:
                streams.marker("mode", obs.t, sent.mode)
        leader = self.leader
        if leader is not None and n % leader.every == 0:  # the simulated leader's "brain" rate (100 Hz)
            intent = leader.intent()
            rec.record(
                "intent",
                self.now(),
                (
                    float(intent.get("phase", 0.0)),
                    float(intent.get("cue_level", 0.0)),
                    float(bool(intent.get("correcting", False))),
                    float(bool(intent.get("done", False))),
                ),
                text=str(intent.get("task", "")),
                trial_time=True,
            )

    def check_end(self) -> tuple[Outcome, str] | None:
        """How the trial ends now, and why; None while it goes on (the order: see the module)."""
        if self.stop_reason is not None:
            return self.stop_outcome, self.stop_reason
        if self.recorder is not None and self.recorder.error is not None:  # a full disk, a lost drive
            return "aborted", f"the trial file could not be written: {self.recorder.error}"
        if self.leader is not None and self.leader.done:
            return "completed", "leader said done"
        if self.backend.leader_said_done():
            return "completed", "the leader said done (tablet)"
        now = self.now()
        if self.stopped_at is not None and self.backend.has_robot and now - self.stopped_at >= self.stop_grace_s:
            first = self.pipeline.safety.events[0] if self.pipeline.safety.events else None
            return "aborted", f"safety stop: {first.detail}" if first else "safety stop"
        if now >= self.t_end:
            return "timeout", f"no 'done' within {self.t_end:.0f} s"
        return None

    def run(
        self, pacer: DeadlinePacer | None = None, *, between: Callable[[], None] | None = None
    ) -> tuple[Outcome, str]:
        """Tick until the trial ends; its outcome and reason. ``pacer``: real time;
        ``between``: called before every tick (the worker takes its messages there)."""
        if pacer is not None:
            pacer.start()
        while True:
            if between is not None:
                between()
            ended = self.check_end()
            if ended is not None:
                return ended
            if pacer is not None:
                pacer.tick_started()
            self.tick()
            if pacer is not None and self.check_end() is None:
                pacer.wait()

    def cpu_split(self) -> dict[str, float]:
        """The trial's CPU by part: ``controller`` (the follower's controller and the safety
        layer), ``people`` (the simulated humans), ``physics`` (the lab's step without them),
        ``recorder``, ``telemetry``, and ``process`` (the whole process, its threads included:
        the recorder's writer, the channel)."""
        people = float(self.backend.people_s)
        return {
            "process": time.process_time() - self.cpu0,
            "controller": self.controller_s,
            "people": people,
            "physics": max(0.0, self.send_s - people),
            "recorder": self.record_s,
            "telemetry": self.telemetry_s,
        }
