"""The worker's command channel cannot be made deaf: an integer of 5,000 digits, JSON
nested 1,200 deep or a line of 5 MB each killed its reader thread, after which it ignored stop
and E-STOP and outlived its server. Each is now an error reply, and the E-STOP still works."""

from __future__ import annotations

import io
import socket
import time

import pytest

from control.runtime import messages as m
from control.runtime.messages import read_lines
from control.runtime.worker import ControlWorker, LineChannel
from server.supervisor import Supervisor

POISON = [
    (b'{"type": "ping", "v": 1, "nonce": ' + b"9" * 5000 + b"}\n", "malformed message"),
    (b'{"type": "ping", "v": 1, "x": ' + b"[" * 1200 + b"]" * 1200 + b"}\n", "nested too deeply"),
    (b'{"type": "estop", "v": 1, "reason": "' + b"r" * (m.MAX_MESSAGE_BYTES + 10) + b'"}\n', "message too long"),
    (b"\xff\xfe\x00garbage\n", "not JSON"),
]


def test_poisoned_lines_are_answered_with_errors_and_the_estop_still_stops_a_trial(
    supervisor: Supervisor, tmp_path
) -> None:
    for line, fragment in POISON:
        supervisor.send_raw(line)
        error = supervisor.wait_for(lambda e: isinstance(e, m.Error), 10.0)
        assert fragment in error.message
        assert supervisor.ping() < 2.0  # the reader lives on
    state = supervisor.configure(controller="admittance", out_dir=str(tmp_path), realtime=True, viser=False)
    assert state.state == "configured"
    supervisor.start_trial(trial_id="poisoned", task="translation", direction="left", seed=1)
    supervisor.wait_for(lambda e: isinstance(e, m.TrialStarted), 30.0)
    supervisor.send_raw(POISON[1][0])  # mid-trial too
    supervisor.estop("after poison")
    ended = supervisor.wait_for(lambda e: isinstance(e, m.TrialEnded), 30.0)
    assert ended.outcome == "aborted"
    assert "after poison" in ended.reason


def test_a_long_line_is_skipped_to_its_end_in_bounded_memory() -> None:
    stream = io.BytesIO(b"a" * 50 + b"\n" + b"b" * 1000 + b"\nnext\n")
    out = list(read_lines(stream, limit=100))
    assert out[0] == b"a" * 50 + b"\n"
    assert isinstance(out[1], m.ProtocolError)
    assert "over 100 bytes" in str(out[1])
    assert out[2] == b"next\n"


def test_a_reader_that_fails_closes_the_channel_and_says_why(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(stream, limit=0):
        raise MemoryError("no room")
        yield b""  # pragma: no cover

    monkeypatch.setattr(m, "read_lines", broken)
    ours, theirs = socket.socketpair()
    try:
        channel = LineChannel(theirs)
        assert channel.closed.wait(2.0)
        assert channel.failure == "the command reader failed: MemoryError: no room"
        worker = ControlWorker(channel)
        assert worker.server_gone()
    finally:
        ours.close()
        theirs.close()


def test_a_worker_whose_server_process_is_gone_sees_it() -> None:
    ours, theirs = socket.socketpair()
    try:
        worker = ControlWorker(LineChannel(theirs))
        assert not worker.server_gone()
        worker.parent_pid = -1  # as after re-parenting: the server that started it has exited
        worker._parent_checked = 0.0
        assert worker.server_gone()
        assert worker.channel.failure == "the server process is gone"
        worker.serve()  # returns at once: no trial, no server
    finally:
        ours.close()
        theirs.close()


def test_a_worker_stops_its_trial_when_its_server_dies(tmp_path) -> None:
    """A real orphan: the server (here: a supervisor in a child process) is SIGKILLed mid-trial;
    the worker ends within a second or two, its trial file readable."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    pids = ctx.Queue()
    server = ctx.Process(target=_server_with_a_trial, args=(str(tmp_path), pids))
    server.start()
    worker_pid = pids.get(timeout=60)
    server.kill()
    server.join(5)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and _alive(worker_pid):
        time.sleep(0.05)
    assert not _alive(worker_pid), "the worker outlived its server"
    files = list(tmp_path.glob("*.arrows"))
    assert files
    from control.runtime.recorder import load_trial

    assert load_trial(str(files[0])).counts()["ft_left"] > 0


def _server_with_a_trial(out_dir: str, pids) -> None:
    sup = Supervisor(heartbeat_timeout_s=10.0)
    sup.start()
    sup.configure(controller="admittance", out_dir=out_dir, realtime=True, viser=False)
    sup.start_trial(trial_id="orphan", task="translation", direction="left", seed=1)
    sup.wait_for(lambda e: isinstance(e, m.TrialStarted), 30.0)
    time.sleep(0.5)
    assert sup.process is not None
    pids.put(sup.process.pid)
    time.sleep(60)


def _alive(pid: int) -> bool:
    import os

    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not yet reaped by its new parent) is gone too
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] != "Z"
    except OSError:
        return False


def test_an_unwritable_out_dir_is_an_error_answer_not_the_workers_death(supervisor: Supervisor, tmp_path) -> None:
    """An unwritable ``out_dir`` killed the worker (exit 2), and ``run-trial --out /proc/nope``
    then waited for a trial that never came."""
    pid = supervisor.last_state.pid if supervisor.last_state else None
    state = supervisor.configure(controller="evic", out_dir="/proc/nope")
    assert isinstance(state, m.Error)
    assert "out_dir /proc/nope: the trial files cannot be written there" in state.message
    assert state.about == "configure"
    assert supervisor.ping() < 5.0
    assert supervisor.crashes == []
    assert supervisor.last_state is not None
    assert supervisor.last_state.pid == pid
    assert supervisor.configure(controller="evic", out_dir=str(tmp_path)).state == "configured"


def test_run_trial_with_an_unwritable_out_dir_fails_at_once_naming_it(capsys: pytest.CaptureFixture[str]) -> None:
    from server.cli import main

    assert (
        main(
            [
                "run-trial",
                "--task",
                "translation",
                "--direction",
                "left",
                "--seed",
                "1",
                "--out",
                "/proc/nope",
                "--json",
            ]
        )
        != 0
    )
    assert "out_dir /proc/nope: the trial files cannot be written there" in capsys.readouterr().err


def test_a_starved_loop_is_left_alone_and_a_hung_one_is_told_from_it() -> None:
    """The supervisor's verdict, on its own clock: heartbeats (sent from the worker's own
    thread) whose loop moves on, however slowly, are a live worker; heartbeats whose loop stands
    still past progress_timeout_s are a hung loop; nothing at all past heartbeat_timeout_s is a
    process that stopped answering."""
    sup = Supervisor(heartbeat_timeout_s=5.0, progress_timeout_s=60.0, restart=False)
    now = [1000.0]
    sup.clock = lambda: now[0]
    sup.last_seen = sup.last_progress = now[0]
    assert sup.hung(1004.0) is None
    assert sup.hung(1006.0) == "control process stopped answering for 5 s"

    def beats(seconds: float, every_pass_s: float | None) -> None:
        """Heartbeats every half second for ``seconds``; the loop moves on once every
        ``every_pass_s`` (None: never)."""
        passes = sup.loop_iterations or 0
        for k in range(1, round(seconds / 0.5) + 1):
            now[0] += 0.5
            if every_pass_s is not None and (k * 0.5) % every_pass_s == 0:
                passes += 1
            sup.last_seen = now[0]  # what the reader does with any message
            sup._on(m.Heartbeat(loop_iterations=passes))
            assert sup.hung(now[0]) is None or every_pass_s is None, now[0]

    beats(300.0, 20.0)  # a starved loop: a pass every 20 s for 5 minutes, never killed
    assert sup.hung(now[0]) is None
    beats(59.0, None)  # then it hangs: the heartbeat goes on, the loop does not
    assert sup.hung(now[0]) is None  # not yet: 59 s
    beats(2.0, None)
    assert sup.hung(now[0]) == "control process's loop made no progress for 60 s (its heartbeat still came)"


def test_the_worker_process_beats_with_its_loops_progress(supervisor: Supervisor) -> None:
    deadline = time.monotonic() + 30.0
    seen: list[int] = []
    while time.monotonic() < deadline and len(set(seen)) < 2:
        if supervisor.loop_iterations is not None:
            seen.append(supervisor.loop_iterations)
        time.sleep(0.1)
    assert len(set(seen)) >= 2, seen  # heartbeats came, and the idle loop moved on between them
    assert supervisor.hung(time.monotonic()) is None
