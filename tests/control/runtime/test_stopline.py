"""The control worker's own E-STOP line (control/runtime/stopline.py): a datagram stops the
robot without the server's command line, and is acknowledged."""

from __future__ import annotations

import socket
import threading
import time

from control.runtime import messages as m
from control.runtime.stopline import StopLine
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
