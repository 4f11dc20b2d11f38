"""The safety monitor: its decisions on an injected clock, and its heartbeat over real UDP with a
fake robot (the monitor process against the SITL lab: tests/control/test_sitl.py)."""

from __future__ import annotations

import contextlib
import itertools
import math
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest

from control.backends.hardware.backend import hardware_config
from control.backends.hardware.netft import DeviceError
from control.backends.hardware.safety_monitor import MonitorCore, MonitorLink, SafetyMonitor, SafetyMonitorConfig
from control.errors import ConfigError

CONFIG = SafetyMonitorConfig()


def test_a_beating_loop_is_never_stopped_and_a_silent_one_is_stopped_after_the_limit() -> None:
    core = MonitorCore(CONFIG)
    core.arm(pid=1, stamp=0.0)
    t = 0.0
    while t < 2.0:
        t += 0.002
        core.beat(t)
        assert not core.poll(t + 0.001)
    assert core.state == "armed"
    assert not core.poll(t + 0.029)  # 29 ms of silence: within the 30 ms limit
    assert core.poll(t + 0.031)
    assert core.state == "firing"
    assert core.reason is not None
    assert "silent for 31 ms" in core.reason


def test_the_stop_lasts_hold_s_and_then_stays_latched_until_the_next_trial() -> None:
    core = MonitorCore(CONFIG)
    core.arm(pid=1, stamp=0.0)
    assert core.poll(0.05)
    # A control process that comes back and ends its trial cannot cut the hold short.
    core.beat(0.06)
    core.disarm()
    assert core.poll(0.05 + CONFIG.hold_s - 0.01)
    assert not core.poll(0.05 + CONFIG.hold_s + 0.01)
    assert core.state == "fired"
    core.beat(2.0)  # still fired: a heartbeat does not re-arm it
    assert core.state == "fired"
    core.arm(pid=1, stamp=3.0)  # the next trial
    assert core.state == "armed"
    assert not core.poll(3.01)


def test_the_death_of_the_control_process_stops_the_robot_at_once() -> None:
    core = MonitorCore(CONFIG)
    core.arm(pid=1, stamp=0.0)
    core.beat(0.010)
    assert core.poll(0.011, worker_alive=False)
    assert core.reason == "the control process died"


def test_nothing_is_stopped_between_trials() -> None:
    core = MonitorCore(CONFIG)
    assert not core.poll(100.0, worker_alive=False)
    core.arm(pid=1, stamp=0.0)
    core.disarm()
    assert not core.poll(10.0)
    assert core.state == "idle"


@pytest.mark.parametrize(
    ("values", "match"),
    [
        ({"hold_s": 0.5}, "hold_s"),
        ({"silence_s": 0.001}, "silence_s"),
        ({"rate_hz": 5.0}, "rate_hz"),
        ({"silent_s": 0.03}, "unknown key"),
    ],
)
def test_the_configuration_is_checked(values: dict[str, Any], match: str) -> None:
    raw = {
        "netft": {"left": {"host": "a"}, "right": {"host": "b"}},
        "mocap": {"host": "m", "rigid_body_id": 1},
        "ros": {"url": "ws://r:9090"},
        "safety_monitor": values,
    }
    with pytest.raises(ConfigError, match=match):
        hardware_config(raw)


def test_the_defaults_watch_every_hardware_trial() -> None:
    raw = {
        "netft": {"left": {"host": "a"}, "right": {"host": "b"}},
        "mocap": {"host": "m", "rigid_body_id": 1},
        "ros": {"url": "ws://r:9090"},
    }
    monitor = hardware_config(raw).safety_monitor
    assert monitor.required
    assert monitor.silence_s == 0.03
    assert monitor.hold_s >= 1.0


# -- the monitor and its link over UDP, with a fake robot ------------------------------------------
class FakeClient:
    def __init__(self) -> None:
        self.connected = True

    def flush(self) -> None: ...

    def close(self) -> None:
        self.connected = False


class FakeRobot:
    """What the monitor sends, and the joint angles it sees (fresh at ``angles_t``)."""

    url = "ws://fake"

    def __init__(self, clock: Any) -> None:
        self.client = FakeClient()
        self.clock = clock
        self.twists: list[tuple[float, float, float, float]] = []
        self.holds: list[tuple[float, list[float]]] = []
        self.angles_t: float | None = 0.0

    def start(self, *, set_timeout: bool = True) -> None:
        assert not set_timeout

    def arm_state(self) -> tuple[float | None, list[tuple[float, float, float]] | None, dict[str, float | None]]:
        if self.angles_t is None:
            return None, None, {}
        return self.angles_t, [(0.1 * k, 0.0, 0.0) for k in range(14)], {}

    def command_twist(self, vx: float, vy: float, wz: float) -> None:
        self.twists.append((self.clock(), vx, vy, wz))

    def hold_position(self, q: list[float]) -> None:
        self.holds.append((self.clock(), q))


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _pair(clock: Clock, stamps: Any = None) -> tuple[SafetyMonitor, FakeRobot, MonitorLink]:
    """A monitor on ``clock`` and a link whose heartbeats are stamped by ``stamps``."""
    robot = FakeRobot(clock)
    monitor = SafetyMonitor(robot, CONFIG, clock=clock)
    link = MonitorLink(monitor.address, clock=stamps or clock)
    return monitor, robot, link


def _stamps() -> Any:
    """A heartbeat every 2 ms from 2 ms on, as the 500 Hz loop sends them."""
    it = iter(0.002 * k for k in range(1, 10_000))
    return lambda: next(it)


def _settle(monitor: SafetyMonitor, now: float) -> None:
    """Let the datagrams arrive (loopback), then one monitor step at ``now``."""
    time.sleep(0.01)
    monitor.step(now)


def test_a_silent_heartbeat_holds_the_arms_where_they_are_and_zeroes_the_base_for_a_second() -> None:
    clock = Clock()
    monitor, robot, link = _pair(clock, _stamps())
    link.beat()  # arms it
    for _ in range(20):
        link.beat()
    clock.t = 0.045  # the newest beat was stamped 0.042
    _settle(monitor, clock.t)
    assert monitor.core.state == "armed"
    assert robot.twists == []
    clock.t = 0.080  # 38 ms of silence
    robot.angles_t = 0.075
    _settle(monitor, clock.t)
    assert monitor.core.state == "firing"
    assert robot.twists[0][1:] == (0.0, 0.0, 0.0)
    assert robot.holds[0][1] == pytest.approx([0.1 * k for k in range(14)])
    while clock.t < 1.2:
        clock.t += 0.005
        monitor.step(clock.t)
    sent = [t for t, *_ in robot.twists]
    assert sent[-1] - sent[0] >= CONFIG.hold_s - 0.02  # zero twist kept for the hold
    assert all(b - a <= 1.0 / CONFIG.rate_hz + 0.0051 for a, b in itertools.pairwise(sent))  # at its rate
    assert monitor.core.state == "fired"
    # The control process, back from its stall, learns of it at its next heartbeat.
    link.beat()
    _settle(monitor, clock.t)
    time.sleep(0.01)
    with pytest.raises(DeviceError, match="safety monitor stopped the robot: the control loop was silent"):
        link.check()
    link.close()
    monitor.sock.close()


def test_without_fresh_joint_angles_only_the_base_is_commanded() -> None:
    clock = Clock()
    monitor, robot, link = _pair(clock)
    robot.angles_t = None
    link.request_stop("the control process could not hold the robot: link lost")
    _settle(monitor, 0.0)
    assert monitor.core.reason == "the control process could not hold the robot: link lost"
    assert robot.twists
    assert robot.holds == []
    link.close()
    monitor.sock.close()


def test_a_starved_monitor_does_not_take_its_own_lateness_for_the_loops_silence() -> None:
    clock = Clock()
    monitor, robot, link = _pair(clock, _stamps())
    for _ in range(100):  # 0.2 s of heartbeats while the monitor did not run
        link.beat()
    clock.t = 0.205
    _settle(monitor, clock.t)
    assert monitor.core.state == "armed"
    assert robot.twists == []
    link.close()
    monitor.sock.close()


def test_the_link_says_when_the_monitor_is_not_there() -> None:
    clock = Clock()
    monitor, _robot, link = _pair(clock)
    address = monitor.address
    monitor.sock.close()
    link.close()
    with pytest.raises(DeviceError, match="safety monitor is not ready"):
        MonitorLink(address).ready(timeout_s=0.2)


@contextlib.contextmanager
def _serving(monitor: SafetyMonitor, clock: Clock) -> Iterator[None]:
    """The monitor's loop on a thread (every 2 ms), as its process runs it; closed afterwards."""
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            monitor.step(clock())
            time.sleep(0.002)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
        monitor.sock.close()


def test_the_link_reports_ready_once_the_monitor_answers() -> None:
    clock = Clock()
    monitor, robot, link = _pair(clock)
    with _serving(monitor, clock):
        assert link.ready(timeout_s=2.0) == "idle"
        robot.client.connected = False
        monitor._last_reconnect = math.inf  # no reconnection in this test
        with pytest.raises(DeviceError, match="rosbridge link is down"):
            link.ready(timeout_s=0.3)
    link.close()


def test_the_command_says_when_it_cannot_reach_rosbridge() -> None:
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-m", "server.cli", "safety-monitor", "--url", "ws://127.0.0.1:9"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 2
    assert "cannot reach rosbridge at ws://127.0.0.1:9" in done.stderr


def test_a_new_trial_waits_until_the_monitors_stop_has_run_its_course() -> None:
    clock = Clock()
    monitor, _robot, link = _pair(clock)  # the heartbeat stamped on the monitor's own clock
    with _serving(monitor, clock):
        link.request_stop("test")
        time.sleep(0.05)
        assert monitor.core.state == "firing"
        with pytest.raises(DeviceError, match="still holding the robot"):
            link.ready(timeout_s=0.2)
        clock.t = CONFIG.hold_s + 0.1  # the hold is over
        assert link.ready(timeout_s=2.0) == "fired"
        link.beat()  # the next trial arms it again
        time.sleep(0.05)
        assert monitor.core.state == "armed"
    link.close()
