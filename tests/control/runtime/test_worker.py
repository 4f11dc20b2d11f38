"""The control worker through the supervisor: real processes, real sockets."""

import time

import pytest

from control.runtime import messages as m
from control.runtime.recorder import load_trial
from server.supervisor import Supervisor
from tests.control.runtime.fakes import FakeBackend


def test_worker_answers_ping_and_rejects_bad_messages_without_stopping(supervisor):
    assert supervisor.ping() < 1.0
    supervisor.send_raw(b"this is not json\n")
    error = supervisor.wait_for(lambda e: isinstance(e, m.Error), 5.0)
    assert "not JSON" in error.message
    supervisor.send_raw(b'{"type": "ping", "v": 99}\n')
    error = supervisor.wait_for(lambda e: isinstance(e, m.Error), 5.0)
    assert "unsupported protocol version 99" in error.message
    supervisor.start_trial(trial_id="early", task="translation", direction="left", seed=1)
    error = supervisor.wait_for(lambda e: isinstance(e, m.Error), 5.0)
    assert "configure" in error.message
    assert supervisor.ping() < 1.0


def test_a_trial_runs_end_to_end_and_its_file_matches_the_report(supervisor, tmp_path):
    state = supervisor.configure(controller="evic", out_dir=str(tmp_path))
    assert state.state == "configured"
    supervisor.start_trial(trial_id="T1", task="translation", direction="right", seed=1)
    ended = supervisor.wait_for(lambda e: isinstance(e, m.TrialEnded), 120.0)
    assert ended.outcome == "completed"
    trial = load_trial(ended.path)
    counts = trial.counts()
    for channel in ("ft_left", "ft_right", "mocap", "joints", "base_cmd"):
        assert counts[channel] == ended.samples[channel]
    assert counts["mocap"] == pytest.approx(2 * counts["ft_left"], abs=2)
    assert counts["base_cmd"] == pytest.approx(5 * counts["ft_left"], abs=6)


def test_the_simulated_leader_runs_the_competency_task_with_the_reading_it_was_given(supervisor, tmp_path):
    """StartTrial's ``instructions`` (how the simulated leader reads the partner's operating
    instructions) reach the leader in the control process and are recorded with the trial."""
    reading = {
        "translation": {"roll": "held", "push": "held", "strength": 1.0, "lag": "wait"},
        "rotation": {"roll": "held", "push": "none", "strength": 1.0, "lag": "go_on"},
    }
    supervisor.configure(controller="evic", out_dir=str(tmp_path))
    supervisor.start_trial(
        trial_id="C1", task="competency", direction="left", seed=2, instructions=reading, timeout_s=25.0
    )
    ended = supervisor.wait_for(lambda e: isinstance(e, m.TrialEnded), 120.0)
    assert ended.outcome in ("completed", "timeout")
    assert load_trial(ended.path).metadata["instructions"] == reading
    supervisor.start_trial(
        trial_id="C2", task="translation", direction="left", seed=2, instructions={"translation": {"roll": "firmly"}}
    )
    error = supervisor.wait_for(lambda e: isinstance(e, (m.Error, m.TrialEnded)), 30.0)
    assert isinstance(error, m.Error)
    assert "unknown roll 'firmly'" in error.message


def test_sigkill_mid_trial_leaves_a_readable_file_and_the_supervisor_reports_and_restarts(tmp_path):
    sup = Supervisor(heartbeat_timeout_s=10.0)
    sup.start()
    try:
        assert sup.last_state is not None
        first_pid = sup.last_state.pid
        sup.configure(controller="evic", out_dir=str(tmp_path), realtime=True, flush_interval_s=0.25)
        sup.start_trial(trial_id="K1", task="rotation", direction="ccw", seed=2, timeout_s=30.0)
        sup.wait_for(lambda e: isinstance(e, m.TrialStarted), 30.0)
        time.sleep(2.0)
        sup.kill()
        ended = sup.wait_for(lambda e: isinstance(e, m.TrialEnded), 30.0)
        assert ended.outcome == "aborted"
        assert "exited unexpectedly" in ended.reason
        assert ended.checksum is not None
        trial = load_trial(ended.path)
        counts = trial.counts()
        last_t = trial.channels["base_cmd"]["t"][-1]
        # Everything up to the last flush is there, and consistent with the simulated time.
        assert 1.0 < last_t < 2.5
        assert counts["ft_left"] == pytest.approx(100 * last_t, abs=3)
        assert counts["mocap"] == pytest.approx(200 * last_t, abs=3)
        assert counts["base_cmd"] == pytest.approx(500 * last_t, abs=3)
        # A fresh worker took over and was configured as before.
        sup.wait_for(lambda e: isinstance(e, m.State) and e.pid != first_pid and e.state == "configured", 60.0)
        assert sup.ping() < 1.0
        assert len(sup.crashes) == 1
    finally:
        sup.shutdown()


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGHUP"])
def test_sigterm_or_sighup_mid_trial_ends_it_as_a_stop_with_the_reason_and_the_worker_exits(tmp_path, sig):
    """``systemctl stop``, ``kill`` and a closed terminal: the trial ends at the next tick, as on
    the operator's stop (on hardware: the arms held, the base at zero), then the process exits."""
    import signal

    sup = Supervisor(heartbeat_timeout_s=10.0)
    sup.start()
    try:
        sup.configure(controller="evic", out_dir=str(tmp_path), realtime=True)
        sup.start_trial(trial_id="S1", task="translation", direction="left", seed=2, timeout_s=30.0)
        sup.wait_for(lambda e: isinstance(e, m.TrialStarted), 30.0)
        time.sleep(0.5)
        proc = sup.process
        assert proc is not None
        proc.send_signal(getattr(signal, sig))
        ended = sup.wait_for(lambda e: isinstance(e, m.TrialEnded), 30.0)
        assert proc.wait(timeout=10) == 0
        assert ended.outcome == "stopped"
        assert ended.reason == f"the control process was told to stop ({sig})"
        assert load_trial(ended.path).counts()["base_cmd"] > 0  # the file closed whole
    finally:
        sup.shutdown()


def test_telemetry_arrives_at_the_configured_rate_in_real_time(supervisor, tmp_path):
    supervisor.configure(controller="nnpc", out_dir=str(tmp_path), realtime=True, telemetry_hz=20.0)
    supervisor.start_trial(trial_id="TEL", task="translation", direction="left", seed=5, timeout_s=3.0)
    supervisor.wait_for(lambda e: isinstance(e, m.TrialStarted), 30.0)
    stamps = []
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        event = supervisor.wait_for(lambda e: isinstance(e, (m.Telemetry, m.TrialEnded)), 5.0)
        if isinstance(event, m.TrialEnded):
            break
        stamps.append(time.monotonic())
    rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    assert rate == pytest.approx(20.0, rel=0.25)
    supervisor.stop_trial()
    ended = supervisor.wait_for(lambda e: isinstance(e, m.TrialEnded), 30.0)
    assert ended.outcome in ("stopped", "timeout")


def test_estop_ends_a_running_trial_as_aborted(supervisor, tmp_path):
    supervisor.configure(controller="evic", out_dir=str(tmp_path), realtime=True)
    supervisor.start_trial(trial_id="ES", task="translation", direction="left", seed=1)
    supervisor.wait_for(lambda e: isinstance(e, m.TrialStarted), 30.0)
    time.sleep(0.5)
    supervisor.estop("test")
    event = supervisor.wait_for(lambda e: isinstance(e, m.SafetyEventMsg), 10.0)
    assert event.rule == "estop"
    ended = supervisor.wait_for(lambda e: isinstance(e, m.TrialEnded), 10.0)
    assert ended.outcome == "aborted"
    assert "e-stop" in ended.reason


@pytest.mark.parametrize("sighted", [False, True])
def test_a_human_human_dyad_runs_in_the_worker_and_its_file_has_the_leaders_wrench(supervisor, tmp_path, sighted):
    from control.trial import run_sim_trial
    from server.analysis.metrics import trial_metrics
    from server.analysis.series import from_trial_file

    # A dyad whose trial the analysis can measure (the people model decides which seeds those
    # are; a dyad that says "done" on a board still creeping has no completion time).
    for seed in range(4, 12):
        same = run_sim_trial("rotation", "ccw", seed=seed, sighted=sighted)
        if same.status == "completed" and same.completion_time_s is not None:
            break
    else:
        raise AssertionError("no measurable dyad among seeds 4-11")
    supervisor.configure(controller="evic", out_dir=str(tmp_path))
    supervisor.start_trial(
        trial_id=f"D{int(sighted)}", task="rotation", direction="ccw", seed=seed, follower="human", sighted=sighted
    )
    ended = supervisor.wait_for(lambda e: isinstance(e, m.TrialEnded), 120.0)
    assert ended.outcome == "completed", ended.reason
    assert ended.result["controller"] == "human"
    trial = load_trial(ended.path)
    assert trial.metadata["follower"] == ("human-sighted" if sighted else "human-blind")
    assert "joints" not in trial.channels  # no robot
    assert set(trial.metadata["sensor_points_b"]) == {"left", "right"}
    assert trial.metadata["sensor_points_b"]["left"][0] < 0  # the leader's handles, at the -X end
    # the same dyad as the lab's own trial runner (same seed): the same outcome
    assert ended.result["done_time_s"] == pytest.approx(same.done_time_s)
    metrics = trial_metrics(from_trial_file(ended.path))
    assert metrics["completion_time_s"] == pytest.approx(same.completion_time_s, abs=0.05)
    assert metrics["avg_torque"] is not None


class _Clock:
    """The pacing's clock in a test: time passes only when told (a tick's work, a stall) or
    when the loop sleeps to its deadline."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t

    def sleep_until(self, deadline: float) -> None:
        self.t = max(self.t, deadline)


def _paced_worker(budget: int = 25):
    """A worker whose loop timing alone is under test: a 2 ms run and the hardware's rules, on
    a clock of the test's (the outcome cannot depend on how busy the machine is)."""
    import socket
    from types import SimpleNamespace

    from control.runtime.worker import ControlWorker, LineChannel

    ours, theirs = socket.socketpair()
    worker = ControlWorker(LineChannel(ours))
    clock = _Clock()
    worker.pace_clock, worker.pace_sleep = clock, clock.sleep_until
    trips: list[tuple[str, str]] = []
    safety = SimpleNamespace(trip=lambda t, rule, detail: trips.append((rule, detail)))
    worker.config = m.Configure(
        backend="hardware", controller="passive", hardware_config="unused.toml", miss_budget_per_s=budget
    )
    worker.run = SimpleNamespace(dt=0.002, now=clock, pipeline=SimpleNamespace(safety=safety))  # type: ignore[assignment]
    pacer = worker._pacer()
    assert pacer is not None
    return worker, pacer, trips, clock, (ours, theirs)


def test_one_stall_of_the_machine_is_one_deadline_miss_and_the_schedule_re_anchors():
    worker, pacer, trips, clock, socks = _paced_worker()
    try:
        for k in range(60):
            clock.t += 0.0005  # the tick's own work
            if k == 20:
                clock.t += 0.018  # one 18 ms pause (a busy machine), nine periods long
            pacer.wait()
        # Counted once; the ticks after it were not run back to back to catch up (they were
        # counted as nine misses before, so three such pauses in a second stopped a trial).
        assert worker.deadline_misses == 1
        assert trips == []
    finally:
        for s in socks:
            s.close()


def test_a_loop_that_cannot_keep_2_ms_is_stopped_by_the_deadline_budget_within_a_tenth_of_a_second():
    worker, pacer, trips, clock, socks = _paced_worker(budget=25)
    try:
        start = clock()
        while not trips and clock() - start < 1.0:
            clock.t += 0.0026  # every tick takes longer than its period
            pacer.wait()
        assert trips, "the budget never stopped the loop"
        assert trips[0][0] == "deadline_budget", trips
        assert "26 deadline misses in 1 s (budget 25)" in trips[0][1]
        assert worker.deadline_misses == 26  # one a tick: the budget is met in 26 ticks (~0.07 s)
        assert clock() - start < 0.1
    finally:
        for s in socks:
            s.close()


def test_a_trial_that_runs_slower_than_real_time_says_so_with_its_deadline_misses():
    """Its result carries the trial's own time over the wall's (on the pacing's clock: the test's)
    and the ticks that started late; the console's card and the metrics export show them."""
    worker, pacer, trips, clock, socks = _paced_worker(budget=100_000)
    try:
        worker._wall_t0 = clock()
        ticks = 500
        for _ in range(ticks):
            clock.t += 0.0025  # every tick takes 2.5 ms of a 2 ms period: 0.8x real time
            pacer.wait()
        timing = worker._timing(ticks * 0.002)
        assert timing["realtime"] is True  # the hardware backend is always paced
        assert timing["wall_time_s"] == pytest.approx(ticks * 0.0025, rel=1e-6)
        assert timing["real_time_factor"] == pytest.approx(0.8, rel=1e-3)
        assert timing["deadline_misses"] == worker.deadline_misses > 0
        assert trips == []
    finally:
        for s in socks:
            s.close()


def test_a_trial_file_that_cannot_be_written_aborts_the_trial_and_the_worker_lives_on(tmp_path):
    """A full disk (here: a 64-block file size limit on the worker, whose writes then fail as on
    a full disk) used to kill the worker when it closed the file, and the supervisor's watchdog
    with it. Now the trial ends aborted with the reason and the next trial can start."""
    import os
    import sys

    wrapper = tmp_path / "python-with-a-small-disk"
    wrapper.write_text(f"#!/bin/sh\ntrap '' XFSZ\nulimit -f 64\nexec {sys.executable} \"$@\"\n")
    os.chmod(wrapper, 0o755)
    sup = Supervisor(heartbeat_timeout_s=10.0, python=str(wrapper))
    sup.start()
    try:
        sup.configure(controller="evic", out_dir=str(tmp_path / "trials"))
        for trial_id in ("F1", "F2"):
            sup.start_trial(trial_id=trial_id, task="translation", direction="left", seed=1, timeout_s=20.0)
            ended = sup.wait_for(lambda e: isinstance(e, m.TrialEnded), 120.0)
            assert ended.trial_id == trial_id
            assert ended.outcome == "aborted"
            assert "could not be written" in ended.reason
        assert sup.crashes == []  # the worker never died
        assert sup.ping() < 5.0
    finally:
        sup.shutdown()


def test_how_a_trial_ends_is_typed_where_the_stop_is_asked_and_an_abort_is_never_softened(tmp_path):
    """The outcome comes with the stop (TrialRun.stop), not from its reason's words: an E-STOP
    aborts; an operator's stop that comes after it does not turn it into "stopped"; a lost
    server connection aborts as a lost server process does; the first device fault's reason
    stays the trial's."""
    import socket

    from control.runtime.worker import ControlWorker, LineChannel

    server_end, worker_end = socket.socketpair()
    worker = ControlWorker(LineChannel(worker_end))
    try:
        worker._configure(m.Configure(controller="evic", out_dir=str(tmp_path)))

        def start(trial_id: str):
            worker._start(m.StartTrial(trial_id=trial_id, task="translation", direction="left", seed=1))
            assert worker.run is not None
            return worker.run

        start("A")
        worker.handle(m.StopTrial(reason="operator", completed=True), None)
        assert worker._check_end() == ("completed", "operator")
        worker.handle(m.EStop(reason="pedal"), None)
        worker.handle(m.StopTrial(reason="operator"), None)
        assert worker._check_end() == ("aborted", "e-stop: pedal")
        worker._finish("aborted", "e-stop: pedal")
        assert worker.run is None

        run = start("B")
        run.stop("device: the left F/T sensor is silent", "aborted", first=True)
        run.stop("device: rosbridge is gone", "aborted", first=True)
        worker.stop_signal("SIGTERM")
        assert worker._check_end() == ("aborted", "device: the left F/T sensor is silent")
        worker._finish("aborted", "device: the left F/T sensor is silent")

        worker.shutdown = False
        start("C")
        worker.handle(m.StopTrial(reason="operator"), None)
        assert worker._check_end() == ("stopped", "operator")
        # The server's end goes: the loop finds it at its next turn and aborts the trial.
        ended: list[tuple[str, str]] = []
        finish = worker._finish

        def finish_and_note(outcome: m.Outcome, reason: str) -> None:
            ended.append((outcome, reason))
            finish(outcome, reason)

        worker._finish = finish_and_note  # type: ignore[method-assign]
        server_end.close()
        assert worker.channel.closed.wait(5.0)  # the worker's reader has seen it
        worker.serve()
        assert ended == [("aborted", "server connection lost")]
    finally:
        server_end.close()
        worker_end.close()


def test_the_loop_runs_a_trial_on_any_backend_through_the_contract_alone(tmp_path):
    """The worker's loop asks a backend nothing beyond the contract: a fake one runs a trial,
    an E-STOP holds it at once (not at the next tick), and its end holds, ends and records."""
    import socket

    from control.runtime.worker import ControlWorker, LineChannel
    from control.tasks import make_task

    server_end, worker_end = socket.socketpair()
    worker = ControlWorker(LineChannel(worker_end))
    try:
        worker._configure(m.Configure(controller="passive", out_dir=str(tmp_path)))
        backend = FakeBackend()
        spec = m.StartTrial(trial_id="FAKE", task="translation", direction="left", seed=1, timeout_s=1.0)
        worker._open_run(spec, make_task("translation", "left", timeout_s=1.0), backend, "passive", None, {})
        for _ in range(10):
            worker.tick()
        assert len(backend.sent) == 10
        worker.handle(m.EStop(reason="pedal"), None)
        assert backend.holds == 1  # at once, before the next tick
        worker.tick()
        assert backend.sent[-1].stop == "estop"
        ended = worker._check_end()
        assert ended == ("aborted", "e-stop: pedal")
        worker._finish(*ended)
        assert backend.holds == 2
        assert backend.ended
        trial = load_trial(tmp_path / "FAKE.arrows")
        assert trial.counts()["mocap"] == 11
        assert trial.metadata["sensor_points_b"]["left"] == [1.0, 0.2, 0.0]
        assert [text for _, text in trial.texts["mode"]][-1] == "end:aborted"
    finally:
        server_end.close()
        worker_end.close()


def test_the_controller_runs_with_the_parameters_it_was_configured_with_and_the_file_says_so(tmp_path):
    """A study's parameters reach the controller (Configure.controller_params) and the trial
    file's metadata; a wrong one is refused at configuration, before any trial."""
    import socket

    from control.runtime.worker import ControlWorker, LineChannel
    from control.tasks import make_task

    server_end, worker_end = socket.socketpair()
    worker = ControlWorker(LineChannel(worker_end))
    try:
        with pytest.raises(ValueError, match="unknown parameter 'tau_z'"):
            worker._configure(m.Configure(controller="evic", controller_params={"tau_z": 2.5}, out_dir=str(tmp_path)))
        worker._configure(
            m.Configure(controller="evic", controller_params={"tau_z_threshold_nm": 2.5}, out_dir=str(tmp_path))
        )
        spec = m.StartTrial(trial_id="TUNED", task="translation", direction="left", seed=1, timeout_s=0.02)
        worker._open_run(spec, make_task("translation", "left", timeout_s=0.02), FakeBackend(), "evic", None, {})
        assert worker.run is not None
        assert worker.run.pipeline.controller.config.tau_z_threshold_nm == 2.5  # type: ignore[attr-defined]
        worker.serve_until_idle()
        assert load_trial(tmp_path / "TUNED.arrows").metadata["controller_params"] == {"tau_z_threshold_nm": 2.5}
    finally:
        server_end.close()
        worker_end.close()


def test_the_robot_kept_across_trials_is_held_between_them_and_released_when_the_worker_is_set_up_for_sim(tmp_path):
    """The configured backend kind's setup (control/runtime/setups.py): the hardware's robot is
    kept across trials and held on an E-STOP between them; configured for the simulated lab, the
    worker releases it (a zero twist, the devices let go) and has no robot to hold."""
    import socket

    from control.runtime.setups import HardwareTrials, SimulatedTrials
    from control.runtime.worker import ControlWorker, LineChannel

    server_end, worker_end = socket.socketpair()
    worker = ControlWorker(LineChannel(worker_end))
    try:
        assert isinstance(worker.setup, SimulatedTrials)
        assert worker.setup.session is None
        robot = FakeBackend()
        worker.setup = HardwareTrials(worker.leader_input)
        worker.setup.backend = robot
        worker.handle(m.EStop(reason="pedal"), None)
        assert robot.holds == 1  # no trial: the robot held all the same
        worker._configure(m.Configure(controller="passive", out_dir=str(tmp_path)))
        assert isinstance(worker.setup, SimulatedTrials)
        assert robot.disconnects == 1
        worker.handle(m.EStop(reason="pedal"), None)
        assert robot.holds == 1  # released: no longer the worker's to hold
    finally:
        server_end.close()
        worker_end.close()
