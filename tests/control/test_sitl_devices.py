"""The SITL lab's devices on their own: rosbridge's queues and latency, Baxter's command timeout
on the robot's clock."""

from __future__ import annotations

import json
import threading
import time
from typing import Any

import numpy as np

from control.config import ArmConfig
from control.sitl.baxter import TORQUE_MODE, SitlBaxter
from control.sitl.devices import ROBOT_TOPICS, RosbridgeServer, check_robot_message


def _wait(predicate: Any, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def test_rosbridge_queues_each_topic_as_its_publisher_was_advertised_and_replays_it_after_a_stall() -> None:
    from websockets.sync.client import connect

    got: list[tuple[str, int, float]] = []
    lock = threading.Lock()

    def on_publish(topic: str, kind: str, msg: dict[str, Any]) -> str | None:
        with lock:
            got.append((topic, int(msg["data"]), time.monotonic()))
        return None

    ros = RosbridgeServer(on_publish, latency_s=0.02)
    try:
        with connect(ros.url) as ws:
            ws.send(json.dumps({"op": "advertise", "topic": "/newest", "type": "std_msgs/Float64", "queue_size": 1}))
            ws.send(
                json.dumps({"op": "advertise", "topic": "/all", "type": "std_msgs/Float64"})
            )  # rosbridge's default: 100
            sent = time.monotonic()
            ws.send(json.dumps({"op": "publish", "topic": "/all", "msg": {"data": -1}}))
            assert _wait(lambda: len(got) == 1)
            assert got[0][2] - sent >= 0.02  # no sooner than the link's latency
            ros.stall(0.3)
            for i in range(150):
                ws.send(json.dumps({"op": "publish", "topic": "/newest", "msg": {"data": i}}))
                ws.send(json.dumps({"op": "publish", "topic": "/all", "msg": {"data": i}}))
            assert _wait(lambda: ros.stats()["delivered"] == 1 + 1 + 100)
            time.sleep(0.05)
        with lock:
            newest = [v for topic, v, _ in got if topic == "/newest"]
            everything = [v for topic, v, _ in got if topic == "/all"]
        assert newest == [149]  # queue_size 1: only the newest survives the stall
        assert everything == [-1, *range(50, 150)]  # 100 queued, in order: the oldest 50 dropped
        stats = ros.stats()
        assert stats["dropped_from_queues"] == 149 + 50
        assert stats["largest_burst_after_stall"] == 100
    finally:
        ros.close()


def test_the_robots_side_refuses_malformed_commands_and_topics_of_another_type() -> None:
    """One check for the SITL lab and the hardware tests: what Baxter and the base accept."""
    from websockets.sync.client import connect

    from control.backends.hardware.arms import JOINTS

    names = [f"left_{j}" for j in JOINTS]
    topic = "/robot/limb/left/joint_command"
    assert (
        check_robot_message(topic, "baxter_core_msgs/JointCommand", {"mode": 3, "names": names, "command": [0.0] * 7})
        is None
    )
    assert "7 finite numbers" in str(
        check_robot_message(
            topic, "baxter_core_msgs/JointCommand", {"mode": 3, "names": names, "command": [None] + [0.0] * 6}
        )
    )  # a NaN, as rosbridge sends it
    assert "left arm's seven joints" in str(
        check_robot_message(
            topic, "baxter_core_msgs/JointCommand", {"mode": 3, "names": names[::-1], "command": [0.0] * 7}
        )
    )
    assert "Baxter's" in str(
        check_robot_message(topic, "baxter_core_msgs/JointCommand", {"mode": 7, "names": names, "command": [0.0] * 7})
    )
    assert "positive" in str(
        check_robot_message("/robot/limb/left/joint_command_timeout", "std_msgs/Float64", {"data": 0.0})
    )
    assert "Twist" in str(
        check_robot_message(
            "/cmd_vel",
            "geometry_msgs/Twist",
            {"linear": {"x": 0.1, "y": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.0}},
        )
    )
    assert (
        check_robot_message(
            "/cmd_vel",
            "geometry_msgs/Twist",
            {"linear": {"x": 0.1, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.3}},
        )
        is None
    )

    ros = RosbridgeServer(lambda topic, kind, msg: None, topic_types=ROBOT_TOPICS)
    try:
        with connect(ros.url) as ws:
            ws.send(json.dumps({"op": "subscribe", "topic": "/robot/joint_states", "type": "std_msgs/Float64"}))
            reply = json.loads(ws.recv(timeout=5.0))
        assert (reply["op"], reply["level"]) == ("status", "error")
        assert ros.errors == ["subscribe: /robot/joint_states is of type sensor_msgs/JointState, not std_msgs/Float64"]
    finally:
        ros.close()


def test_baxters_command_timeout_runs_on_the_robots_clock() -> None:
    baxter = SitlBaxter(ArmConfig(), torque_bandwidth_hz=0.0)
    baxter.set_timeout("left", 0.05)
    baxter.set_timeout("right", 0.05)
    q, qd, g = np.zeros(14), np.zeros(14), np.zeros(14)
    baxter.now = 10.0
    baxter.effort(q, qd, g)
    for side in ("left", "right"):
        assert baxter.command(side, TORQUE_MODE, [1.0] * 7, 10.0) is None
    baxter.now = 10.049  # however long the lab itself took to get here on the wall clock
    tau = baxter.effort(q, qd, g)
    assert baxter.modes() == {"left": "torque", "right": "torque"}
    np.testing.assert_allclose(tau, 1.0)
    baxter.now = 10.051
    baxter.effort(q, qd, g)
    assert baxter.modes() == {"left": "hold", "right": "hold"}


def test_a_lab_that_falls_behind_the_wall_clock_does_not_time_out_a_command_that_arrived_in_time() -> None:
    from control.backends.hardware.arms import JOINTS
    from control.sitl.lab import SitlLab

    lab = SitlLab(seed=0)
    try:
        dt = lab.config.physics.dt_s

        def tick() -> None:
            lab.tick_due_s += dt  # the world thread's schedule, kept here by hand
            lab._tick(dt)

        lab.tick_due_s = 1.0
        tick()
        for side in ("left", "right"):
            assert (
                lab._on_publish(f"/robot/limb/{side}/joint_command_timeout", "std_msgs/Float64", {"data": 0.05}) is None
            )
            msg = {"mode": TORQUE_MODE, "names": [f"{side}_{j}" for j in JOINTS], "command": [0.0] * 7}
            assert lab._on_publish(f"/robot/limb/{side}/joint_command", "baxter_core_msgs/JointCommand", msg) is None
        time.sleep(0.12)  # the world thread held up (a busy machine): 120 ms of wall time, one tick of the robot's
        tick()
        assert lab.baxter.modes() == {"left": "torque", "right": "torque"}
        for _ in range(round(0.05 / dt) + 1):  # 50 ms of the robot's own time without a command
            tick()
        assert lab.baxter.modes() == {"left": "hold", "right": "hold"}
    finally:
        lab.stop()


def test_baxters_actuators_lag_the_torque_demand_and_position_moves_keep_the_sdks_speed_ratio() -> None:
    from control.sitl.baxter import MAX_JOINT_SPEED_RADPS, POSITION_MODE, POSITION_SPEED_RATIO

    dt = 0.002
    q, qd, g = np.zeros(14), np.zeros(14), np.zeros(14)
    instant = SitlBaxter(ArmConfig(), dt_s=dt, torque_bandwidth_hz=0.0)
    lagged = SitlBaxter(ArmConfig(), dt_s=dt, torque_bandwidth_hz=25.0)
    for baxter in (instant, lagged):
        baxter.now = 0.0
        baxter.effort(q, qd, g)
        baxter.command("left", TORQUE_MODE, [10.0] * 7, 0.0)
    assert instant.effort(q, qd, g)[0] == 10.0
    first = lagged.effort(q, qd, g)[0]
    assert first == np.float64(10.0 * (1.0 - np.exp(-2.0 * np.pi * 25.0 * dt)))  # a first-order lag's first step
    for _ in range(round(1.0 / (2.0 * np.pi * 25.0) / dt) - 1):  # one time constant (6.4 ms)
        tau = lagged.effort(q, qd, g)[0]
    assert 5.5 < tau < 7.0  # about 63 %
    # A position command 0.5 rad away: the servo's set point moves at 0.3 x 2.0 rad/s.
    instant.command("left", POSITION_MODE, [0.5] + [0.0] * 6, 0.0)
    for _ in range(100):
        instant.effort(q, qd, g)
    step = MAX_JOINT_SPEED_RADPS[0] * POSITION_SPEED_RATIO * dt
    np.testing.assert_allclose(instant.sides["left"].setpoint[0], 100 * step)
    assert instant.sides["left"].setpoint[0] < 0.5
