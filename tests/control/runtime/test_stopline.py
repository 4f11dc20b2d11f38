"""The control worker's own E-STOP line (control/runtime/stopline.py): a datagram stops the
robot without the server's command line, and is acknowledged."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from control.runtime import messages as m
from control.runtime.setups import HardwareTrials
from control.runtime.stopline import PressLatch, StopLine
from control.runtime.worker import ControlWorker, LineChannel
from server.supervisor import Supervisor


def test_the_line_delivers_only_estops_with_an_id_and_acknowledges_them() -> None:
    ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    got: list[m.EStop] = []
    arrived = threading.Event()

    def deliver(message: m.EStop) -> None:
        got.append(message)
        arrived.set()

    line = StopLine(theirs, deliver)
    try:
        for junk in (b"not json", m.encode(m.EStop(reason="no id")), m.encode(m.Ping(nonce=1)), b"\xff" * 5000):
            ours.send(junk)
        ours.send(m.encode(m.EStop(reason="pedal", press_id="p1")))
        assert arrived.wait(5.0)
        assert [(e.reason, e.press_id) for e in got] == [("pedal", "p1")]
        assert line.dropped == 4
        line.ack("p1", "running")
        ours.settimeout(5.0)
        ack = m.decode_event(ours.recv(4096))
        assert isinstance(ack, m.EStopAck)
        assert (ack.press_id, ack.state) == ("p1", "running")
    finally:
        line.close()
        ours.close()


def test_the_latch_keeps_each_press_until_it_is_taken_and_until_a_reset_releases_it() -> None:
    latch = PressLatch()
    assert not latch.waiting
    assert latch.take() == []
    latch.press(m.EStop(reason="pedal", press_id="a"))
    latch.press(m.EStop(reason="button", press_id="b"))
    assert latch.waiting
    assert [p.press_id for p in latch.take()] == ["a", "b"]
    assert not latch.waiting
    assert latch.take() == []
    # Taken is not released: the presses bar starts until a reset names them.
    assert latch.unreleased == ["a", "b"]
    assert latch.release(["b", "never pressed"]) == 1
    assert latch.unreleased == ["a"]
    assert latch.release(["a"]) == 1
    assert latch.unreleased == []


class _Hardware:
    """Enough of a hardware backend for the E-STOP: it records each hold."""

    def __init__(self) -> None:
        self.holds = 0

    def hold(self) -> None:
        self.holds += 1

    def disconnect(self) -> None:
        return None


@pytest.fixture
def idle_worker():
    """A control worker whose loop does not run (the test drives it), with its own stop line:
    ``(worker, the listener's end of the line, the server's end of the command line)``."""
    server_end, worker_end = socket.socketpair()
    ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    worker = ControlWorker(LineChannel(worker_end))
    worker.stop_line = StopLine(theirs, worker.on_press)
    ours.settimeout(5.0)
    try:
        yield worker, ours, server_end
    finally:
        worker.stop_line.close()
        for sock in (ours, server_end, worker_end):
            sock.close()


def test_a_simulated_lab_answers_a_press_at_once_even_while_its_loop_is_busy(idle_worker, tmp_path) -> None:
    """The simulated robot moves only in the loop's steps: the press is answered as soon as it
    is latched (here the loop never runs), and the loop acts on it before anything else. A
    start that comes after the press is refused until a reset releases that very press."""
    worker, line, server = idle_worker
    line.send(m.encode(m.EStop(reason="pedal", press_id="p1")))
    ack = m.decode_event(line.recv(4096))
    assert isinstance(ack, m.EStopAck)
    assert ack.press_id == "p1"
    assert worker.presses.waiting  # latched, not yet taken: the loop has not looked
    worker._drain()
    assert not worker.presses.waiting
    worker._configure(m.Configure(controller="evic", out_dir=str(tmp_path)))
    start = m.StartTrial(trial_id="T1", task="translation", direction="left", seed=1)
    worker.handle(start, None)  # refused, and the server is told why in a typed field
    with server.makefile("rb") as replies:
        errors = (e for e in map(m.decode_event, replies) if isinstance(e, m.Error))
        refusal = next(errors)
    assert (refusal.about, refusal.trial_id, refusal.code, refusal.press_ids) == (
        "start_trial",
        "T1",
        "estop_held",
        ["p1"],
    )
    assert "no reset has released it" in refusal.message
    assert worker.run is None
    worker.handle(m.ReleaseEStop(press_ids=["another-press"]), None)
    with pytest.raises(ValueError, match="E-STOP was pressed"):
        worker._start(start)
    worker.handle(m.ReleaseEStop(press_ids=["p1"]), None)
    worker._start(start)
    assert worker.run is not None
    worker.run.backend.disconnect()
    worker.run.recorder.close()


def test_on_hardware_the_press_is_answered_once_the_loop_has_held_the_robot(idle_worker) -> None:
    worker, line, _ = idle_worker
    hardware = _Hardware()
    worker.setup = HardwareTrials(worker.leader_input)
    worker.setup.backend = hardware
    line.send(m.encode(m.EStop(reason="pedal", press_id="h1")))
    deadline = time.monotonic() + 5.0
    while not worker.presses.waiting and time.monotonic() < deadline:
        time.sleep(0.005)
    assert worker.presses.waiting
    line.settimeout(0.2)
    with pytest.raises(TimeoutError):
        line.recv(4096)  # no answer before the robot is held
    assert hardware.holds == 0
    worker._drain()  # the loop's next look
    assert hardware.holds == 1
    line.settimeout(5.0)
    ack = m.decode_event(line.recv(4096))
    assert isinstance(ack, m.EStopAck)
    assert ack.press_id == "h1"


def press(line: socket.socket, reason: str, press_id: str) -> m.EStopAck:
    """One press on a worker's line, and its acknowledgement."""
    line.settimeout(5.0)
    line.send(m.encode(m.EStop(reason=reason, press_id=press_id)))
    ack = m.decode_event(line.recv(4096))
    assert isinstance(ack, m.EStopAck)
    return ack


def test_a_press_on_the_line_stops_a_running_trial_while_the_command_line_is_silent(tmp_path) -> None:
    """The worker acts on the datagram and acknowledges it; nothing goes over the supervisor's
    command socket (the server process could be wedged). A fresh worker gets a fresh line."""
    lines: list[socket.socket] = []
    sup = Supervisor(heartbeat_timeout_s=10.0, on_stop_line=lines.append)
    sup.start()
    try:
        assert len(lines) == 1
        sup.configure(controller="evic", out_dir=str(tmp_path), realtime=True)
        sup.start_trial(trial_id="SL", task="translation", direction="left", seed=1, timeout_s=30.0)
        sup.wait_for(lambda e: isinstance(e, m.TrialStarted), 30.0)
        time.sleep(0.3)
        assert press(lines[0], "pedal", "abc").press_id == "abc"
        event = sup.wait_for(lambda e: isinstance(e, m.SafetyEventMsg), 10.0)
        assert event.rule == "estop"
        ended = sup.wait_for(lambda e: isinstance(e, m.TrialEnded), 10.0)
        assert ended.outcome == "aborted"
        assert "e-stop: pedal" in ended.reason
        # Between trials a press is acknowledged too (on hardware the robot is held at once).
        assert press(lines[0], "again", "def").press_id == "def"
        # A fresh worker after a crash gets a fresh line, handed on as the first was.
        assert sup.last_state is not None
        first = sup.last_state.pid
        sup.kill()
        sup.wait_for(lambda e: isinstance(e, m.State) and e.pid != first, 60.0)
        assert len(lines) == 2
        assert press(lines[1], "after the crash", "x").press_id == "x"
    finally:
        sup.shutdown()
