"""The hardware backend against the lab's devices emulated on loopback (``control.sitl.devices``),
each streaming on its own clock."""

from __future__ import annotations

import gc
import json
import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from control.backends.hardware.arms import PERSON_TORQUE_CAP_NM
from control.backends.hardware.backend import HardwareBackend, hardware_config, load_hardware_config
from control.backends.hardware.loop import run_loop
from control.backends.hardware.mocap import (
    HEADER,
    NAT_FRAMEOFDATA,
    NatNetClient,
    parse_frame,
    parse_server_info,
    parse_version,
)
from control.backends.hardware.netft import (
    FORCE_UNITS,
    TORQUE_UNITS,
    DeviceError,
    NetFTCalibration,
    NetFTDriver,
    parse_calibration_xml,
)
from control.backends.hardware.ros import BaxterBase
from control.backends.hardware.udp import DeviceClock
from control.config import LabConfig
from control.controllers import make_controller
from control.controllers.base import ControllerContext
from control.errors import ConfigError
from control.pipeline import FollowerPipeline
from control.safety import SafetyLayer
from control.sitl.devices import FreeRunningNatNet, FreeRunningNetFT, FreeRunningRobot, natnet_frame, server_info
from control.types import BaseTwist, Command
from server.cli import main
from tests.control.hardware_files import UNHURRIED_MISS_BUDGET_PER_S, unhurried, write_hardware_toml


def wait_for(predicate: Any, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.005)


# -- Net F/T -----------------------------------------------------------------------------------
def test_the_calibration_comes_from_netftapi2_xml_and_a_bad_file_is_named() -> None:
    cal = parse_calibration_xml(
        "<netft><cfgcpf>1000000</cfgcpf><cfgcpt>1000</cfgcpt><scfgfu>lbf</scfgfu><scfgtu>lbf-in</scfgtu></netft>"
    )
    assert cal.newton_per_count == pytest.approx(FORCE_UNITS["lbf"] / 1e6)
    assert cal.newton_metre_per_count == pytest.approx(TORQUE_UNITS["lbf-in"] / 1000)
    with pytest.raises(DeviceError, match="lacks cfgcpt"):
        parse_calibration_xml("<netft><cfgcpf>1000000</cfgcpf></netft>")
    with pytest.raises(DeviceError, match="not XML"):
        parse_calibration_xml("<netft>")
    with pytest.raises(DeviceError, match="unknown force unit"):
        parse_calibration_xml("<netft><cfgcpf>1</cfgcpf><cfgcpt>1</cfgcpt><scfgfu>furlong</scfgfu></netft>")


def test_the_counts_per_unit_are_those_of_the_boxs_active_configuration() -> None:
    """A box whose active configuration (setcfgsel) is its second, in lbf, while the unindexed
    netftapi2.xml describes the first, in N: read as N, 44.5 N would be 10 N, and the 150 N
    wrench stop would fire at 667 N."""
    box = FreeRunningNetFT(
        wrench=(0.0, 0.0, 10.0, 0.0, 0.0, 0.0),
        configurations=[(1e6, 1e6, "N", "N-m"), (1e6, 1e6, "lbf", "lbf-in")],
        active=1,
    )
    driver = NetFTDriver("left", "127.0.0.1", box.port, http_port=box.http_port)
    driver.start()
    try:
        wait_for(lambda: driver.latest() is not None)
        sample = driver.latest()
        assert sample is not None
        assert sample.force_n[2] == pytest.approx(10.0 * FORCE_UNITS["lbf"], rel=1e-6)
    finally:
        driver.stop()
        box.close()
    assert box.pages_read == ["/netftapi2.xml", "/netftapi2.xml?index=1"]


@pytest.fixture
def netft() -> Iterator[FreeRunningNetFT]:
    box = FreeRunningNetFT(force_unit="lbf", torque_unit="N-mm", cpf=1_000_000, cpt=1_000)
    yield box
    box.close()


def test_the_driver_streams_scaled_samples_and_counts_every_fault(netft: FreeRunningNetFT) -> None:
    netft.drop |= {20, 21, 22}  # 3 lost
    netft.swap |= {40}  # 40 arrives after 41: one out of order, dropped
    netft.bad_status |= {60}  # surfaced, not passed on
    netft.garbage_after |= {70}  # one malformed datagram
    driver = NetFTDriver("left", "127.0.0.1", netft.port, http_port=netft.http_port)
    load = np.array(netft.wrench)
    driver.start()
    try:
        driver.bias()
        wait_for(lambda: netft.requests["bias"] == 1)  # the box zeroed its output at this load
        netft.wrench = tuple(3.0 * load)  # then the load triples: the box reports the change
        wait_for(lambda: driver.stats.received >= 150)
        sample = driver.latest()
        assert sample is not None
        np.testing.assert_allclose(
            sample.force_n, 2.0 * load[:3] * FORCE_UNITS["lbf"], rtol=1e-6
        )  # counts / cpf in lbf, in N
        np.testing.assert_allclose(sample.torque_nm, 2.0 * load[3:] * 0.001, rtol=1e-3)  # N-mm to N·m
        seqs = [s.seq for s in driver.drain()]
    finally:
        driver.stop()
    stats = driver.stats
    assert stats.lost == 3 + 1  # the three dropped, and 40's slot once 41 came first
    assert stats.out_of_order == 1
    assert stats.status_errors == 1
    assert stats.last_status == 0x80000000
    assert stats.malformed == 1
    assert 60 not in seqs
    assert 40 not in seqs
    assert seqs == sorted(seqs)  # never an older sample after a newer one
    assert 0x0042 in netft.commands  # the software bias reached the box
    wait_for(
        lambda: netft.commands[-1] == 0x0000
    )  # and streaming was stopped at the end (a datagram: it arrives when it arrives)


def test_a_silent_box_leaves_its_last_sample_to_grow_old(netft: FreeRunningNetFT) -> None:
    clock = {"t": 0.0}
    driver = NetFTDriver("left", "127.0.0.1", netft.port, http_port=netft.http_port, clock=lambda: clock["t"])
    driver.start()  # returns once the box has answered (those samples are stamped 0.0)
    try:
        clock["t"] = 1.0
        wait_for(lambda: (s := driver.latest()) is not None and s.t == 1.0)
        netft.silent = True
        time.sleep(0.05)
        last = driver.latest()
        assert last is not None
        clock["t"] = 2.0
        time.sleep(0.05)
        assert driver.latest() == last  # nothing new, and the old one keeps its stamp
        assert last.t == 1.0
    finally:
        driver.stop()


def test_feeding_bad_datagrams_never_crashes_and_never_passes_them_on() -> None:
    driver = NetFTDriver("x", "127.0.0.1", 1, calibration=NetFTCalibration(1e6, 1e6))
    for junk in (b"", b"\x00" * 35, b"\xff" * 37, b"\x12\x34" * 100):
        driver.feed(junk, 0.0)
    assert driver.latest() is None
    assert driver.stats.malformed == 4


def test_hardware_netft_cli_reads_samples_with_sequence_statistics(
    netft: FreeRunningNetFT, capsys: pytest.CaptureFixture[str]
) -> None:
    netft.drop |= {5}
    assert (
        main(
            [
                "hardware",
                "netft",
                "--host",
                "127.0.0.1",
                "--port",
                str(netft.port),
                "--http-port",
                str(netft.http_port),
                "--samples",
                "50",
                "--json",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert len(out["samples"]) == 50
    assert out["stats"]["lost"] >= 1
    assert out["samples"][0]["force_n"][2] == pytest.approx(30.0 * FORCE_UNITS["lbf"], rel=1e-6)
    assert out["calibration"]["force_unit"] == "lbf"
    assert (
        main(["hardware", "netft", "--host", "127.0.0.1", "--port", "9", "--http-port", "9", "--samples", "1"]) == 2
    )  # no box there


# -- NatNet ------------------------------------------------------------------------------------
def test_natnet_frames_parse_and_bad_ones_are_refused() -> None:
    frame, bodies, stamp = parse_frame(natnet_frame(12, [(1, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0), True)]))
    assert frame == 12
    assert stamp is None  # no frame suffix: stamped on arrival
    # NatNet 4.1+ (Motive 3.1+): a byte count after each section's count; read with its version.
    sized = natnet_frame(13, [(1, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0), True)], version=(4, 1))
    frame, bodies41, _ = parse_frame(sized, (4, 1))
    assert frame == 13
    np.testing.assert_allclose(bodies41[1][0], (1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="malformed frame"):
        parse_frame(sized, (3, 1))  # the 4.1 layout read as 3.x does not parse
    with pytest.raises(ValueError, match="not supported"):
        parse_version("5.0")
    assert parse_server_info(server_info((4, 1)))[2][:2] == (4, 1)
    np.testing.assert_allclose(bodies[1][0], (1.0, 2.0, 3.0))
    assert bodies[1][2] is True
    packet = natnet_frame(12, [(1, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0), True)])
    for bad in (packet[:3], packet[:-5], b"\x07\x00\xff\xff" + packet[4:]):
        with pytest.raises(ValueError, match=r"header|frame"):
            parse_frame(bad)


@pytest.mark.parametrize("version", [(3, 0), (3, 1), (4, 0), (4, 1), (4, 2)])
@pytest.mark.parametrize("extras", [False, True])
def test_natnet_frames_carry_motives_timestamp_past_every_section(version: tuple[int, int], extras: bool) -> None:
    """The timestamp is in the suffix, behind skeletons, assets (4.1+), labeled markers, force
    plates and devices: walked in 3.x and 4.0, skipped by their byte counts from 4.1."""
    bodies = [(1, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0), True), (4, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), False)]
    packet = natnet_frame(7, bodies, version=version, timestamp_s=1234.56789, extras=extras)
    frame, got, stamp = parse_frame(packet, version)
    assert (frame, sorted(got)) == (7, [1, 4])
    assert stamp == 1234.56789
    # A suffix that does not read leaves the rigid bodies usable, stamped on arrival.
    broken = packet[:-40]  # into the timestamp
    assert (
        parse_frame(HEADER.pack(NAT_FRAMEOFDATA, len(broken) - HEADER.size) + broken[HEADER.size :], version)[2] is None
    )


def test_the_device_clock_spaces_samples_by_their_own_times_and_never_stamps_after_arrival() -> None:
    rng = np.random.default_rng(0)
    clock = DeviceClock(window_s=2.0, gap_s=1.0)
    device = np.arange(2000) / 200.0  # 10 s of 200 Hz frames on the device's clock
    delay = 0.002 + rng.exponential(0.004, device.size)  # 2 ms at best, often far more
    delay[500:520] += np.linspace(0.08, 0.0, 20)  # the receiver starved: a burst arrives together
    arrival = 100.0 + device + delay
    stamps = np.array([clock.stamp(d, a) for d, a in zip(device, arrival, strict=True)])
    assert np.all(stamps <= arrival + 1e-12)  # never later than it came
    assert np.all(np.diff(stamps) >= 0.0)
    # From the first second on, 5 ms apart within the quickest delivery's spread, bursts or not.
    np.testing.assert_allclose(np.diff(stamps[200:]), 0.005, atol=0.0015)
    assert np.std(np.diff(arrival[200:])) > 5 * np.std(np.diff(stamps[200:]))
    assert stamps[510] < arrival[510] - 0.03  # a sample held up is as old as it is
    # A lasting change of delay (+60 ms) is followed within the window.
    later = np.arange(2000, 3000) / 200.0
    after = [clock.stamp(d, 100.0 + d + 0.062) for d in later]
    assert after[-1] == pytest.approx(100.0 + later[-1] + 0.062, abs=1e-9)
    # The device's clock starting again (a restart) starts afresh.
    assert clock.stamp(0.0, 200.0) == 200.0
    assert clock.restarts == 1


@pytest.mark.parametrize("version", [(3, 1), (4, 1)])
def test_natnet_client_tracks_the_board_detects_drops_and_converts_y_up(version: tuple[int, int]) -> None:
    server = FreeRunningNatNet(version=version, burst=4)  # delivered four frames at a time
    server.skip |= {30, 31}
    server.untracked_frames |= {50}
    server.garbage |= {60}
    client = NatNetClient("127.0.0.1", rigid_body_id=1, command_port=server.port, keepalive_s=0.1)
    client.start()
    try:
        wait_for(lambda: client.stats.frames >= 100)
        pose = client.latest()
        poses = client.drain()
        stats = client.stats_json()
        assert client.version == version  # from Motive's server info
        assert server.keepalives >= 1  # unicast keep-alive
    finally:
        client.stop()
        server.close()
    # Stamped by Motive's frame times, not by their bunched arrival: 240 Hz apart, per frame number.
    seq = np.array([p.seq for p in poses])
    t = np.array([p.t for p in poses])
    steady = seq > 64  # past the first frames, while the quickest delivery is still being learnt
    per_frame = np.diff(t[steady]) / np.diff(seq[steady])
    np.testing.assert_allclose(per_frame, 1 / 240, atol=0.4e-3)
    # When each arrived is kept apart from when it was measured: never before it, and bunched.
    received = np.array([p.received_t for p in poses])
    assert np.all(received >= t - 1e-12)
    assert np.std(np.diff(received[steady])) > 3 * np.std(np.diff(t[steady]))
    assert stats["stamped_by"] == "motive"
    assert stats["unstamped"] == 0
    assert pose is not None
    np.testing.assert_allclose(pose.position_m, (0.5, 0.2, 0.85), atol=1e-6)  # (x, y, z)_Y-up -> (x, -z, y)
    yaw = 2 * math.atan2(pose.quaternion_xyzw[2], pose.quaternion_xyzw[3])
    assert yaw == pytest.approx(0.001 * pose.seq, abs=1e-4)  # a turn about Motive's up is a turn about Z
    assert client.stats.dropped == 2 + 1  # 30, 31, and the garbled 60
    assert client.stats.malformed == 1
    assert client.stats.untracked == 1


# -- rosbridge -----------------------------------------------------------------------------------
def test_baxter_and_base_through_rosbridge_with_checked_messages() -> None:
    ros = FreeRunningRobot()
    robot = BaxterBase(ros.url, base_topic="/mecanum/cmd_vel", joint_command_timeout_s=0.05)
    robot.start()
    try:
        wait_for(lambda: robot.arm_state()[0] is not None)
        _, states, _ = robot.arm_state()
        assert states is not None
        assert len(states) == 14
        robot.command_torques([0.1] * 14)
        robot.command_twist(0.1, -0.2, 0.3)
        wait_for(lambda: "/mecanum/cmd_vel" in ros.published)
        with pytest.raises(DeviceError, match="14 joint values"):
            robot.command_torques([0.0] * 7)
    finally:
        robot.stop()
    time.sleep(0.05)
    ros.close()
    assert ros.errors == []
    # Set (latched) at the start, put back to Baxter's default 0.2 s on the way out.
    assert [m["data"] for _, m in ros.published["/robot/limb/left/joint_command_timeout"]] == [0.05, 0.2]
    assert ros.advertise_ops["/robot/limb/left/joint_command_timeout"]["latch"] is True
    # No replay of stale commands from rosbridge's ROS publisher queue after a stall.
    assert ros.advertise_ops["/robot/limb/left/joint_command"]["queue_size"] == 1
    assert ros.advertise_ops["/mecanum/cmd_vel"]["queue_size"] == 1
    (_, left), *_ = ros.published["/robot/limb/left/joint_command"]
    assert left["mode"] == 3
    assert ros.published["/mecanum/cmd_vel"][0][1] == {
        "linear": {"x": 0.1, "y": -0.2, "z": 0.0},
        "angular": {"x": 0.0, "y": 0.0, "z": 0.3},
    }
    assert ros.published["/mecanum/cmd_vel"][-1][1]["linear"]["x"] == 0.0  # stop() sends a zero twist


def test_baxters_state_must_be_there_fresh_and_without_error_before_and_while_it_is_commanded() -> None:
    ros = FreeRunningRobot()
    ros.robot_state = None  # a lab whose /robot/state never arrives
    robot = BaxterBase(ros.url)
    robot.start()
    try:
        with pytest.raises(DeviceError, match="no /robot/state"):
            robot.wait_for_state(timeout_s=0.3)
        with pytest.raises(DeviceError, match="no /robot/state"):
            robot.check()
        ros.robot_state = {"enabled": True, "stopped": False, "error": False, "estop_button": 0, "estop_source": 0}
        robot.wait_for_state(timeout_s=2.0)
        robot.check()
        ros.robot_state = None  # it stops coming
        time.sleep(0.3)
        with pytest.raises(DeviceError, match=r"/robot/state is \d+ ms old \(limit 200 ms\)"):
            robot.check()
        ros.robot_state = {"enabled": True, "stopped": False, "error": True, "estop_button": 0, "estop_source": 0}
        wait_for(lambda: bool(robot.robot_state and robot.robot_state["error"]))
        with pytest.raises(DeviceError, match="Baxter reports an error"):
            robot.check()
    finally:
        robot.stop()
        ros.close()


def test_the_joint_command_timeout_is_read_back_from_its_topic_before_torque_goes_out() -> None:
    ros = FreeRunningRobot()
    robot = BaxterBase(ros.url, joint_command_timeout_s=0.05)
    robot.start()
    try:
        robot.set_command_timeout()  # published and read back: each trial's start does this
        assert robot.timeout_seen["left"][0] == 0.05
        ros.echo = False  # published, but it never reaches the topic (a stale link, a dead rosbridge node)
        with pytest.raises(DeviceError, match=r"joint_command_timeout .* was not read back"):
            robot.set_command_timeout(verify_s=0.2)
    finally:
        robot.stop()
        ros.close()


def test_a_torque_command_is_never_sent_late_but_a_stop_always_is() -> None:
    ros = FreeRunningRobot()
    robot = BaxterBase(ros.url)
    robot.start()
    try:
        robot.client.max_age_s = 0.0  # as if the sender thread were always late
        robot.command_torques([0.1] * 14)
        time.sleep(0.05)  # its turn comes, and it is too old
        robot.hold_position([0.0] * 14)
        robot.command_twist(0.0, 0.0, 0.0)
        wait_for(lambda: "/cmd_vel" in ros.published and "/robot/limb/right/joint_command" in ros.published)
        time.sleep(0.05)
        assert [m["mode"] for _, m in ros.published["/robot/limb/left/joint_command"]] == [1]  # the hold only
        assert robot.client.stale_dropped == 2
    finally:
        robot.stop()
        ros.close()


def test_joint_commands_further_apart_than_baxters_timeout_less_a_margin_are_a_fault() -> None:
    ros = FreeRunningRobot()
    robot = BaxterBase(ros.url, joint_command_timeout_s=0.05, gap_margin_s=0.01)
    robot.start()
    try:
        wait_for(lambda: robot.robot_state is not None)
        for _ in range(10):
            robot.command_torques([0.0] * 14)
            time.sleep(0.002)
        robot.client.flush()
        robot.check()
        time.sleep(0.045)  # the loop stalls 45 ms: more than 50 - 10 ms
        with pytest.raises(
            DeviceError, match=r"went out \d+ ms apart \(Baxter's joint_command_timeout 50 ms, less 10 ms margin\)"
        ):
            robot.check()
        robot.client.reset_send_gaps()  # a new trial: between trials no command is due
        robot.check()
    finally:
        robot.stop()
        ros.close()
    with pytest.raises(ConfigError, match="gap_margin_s"):
        BaxterBase("ws://127.0.0.1:9", joint_command_timeout_s=0.05, gap_margin_s=0.06)


def test_rosbridge_refuses_to_connect_to_nothing() -> None:
    with pytest.raises(DeviceError, match="cannot reach rosbridge"):
        BaxterBase("ws://127.0.0.1:9").start()


# -- the whole loop --------------------------------------------------------------------------------
class Lab:
    def __init__(self) -> None:
        self.left, self.right = FreeRunningNetFT(), FreeRunningNetFT(wrench=(1.0, 2.0, 30.0, -0.1, 0.2, -0.05))
        self.mocap = FreeRunningNatNet()
        self.ros = FreeRunningRobot()

    def config(self, **overrides: Any) -> dict[str, Any]:
        return {
            "netft": {
                "left": {
                    "host": "127.0.0.1",
                    "port": self.left.port,
                    "http_port": self.left.http_port,
                    "position_b": [0.61, 0.184, 0.0],
                },
                "right": {
                    "host": "127.0.0.1",
                    "port": self.right.port,
                    "counts_per_force": 1_000_000,
                    "counts_per_torque": 1_000_000,
                    "position_b": [0.61, -0.184, 0.0],
                },
            },
            "mocap": {"system": "natnet", "host": "127.0.0.1", "command_port": self.mocap.port, "rigid_body_id": 1},
            "ros": {"url": self.ros.url},
            # No timing probe before a trial: its verdict on this machine is not these tests'
            # subject (test_the_loops_timing_before_a_trial_sizes_the_timeout_or_refuses_it gives it timings).
            "timing": {"probe_s": 0.0},
            **overrides,
        }

    def close(self) -> None:
        for device in (self.left, self.right, self.mocap, self.ros):
            device.close()


@pytest.fixture
def lab() -> Iterator[Lab]:
    # The fake devices run on threads of this (large) process: a full collection here would
    # silence them all at once, and the control process would rightly call their data stale.
    collecting = gc.isenabled()
    gc.disable()
    devices = Lab()
    try:
        yield devices
    finally:
        devices.close()
        if collecting:
            gc.enable()


def pipeline(controller: str = "evic") -> FollowerPipeline:
    cfg = LabConfig()
    return FollowerPipeline(
        make_controller(controller, ControllerContext(board=cfg.board, sensors=cfg.sensors, mecanum=cfg.mecanum)),
        SafetyLayer(),
    )


def test_the_control_loop_runs_on_the_hardware_backend_and_renews_every_command_in_time(lab: Lab) -> None:
    # (How fast the loop runs here is `comanip bench hardware`'s to measure, not this test's.)
    backend = HardwareBackend(hardware_config(unhurried(lab.config())))
    backend.connect()
    try:
        wait_for(
            lambda: (
                backend.mocap.latest() is not None
                and all(s.latest() is not None for s in backend.sensors.values())
                and backend.robot.arm_state()[0] is not None
            )
        )
        result = run_loop(backend, pipeline("evic"), seconds=1.5)
        timeout_ms = 1000.0 * backend.robot.joint_command_timeout_s
    finally:
        backend.disconnect()
    time.sleep(0.05)
    assert result["fault"] is None
    assert result["safety_events"] == [], result["safety_events"]
    assert result["ticks"] > 0
    assert lab.ros.errors == []
    sent = result["devices"]["ros"]["largest_send_gap_ms"]
    for side in ("left", "right"):
        # Every tick's torques are sent or replaced by the next tick's while unsent (the newest
        # command wins: a burst of stale torques is worse than none), so how many reach Baxter
        # depends on the link; what must hold is that no gap on the wire reaches Baxter's
        # command timeout, after which the arm would drop to position hold. (Measured where they
        # leave: when the fake receives them is also this process's scheduling.)
        topic = f"/robot/limb/{side}/joint_command"
        assert sent[topic] < timeout_ms, (topic, sent, result["longest_tick_gap_ms"])
        assert len(lab.ros.published[topic]) > 1, lab.ros.rate(topic)  # and they arrive
    twists = lab.ros.published["/cmd_vel"]
    assert len(twists) > 1
    assert twists[-1][1]["linear"] == {"x": 0.0, "y": 0.0, "z": 0.0}
    assert result["devices"]["netft"]["left"]["received"] > 100  # (the fake box streams at 1 kHz)


def test_the_arms_hold_for_a_command_that_stops_not_for_a_mode_named_like_one(lab: Lab) -> None:
    """What holds Baxter's arms is the command's typed ``stop``, never its mode's name: a
    controller mode called "estop" still drives the arms by torque, and a safety stop holds them
    whatever its mode is called."""
    backend = HardwareBackend(hardware_config(lab.config()))
    backend.connect()
    try:
        wait_for(
            lambda: (
                backend.mocap.latest() is not None
                and all(s.latest() is not None for s in backend.sensors.values())
                and backend.robot.arm_state()[0] is not None
            )
        )
        backend.read()
        backend.send(Command(mode="estop"))
        assert not backend.holding
        assert backend.last_joint_command is not None
        assert backend.last_joint_command.mode == 3  # torques
        sent = backend.send(Command(twist=BaseTwist(0.1, 0.0, 0.0), mode="left_translation", stop="safety"))
        assert backend.holding
        assert sent.stop == "safety"
        assert backend.last_joint_command is not None
        assert backend.last_joint_command.mode == 1  # position hold
    finally:
        backend.disconnect()


def test_a_silent_sensor_stops_the_robot_through_the_safety_layer(lab: Lab) -> None:
    backend = HardwareBackend(hardware_config(lab.config()))
    backend.connect()
    try:
        wait_for(
            lambda: backend.mocap.latest() is not None and all(s.latest() is not None for s in backend.sensors.values())
        )
        threading.Timer(0.5, lambda: setattr(lab.right, "silent", True)).start()
        result = run_loop(backend, pipeline("evic"), seconds=5.0)
    finally:
        backend.disconnect()
    rules = [e["rule"] for e in result["safety_events"]]
    assert rules[0] == "stale_ft"
    assert "right" in result["safety_events"][0]["detail"]
    assert result["elapsed_s"] < 2.0  # stopped within the stale limit, not at the end of the run
    assert lab.ros.published["/cmd_vel"][-1][1]["linear"] == {"x": 0.0, "y": 0.0, "z": 0.0}


def test_losing_rosbridge_stops_the_loop(lab: Lab) -> None:
    backend = HardwareBackend(hardware_config(lab.config()))
    backend.connect()
    try:
        wait_for(lambda: backend.robot.arm_state()[0] is not None)
        threading.Timer(0.4, lab.ros.drop_connections).start()
        result = run_loop(backend, pipeline("passive"), seconds=5.0)
    finally:
        backend.disconnect()
    assert result["fault"] is not None
    assert "rosbridge" in result["fault"]
    assert result["safety_events"][0]["rule"] == "device"
    assert result["elapsed_s"] < 2.0


def test_dry_run_reads_every_sensor_and_commands_nothing(
    lab: Lab, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = write_hardware_toml(tmp_path / "hardware.toml", lab.config(), dry_run=True)
    assert load_hardware_config(config).dry_run is True
    assert main(["hardware", "run", "--config", str(config), "--controller", "evic", "--seconds", "0.5", "--json"]) == 0
    run = json.loads(capsys.readouterr().out)
    assert run["ticks"] > 100
    time.sleep(0.05)
    assert lab.ros.published == {}  # nothing was published
    assert lab.ros.advertise_ops == {}
    assert main(["hardware", "check", "--config", str(config), "--seconds", "1.0", "--json"]) == 0
    check = json.loads(capsys.readouterr().out)
    # Each device's measured rate is reported, and judged against its floor (how high the rates
    # are depends on how this machine runs the fakes' threads beside the suite: a starved fake
    # may fall below a floor, which the check must then report, as it would a slow device).
    devices = check["devices"]
    assert devices["netft.left"]["rate_hz"] > 0
    assert devices["netft.left"]["ok"] == (
        devices["netft.left"]["rate_hz"] >= 95.0 and devices["netft.left"]["status_errors"] == 0
    )
    assert devices["mocap"]["rate_hz"] > 0
    assert devices["mocap"]["board_pose"] == "plausible"
    assert devices["mocap"]["ok"] == (devices["mocap"]["rate_hz"] >= 190.0)
    assert devices["ros"]["joint_state_rate_hz"] > 0
    assert check["ok"] == all(d["ok"] for d in devices.values()), check
    loop = check["loop"]  # the rate this machine keeps now, at the loop's own 2 ms deadlines
    assert 0 < loop["ticks"] <= 520  # a busy machine keeps fewer (that is what it reports)
    assert loop["rate_hz"] == pytest.approx(loop["ticks"] / 1.0, abs=0.1)
    assert loop["late_p99_ms"] <= loop["late_max_ms"]
    assert loop["within_budget"] == (loop["misses_per_s"] <= 25)


def test_loop_timing_counts_a_tick_over_half_a_millisecond_late_as_a_miss() -> None:
    from control.backends.hardware.timing import loop_timing

    timing = loop_timing([0.0001] * 480 + [0.0006] * 20, 1.0)
    assert timing["misses"] == 20
    assert timing["within_budget"] is True
    assert loop_timing([0.0001] * 470 + [0.003] * 30, 1.0)["within_budget"] is False
    assert loop_timing([], 1.0) == {"ticks": 0}


def test_hardware_config_errors_name_the_field(tmp_path: Path) -> None:
    two = {"left": {"host": "h"}, "right": {"host": "h"}}
    base = {"netft": two, "mocap": {"host": "m", "rigid_body_id": 1}, "ros": {"url": "ws://r:9090"}}
    with pytest.raises(ConfigError, match="unknown key"):
        hardware_config({**base, "bogus": 1})
    with pytest.raises(ConfigError, match="configure the F/T boxes"):
        hardware_config({"mocap": {}, "ros": {}})
    cases = [
        ({**base, "netft": {"left": {"host": "h"}}}, r"no \[hardware.netft.right\]"),  # a missing device
        ({**base, "mocap": {"host": "m"}}, r"hardware.mocap.rigid_body_id is required"),
        ({**base, "ros": {}}, r"hardware.ros.url is required"),
        (
            {**base, "netft": {**two, "left": {"host": "h", "port": "49152"}}},
            r"hardware.netft.left.port must be int, got '49152'",
        ),  # a wrong type
        (
            {**base, "netft": {**two, "left": {"host": "h", "position_b": [0.6, 0.2]}}},
            r"hardware.netft.left.position_b must be 3 numbers",
        ),
        (
            {**base, "netft": {**two, "left": {"host": "h", "rotation_b": [[2, 0, 0], [0, 1, 0], [0, 0, 1]]}}},
            "rotation matrix",
        ),
        (
            {**base, "mocap": {"host": "m", "rigid_body_id": 1, "natnet_version": "5.0"}},
            r"hardware.mocap.natnet_version: NatNet 5.0 is not supported",
        ),  # an unknown version
        ({**base, "mocap": {"host": "m", "rigid_body_id": True}}, r"hardware.mocap.rigid_body_id must be int"),
        ({**base, "ros": {"url": "http://r:9090"}}, r"hardware.ros.url must be a websocket address"),
        ({**base, "dry_run": "yes"}, r"hardware.dry_run must be bool"),
        ({**base, "arm_safety": {"torque_limit_fraction": 1.5}}, r"arm_safety.torque_limit_fraction must be in"),
        ({**base, "tablet": {}}, r"hardware.tablet.url is required"),
    ]
    for raw, message in cases:
        with pytest.raises(ConfigError, match=message):
            hardware_config(raw)
    with pytest.raises(ConfigError, match="both counts_per_force and counts_per_torque"):
        HardwareBackend(hardware_config({**base, "netft": {**two, "left": {"host": "h", "counts_per_force": 1.0}}}))
    (tmp_path / "bad.toml").write_text("[hardware\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_hardware_config(tmp_path / "bad.toml")


def test_motive_streaming_natnet_2_is_named_as_such_not_as_silence() -> None:
    server = FreeRunningNatNet(version=(2, 10))
    client = NatNetClient("127.0.0.1", rigid_body_id=1, command_port=server.port, keepalive_s=0.1)
    try:
        with pytest.raises(
            DeviceError,
            match=r"NatNet 2\.10 is not supported.*Motive 3\.1\.0\.0 at 127\.0\.0\.1.*stream NatNet 3\.0 or later",
        ):
            client.start()
    finally:
        client.stop()
        server.close()


def test_an_unreachable_device_is_named_before_anything_is_commanded(lab: Lab) -> None:
    """Connecting opens every device before the first command: an unreachable one fails the
    connect with its address, and what was opened is released."""
    cfg = lab.config()
    lab.mocap.close()  # Motive is not there
    backend = HardwareBackend(hardware_config({**cfg, "mocap": {**cfg["mocap"], "command_port": lab.mocap.port}}))
    backend.mocap.connect_attempts = 3  # type: ignore[attr-defined]
    with pytest.raises(DeviceError, match=rf"Motive at 127.0.0.1:{lab.mocap.port} did not answer"):
        backend.connect()
    assert lab.ros.advertise_ops == {}  # rosbridge was never reached: nothing could have been commanded
    lab.mocap = FreeRunningNatNet()
    gone = FreeRunningNetFT()
    port = gone.port
    gone.close()  # no box at that port
    driver = NetFTDriver(
        "left", "127.0.0.1", port, calibration=NetFTCalibration(1e6, 1e6), start_attempts=3, start_wait_s=0.05
    )
    with pytest.raises(DeviceError, match=rf"127.0.0.1:{port} sent no data after 3 start requests"):
        driver.start()


# The end-to-end runs below are about the control process and the server running a hardware
# trial, not about this machine's timing: their timing-dependent limits sit at the widest the
# configuration allows (tests/control/hardware_files.py), so a busy machine's pause is not
# mistaken for the robot's fault.


def test_the_control_process_runs_a_trial_on_the_hardware_backend(lab: Lab, tmp_path: Path) -> None:
    from control.runtime import messages as m
    from control.runtime.recorder import load_trial
    from server.supervisor import Supervisor

    config = write_hardware_toml(tmp_path / "hardware.toml", unhurried(lab.config()))
    with Supervisor(heartbeat_timeout_s=10.0) as sup:
        state = sup.configure(
            backend="hardware",
            hardware_config=str(config),
            controller="evic",
            out_dir=str(tmp_path),
            miss_budget_per_s=UNHURRIED_MISS_BUDGET_PER_S,
        )
        assert not isinstance(state, m.Error), state
        assert state.state == "configured"
        sup.start_trial(trial_id="HW1", task="translation", direction="left", seed=1)
        sup.wait_for(lambda e: isinstance(e, m.TrialStarted), 10.0)
        telemetry = sup.wait_for(lambda e: isinstance(e, m.Telemetry) and bool(e.board_pose), 10.0)
        assert len(telemetry.wrench) == 6
        time.sleep(1.0)
        sup.stop_trial("the participant reached the goal", completed=True)
        ended = sup.wait_for(lambda e: isinstance(e, m.TrialEnded), 10.0)
    gaps = {
        "mocap": lab.mocap.largest_send_gap_s,
        "ft_left": lab.left.largest_send_gap_s,
        "ft_right": lab.right.largest_send_gap_s,
    }
    assert ended.outcome == "completed", (ended.reason, "the fakes' longest gaps without sending (s):", gaps)
    trial = load_trial(ended.path)
    assert trial.metadata["backend"] == "hardware"
    counts = trial.counts()
    assert counts["ft_left"] > 100  # the newest sample of each tick (the fake boxes stream at 1 kHz)
    assert counts["mocap"] > 150
    assert counts["joints"] > 50
    # Every tick commands the base (how many ticks a second this machine gave the loop is
    # `comanip bench hardware`'s to measure).
    assert counts["base_cmd"] > 100
    time.sleep(0.05)
    assert lab.ros.errors == []
    # Renewed within Baxter's command timeout over the whole trial, as the worker sent them.
    gap = ended.devices["ros"]["largest_send_gap_ms"]["/robot/limb/left/joint_command"]
    assert gap < 1000.0 * unhurried(lab.config())["ros"]["joint_command_timeout_s"], ended.devices["ros"]
    assert lab.ros.published["/cmd_vel"][-1][1]["linear"] == {"x": 0.0, "y": 0.0, "z": 0.0}  # held still at the end


def test_the_server_runs_hardware_trials_when_configured_so(lab: Lab, tmp_path: Path) -> None:
    from fastapi.testclient import TestClient

    from server.app import create_app
    from server.client import ComanipClient
    from server.core.config import Settings

    config = write_hardware_toml(tmp_path / "hardware.toml", unhurried(lab.config()))
    settings = Settings(
        data_dir=tmp_path / "data",
        admin_password="hardware-test-pw",
        secret_key="k",
        control="hardware",
        hardware_config=config,
        viser=False,
    )
    with TestClient(create_app(settings)) as http:
        api = ComanipClient.for_app(http)
        api.login("admin", "hardware-test-pw")
        wait_for(lambda: api.control()["state"] == "configured", 60.0)
        assert api.control()["backend"] == "hardware"
        p = api.enrol("hri")
        api.consent(p["id"], "v1")
        api.demographics(p["id"], age=30, gender="x", handedness="right", field_of_study="y", robot_familiarity=2)
        t = api.start_trial(p["session_id"], task="rotation", direction="cw")
        time.sleep(0.5)
        done = api.request("POST", f"/api/trials/{t['id']}/complete", json={"reason": "at the goal"})
        assert done["id"] == t["id"]
        ended = api.wait_trial(t["id"], timeout_s=20)
        assert ended["state"] == "completed"
        assert ended["outcome"] == "completed"
        assert ended["metrics"] is not None
        assert ended["metrics"]["samples"]["ft_left"] > 100


# -- the arms' torque shaping (pure) ------------------------------------------------------------
def test_the_soft_start_ramps_from_the_measured_pose_to_q_cmd_within_the_limits() -> None:
    from control.backends.hardware.arms import BAXTER_EFFORT_LIMITS_NM, BAXTER_NEUTRAL_RAD, ArmSafetyConfig, ArmTorques
    from control.config import PAPER_KD, PAPER_KP, PAPER_Q_CMD_LEFT, PAPER_Q_CMD_RIGHT

    q_cmd = np.array(PAPER_Q_CMD_LEFT + PAPER_Q_CMD_RIGHT)
    q0 = np.array(BAXTER_NEUTRAL_RAD * 2)
    arms = ArmTorques(np.array(PAPER_KP * 2), np.array(PAPER_KD * 2), q_cmd, ArmSafetyConfig())
    limits = ArmSafetyConfig().torque_limits()  # the caps chosen for a person, within Baxter's own
    assert np.all(limits <= np.array(BAXTER_EFFORT_LIMITS_NM * 2))
    np.testing.assert_allclose(limits[:7], PERSON_TORQUE_CAP_NM)
    first = arms.torques(q0, np.zeros(14), 0.0)
    assert np.all(np.abs(first) <= limits * 10.0 * 0.002 + 1e-12)  # one tick's worth from zero
    # The ramp keeps every joint under 0.4 rad/s: w1 moves 2.48 rad, so 1.875 * 2.48 / 0.4 s.
    assert arms.ramp_s == pytest.approx(1.875 * abs(PAPER_Q_CMD_LEFT[5] - BAXTER_NEUTRAL_RAD[5]) / 0.4)
    np.testing.assert_allclose(arms.setpoint(0.0), q0)
    np.testing.assert_allclose(arms.setpoint(arms.ramp_s / 2), (q0 + q_cmd) / 2)
    np.testing.assert_allclose(arms.setpoint(arms.ramp_s + 1.0), q_cmd)
    # Pushed far from the set-point, the torque climbs at the rate limit and stops at the effort limit.
    held = ArmTorques(np.array(PAPER_KP * 2), np.array(PAPER_KD * 2), q_cmd, ArmSafetyConfig())
    last, t = held.torques(q_cmd, np.zeros(14), 0.0), 0.0
    for _ in range(500):
        t += 0.002
        tau = held.torques(q_cmd - 3.0, np.zeros(14), t)
        assert np.all(np.abs(tau - last) <= limits * 10.0 * 0.002 + 1e-9)
        assert np.all(np.abs(tau) <= limits + 1e-12)
        last = tau
    np.testing.assert_allclose(np.abs(last), np.minimum(limits, np.array(PAPER_KP * 2) * 3.0))  # Kp * 3 rad, clamped


def test_an_arm_held_at_its_torque_cap_is_blocked_after_a_second() -> None:
    from control.backends.hardware.arms import ArmSafetyConfig, ArmTorques
    from control.config import PAPER_KD, PAPER_KP, PAPER_Q_CMD_LEFT, PAPER_Q_CMD_RIGHT

    q_cmd = np.array(PAPER_Q_CMD_LEFT + PAPER_Q_CMD_RIGHT)
    arms = ArmTorques(np.array(PAPER_KP * 2), np.array(PAPER_KD * 2), q_cmd, ArmSafetyConfig())
    arms.torques(q_cmd, np.zeros(14), 0.0)
    pushed = q_cmd.copy()
    pushed[2] -= 0.5  # the person holds the left e0 0.5 rad off: 40 N·m/rad asks 20 N·m, the cap is 10
    t, reached = 0.0, None
    while t < 3.0:
        t += 0.002
        tau = arms.torques(pushed, np.zeros(14), t)
        if reached is None and abs(tau[2]) >= 10.0 - 1e-9:
            reached = t
        if reached is not None and t - reached < 0.99:
            assert arms.blocked(t) is None
        if reached is not None and t - reached >= 1.0:
            break
    assert reached is not None
    reason = arms.blocked(t)
    assert reason is not None
    assert reason.startswith("left arm's e0 has been at its 10 N·m cap for 1.0 s: the arm is blocked")
    arms.torques(q_cmd, np.zeros(14), t + 0.002)  # let go: below the cap, not blocked
    assert arms.blocked(t + 0.002) is None


@pytest.mark.parametrize(
    ("caps", "match"),
    [([22, 31, 10], "one cap per joint"), ([22, 31, 10, 15, 5, 9, 16], "w2 must be within 0 and Baxter's 15 N·m")],
)
def test_torque_caps_are_checked_against_baxters_own_limits(caps: list[float], match: str) -> None:
    from control.backends.hardware.arms import ArmSafetyConfig

    with pytest.raises(ConfigError, match=match):
        ArmSafetyConfig(torque_cap_nm=tuple(caps))


def test_a_hardware_trial_does_not_start_or_go_on_without_its_safety_monitor(lab: Lab) -> None:
    backend = HardwareBackend(hardware_config({**lab.config(), "bias_at_start": False}))
    backend.connect()
    try:
        assert backend.monitor is not None
        assert backend.monitor.process is not None
        monitor = backend.monitor.process
        assert monitor.poll() is None  # its own process, with its own rosbridge link
        wait_for(lambda: backend.mocap.latest() is not None and backend.robot.arm_state()[0] is not None)
        backend.prepare({"trial_id": "t"})  # ready: the trial may start
        monitor.kill()
        monitor.wait()

        def read_ticks() -> None:
            for _ in range(100):  # the loop notices within 50 ticks
                backend.read()

        with pytest.raises(DeviceError, match="safety monitor"):
            read_ticks()
        with pytest.raises(DeviceError, match="safety monitor"):
            backend.prepare({"trial_id": "t2"})
    finally:
        backend.disconnect()
    assert backend.monitor is None


def test_the_loops_timing_before_a_trial_sizes_the_timeout_or_refuses_it(
    lab: Lab, monkeypatch: pytest.MonkeyPatch
) -> None:
    from control.backends.hardware import backend as hw

    backend = HardwareBackend(
        hardware_config(
            {**lab.config(), "bias_at_start": False, "timing": {"probe_s": 0.5, "timeout_missed_cycles": 25}}
        )
    )
    backend.connect()
    try:
        wait_for(lambda: backend.mocap.latest() is not None and backend.robot.arm_state()[0] is not None)
        probed: list[float] = []
        late = [0.0001] * 250  # 25 cycles of 2.1 ms: 52.5 ms

        def probe(seconds: float) -> list[float]:
            probed.append(seconds)
            return late

        monkeypatch.setattr(hw, "probe_loop", probe)
        backend.prepare({"trial_id": "t"})
        assert probed == [0.5]
        assert backend.robot.active_timeout_s == pytest.approx(0.0525)
        late[:] = [0.0004] * 250  # a machine waking the loop 0.4 ms late (no miss): 25 cycles of 2.4 ms
        backend.prepare({"trial_id": "t2"})
        assert backend.robot.active_timeout_s == pytest.approx(0.06)
        assert backend.robot.timeout_seen["left"][0] == pytest.approx(0.06)  # published and read back
        assert backend.status()["timing_before_trial"]["joint_command_timeout_s"] == pytest.approx(0.06)
        late[:] = [0.0001] * 235 + [0.004] * 15  # 30 misses a second, over the budget of 25
        with pytest.raises(
            DeviceError, match=r"deadline misses a second, budget 25\): this machine cannot keep the loop now; no trial"
        ):
            backend.prepare({"trial_id": "t3"})
        assert len(probed) == 2 + 3  # three probes, all over the budget, before the refusal
        late[:] = [0.0] * 250
        backend.prepare({"trial_id": "t4"})  # quiet again: 25 cycles of 2 ms, the 50 ms floor
        assert backend.robot.active_timeout_s == pytest.approx(0.05)
        busy = [[0.0001] * 235 + [0.004] * 15, [0.0] * 250]  # one busy moment, then quiet: it passes
        monkeypatch.setattr(hw, "probe_loop", lambda seconds: busy.pop(0))
        backend.prepare({"trial_id": "t5"})
        assert backend.status()["timing_before_trial"]["probes"] == 2
    finally:
        backend.disconnect()


def test_a_dry_run_needs_no_safety_monitor(lab: Lab) -> None:
    backend = HardwareBackend(hardware_config(lab.config()), dry_run=True)
    backend.connect()
    try:
        assert backend.monitor is None
    finally:
        backend.disconnect()


def test_a_measured_base_watchdog_above_the_limit_refuses_a_trial(tmp_path: Path) -> None:
    from control.backends.hardware.watchdog import refusal, result_path

    config = tmp_path / "hardware.toml"
    assert refusal(config, 0.6) is None  # never measured: the status says so, the trial may start
    result_path(config).write_text(json.dumps({"watchdog_s": 0.8, "measured_at": "then"}))
    reason = refusal(config, 0.6)
    assert reason is not None
    assert reason.startswith("the base's command watchdog was measured at 0.80 s (limit 0.60 s")
    result_path(config).write_text(json.dumps({"watchdog_s": 0.53, "measured_at": "then"}))
    assert refusal(config, 0.6) is None


@pytest.mark.parametrize(
    ("position", "quaternion", "match"),
    [
        ((0.5, 0.2, 0.85), (0.0, 0.0, 0.0, 1.0), None),  # carried at hip height, level
        ((0.5, 0.2, 0.85), (0.0, 0.0, math.sin(0.6), math.cos(0.6)), None),  # turned: still level
        ((500.0, 200.0, 850.0), (0.0, 0.0, 0.0, 1.0), "850.000 m height"),  # millimetres read as metres
        (
            (0.5, -0.85, 0.2),
            (math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4)),
            "tilted 90 degrees",
        ),  # Y-up read as Z-up
    ],
)
def test_a_board_pose_that_cannot_be_the_board_names_the_units_or_the_up_axis(
    position: tuple[float, ...], quaternion: tuple[float, ...], match: str | None
) -> None:
    from control.backends.hardware.mocap import board_pose_problem
    from control.types import PoseSample

    problem = board_pose_problem(
        PoseSample(t=0.0, position_m=np.array(position), quaternion_xyzw=np.array(quaternion), seq=1)
    )
    if match is None:
        assert problem is None
    else:
        assert problem is not None
        assert match in problem


def test_a_sensor_frame_that_is_a_reflection_is_refused() -> None:
    raw = {
        "netft": {"left": {"host": "a", "rotation_b": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}, "right": {"host": "b"}},
        "mocap": {"host": "m", "rigid_body_id": 1},
        "ros": {"url": "ws://r:9090"},
    }
    with pytest.raises(ConfigError, match=r"hardware.netft.left.rotation_b is a reflection"):
        hardware_config(raw)


def test_the_grips_wrench_caps_are_the_hardware_trials_safety_limits() -> None:
    raw = {
        "netft": {"left": {"host": "a"}, "right": {"host": "b"}},
        "mocap": {"host": "m", "rigid_body_id": 1},
        "ros": {"url": "ws://r:9090"},
    }
    backend = HardwareBackend(hardware_config({**raw, "arm_safety": {"grip_force_cap_n": 90.0}}))
    limits = backend.safety_config()
    assert limits.max_force_n == 90.0
    assert limits.max_torque_nm == 25.0
    assert (
        HardwareBackend(hardware_config(raw)).safety_config().max_force_n == 120.0
    )  # the default, chosen for a person
    with pytest.raises(ConfigError, match="grip_force_cap_n"):
        hardware_config({**raw, "arm_safety": {"grip_force_cap_n": 200.0}})


def test_a_grip_pulled_beyond_its_cap_stops_the_trial() -> None:
    from control.safety import SafetyLayer
    from control.types import BaseTwist, Command, Observation, PoseSample, WrenchSample

    raw = {
        "netft": {"left": {"host": "a"}, "right": {"host": "b"}},
        "mocap": {"host": "m", "rigid_body_id": 1},
        "ros": {"url": "ws://r:9090"},
    }
    safety = SafetyLayer(HardwareBackend(hardware_config(raw)).safety_config())
    pose = PoseSample(
        t=0.0, position_m=np.array([0.0, 0.0, 0.85]), quaternion_xyzw=np.array([0.0, 0.0, 0.0, 1.0]), seq=1
    )

    def obs(force: float, seq: int) -> Observation:
        ft = {
            side: WrenchSample(t=0.0, force_n=np.array([force, 0.0, 0.0]), torque_nm=np.zeros(3), seq=seq)
            for side in ("left", "right")
        }
        return Observation(
            t=0.0,
            ft=ft,
            sensor_positions_b={},
            pose=pose,
            joints=None,
            base_twist=BaseTwist(),
            base_pose_world=np.zeros(3),
        )

    safety.filter(obs(119.0, 1), Command(), 0.002)
    assert not safety.stopped
    safety.filter(obs(121.0, 2), Command(), 0.002)
    assert safety.stopped
    assert "121.0 N > 120.0 N" in safety.events[0].detail


def test_the_leaders_tablet_is_asked_on_a_thread_of_its_own_until_it_says_this_trial_is_done() -> None:
    """The backend's one way to hear the leader's "done" (under comanip serve as under comanip
    hardware run): a thread asks the tablet, and the loop reads a flag. A tablet that does not
    answer is asked again; a "done" of another trial is not this one's."""
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    from control.backends.hardware.backend import Tablet, _DoneWatch

    answers = [
        None,
        {"trial_id": "OTHER", "done": True},
        {"trial_id": "T1", "done": False},
        {"trial_id": "T1", "done": True},
    ]
    asked: list[int] = []

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            asked.append(1)
            answer = answers[min(len(asked) - 1, len(answers) - 1)]
            if answer is None:  # a tablet that fails once
                self.send_error(500)
                return
            body = json.dumps(answer).encode()
            self.send_response(200)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: Any) -> None:
            return None

    http = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=http.serve_forever, daemon=True).start()
    try:
        watch = _DoneWatch(Tablet(f"http://127.0.0.1:{http.server_address[1]}"), "T1", every_s=0.01)
        assert watch.said.wait(10.0)
        watch.close()
        assert len(asked) == 4  # it stopped asking once told
    finally:
        http.shutdown()
        http.server_close()


def test_the_stale_data_limits_come_from_the_hardware_file_within_their_bounds(lab: Lab) -> None:
    """``stale_ft_s`` and ``stale_pose_s`` (default 0.05 s) set the safety layer's stale-data stops,
    from 5 ticks to half a second."""
    assert HardwareBackend(hardware_config(lab.config())).safety_config().stale_pose_s == 0.05
    backend = HardwareBackend(hardware_config(lab.config(stale_ft_s=0.02, stale_pose_s=0.1)))
    safety = backend.safety_config()
    assert (safety.stale_ft_s, safety.stale_pose_s) == (0.02, 0.1)
    assert safety.max_force_n == backend.config.arm_safety.grip_force_cap_n  # the grip caps kept
    for bad in ({"stale_ft_s": 0.001}, {"stale_pose_s": 2.0}):
        with pytest.raises(ConfigError, match=r"within 0.01-0.5 s"):
            hardware_config(lab.config(**bad))
