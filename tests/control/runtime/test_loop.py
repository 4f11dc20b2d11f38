"""The one trial loop (control/runtime/loop.py), on a backend of the tests' own: what a tick does,
how a trial ends, and the real-time pacing on an injected clock."""

from pathlib import Path
from typing import Any

import pytest

from control.controllers import make_controller
from control.errors import ComanipError
from control.pipeline import FollowerPipeline
from control.runtime.loop import SAFETY_STOP_GRACE_S, DeadlinePacer, TrialLoop
from control.runtime.recorder import TrialRecorder, load_trial
from control.safety import SafetyLayer
from control.types import Command, Observation
from tests.control.runtime.fakes import FakeBackend


class _Leader:
    """A simulated leader's surface as the loop sees it: done after ``done_after`` ticks' time."""

    every = 5

    def __init__(self, done_after_s: float) -> None:
        self.done_after_s = done_after_s
        self.backend: FakeBackend | None = None

    @property
    def done(self) -> bool:
        return self.backend is not None and self.backend.t >= self.done_after_s

    def intent(self) -> dict[str, Any]:
        return {"task": "left_translation", "phase": 0.5, "cue_level": 0.0, "correcting": False, "done": self.done}


class _DryRun(FakeBackend):
    """Applies every command under a mode of its own (as the hardware's dry run does)."""

    def send(self, command: Command) -> Command:
        super().send(command)
        return Command(mode=f"applied:{command.mode}")


class _Failing(FakeBackend):
    """Its reads fail from ``fail_at_s`` on; ``hold_fails``: so does the hold."""

    def __init__(self, fail_at_s: float, hold_fails: bool = False) -> None:
        super().__init__()
        self.fail_at_s, self.hold_fails = fail_at_s, hold_fails

    def read(self) -> Observation:
        if self.t >= self.fail_at_s:
            raise ComanipError("rosbridge: connection lost")
        return super().read()

    def hold(self) -> None:
        super().hold()
        if self.hold_fails:
            raise ComanipError("rosbridge: not connected")


def _pipeline() -> FollowerPipeline:
    pipeline = FollowerPipeline(make_controller("passive"), SafetyLayer())
    pipeline.reset()
    return pipeline


def test_a_trial_runs_to_the_leaders_done_and_records_what_was_applied(tmp_path: Path) -> None:
    backend = _DryRun()
    leader = _Leader(done_after_s=0.1)
    leader.backend = backend
    recorder = TrialRecorder(tmp_path / "t.arrows", {"trial_id": "t"})
    loop = TrialLoop(backend=backend, pipeline=_pipeline(), leader=leader, t_end=1.0, recorder=recorder)
    assert loop.run() == ("completed", "leader said done")
    recorder.close()
    assert loop.ticks == len(backend.sent) == 50
    # The mode timeline is of the commands as the backend applied them, not as decided.
    assert loop.pipeline.mode_timeline == [(0.0, "applied:passive")]
    trial = load_trial(tmp_path / "t.arrows")
    counts = trial.counts()
    assert counts["mocap"] == counts["base_cmd"] == counts["controller_cmd"] == 50
    assert counts["intent"] == 10  # at the leader's brain rate, one tick in five
    assert [text for _, text in trial.texts["mode"]] == ["applied:passive"]
    assert trial.channels["base_cmd"]["seq"][0] == 0  # the trial's own tick numbers, from 0


def test_the_end_comes_in_its_order_and_an_abort_is_never_softened() -> None:
    backend = FakeBackend()
    leader = _Leader(done_after_s=0.05)
    leader.backend = backend
    loop = TrialLoop(backend=backend, pipeline=_pipeline(), leader=leader, t_end=1.0)
    loop.tick()
    assert loop.check_end() is None
    loop.stop("e-stop: pedal", "aborted")
    loop.stop("operator", "completed")  # after an abort: it stays an abort
    backend.t = 0.5  # the leader is done too, and the stop asked first is what ends it
    assert loop.check_end() == ("aborted", "e-stop: pedal")
    timed = TrialLoop(backend=FakeBackend(), pipeline=_pipeline(), t_end=0.01)
    assert timed.run() == ("timeout", "no 'done' within 0 s")
    assert timed.ticks == 5


def test_a_device_that_fails_holds_the_robot_at_once_and_ends_the_trial_aborted() -> None:
    backend = _Failing(fail_at_s=0.02)
    loop = TrialLoop(backend=backend, pipeline=_pipeline(), t_end=1.0)
    outcome, reason = loop.run()
    assert (outcome, reason) == ("aborted", "device: rosbridge: connection lost")
    assert loop.fault == "rosbridge: connection lost"
    assert backend.holds == 1
    assert loop.pipeline.safety.events[0].rule == "device"
    assert loop.ticks == 10


def test_a_hold_that_cannot_reach_the_robot_is_reported() -> None:
    backend = _Failing(fail_at_s=0.0, hold_fails=True)
    failed: list[str] = []
    loop = TrialLoop(
        backend=backend, pipeline=_pipeline(), t_end=1.0, on_hold_failed=lambda exc: failed.append(str(exc))
    )
    assert loop.run()[0] == "aborted"
    assert failed == ["rosbridge: not connected"]


@pytest.mark.parametrize("has_robot", [True, False])
def test_a_safety_stop_ends_the_trial_after_its_grace_unless_no_robot_is_there(has_robot: bool) -> None:
    backend = FakeBackend()
    backend.has_robot = has_robot
    events: list[str] = []
    loop = TrialLoop(
        backend=backend,
        pipeline=_pipeline(),
        t_end=2.0 * SAFETY_STOP_GRACE_S,
        on_safety_event=lambda e: events.append(e.rule),
    )
    for _ in range(5):
        loop.tick()
    loop.pipeline.safety.trip(backend.t, "wrench_limit", "left wrist 30 N m")
    outcome, reason = loop.run()
    assert events == ["wrench_limit"]  # told once, as it happened
    if has_robot:
        assert (outcome, reason) == ("aborted", "safety stop: left wrist 30 N m")
        assert loop.stopped_at is not None
        assert backend.t == pytest.approx(loop.stopped_at + SAFETY_STOP_GRACE_S, abs=backend.dt)
    else:  # a human-human dyad: there is no robot to stop, and the people carry on
        assert outcome == "timeout"


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, deadline: float) -> None:
        self.t = max(self.t, deadline)


def test_the_pacer_counts_a_stall_once_within_its_tolerance_and_keeps_the_longest_gap() -> None:
    clock = _Clock()
    misses: list[float] = []
    pacer = DeadlinePacer(
        0.002, tolerance_s=0.001, clock=clock, sleep=clock.sleep, on_miss=lambda late, now: misses.append(late)
    )
    pacer.start()
    for k in range(40):
        pacer.tick_started()
        clock.t += 0.0005
        if k == 10:
            clock.t += 0.0017  # the tick ends 0.2 ms past its deadline: within the tolerance
        if k == 20:
            clock.t += 0.010  # a 10 ms stall: one miss, and the schedule re-anchors
        pacer.wait()
    assert pacer.misses == len(misses) == 1
    assert misses[0] == pytest.approx(0.0085, abs=1e-9)
    assert pacer.longest_gap_s == pytest.approx(0.0105, abs=1e-9)


class _Tablet(FakeBackend):
    """Its leader says done on a device of the backend's (as the hardware's tablet) at 0.05 s."""

    def leader_said_done(self) -> bool:
        return self.t >= 0.05


def test_a_leaders_done_that_the_backend_heard_ends_the_trial_completed() -> None:
    loop = TrialLoop(backend=_Tablet(), pipeline=_pipeline(), t_end=1.0)
    assert loop.run() == ("completed", "the leader said done (tablet)")
    assert loop.ticks == 25
