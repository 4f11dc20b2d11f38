"""The software-in-the-loop lab: the pybullet lab behind the real devices' protocols.

    comanip sitl --out sitl/ --seed 1 --natnet-version 4.1     # writes sitl/hardware.toml, serves until stopped
    comanip sitl --out sitl/ --mocap cortex                     # Motion Analysis Cortex instead of Motive

Baxter on its base, the board and a simulated leader run in real time at 500 Hz; the hardware
backend reaches them only through two Net F/T boxes, motion capture (Motive's NatNet, or Motion
Analysis Cortex with ``--mocap cortex``) and rosbridge
(:mod:`control.sitl.devices`), exactly as it reaches the lab's devices. What Baxter and the base do
with commands is :mod:`control.sitl.baxter`.

A trial, as the paper runs one ("PHRI Co-Manipulation Study"): between trials the board lies on
its rest stand, the robot holding its end and the leader's hands off. The leader's tablet
(``PUT /task`` on the control port) shows the next task: the lab is laid out anew with the board
on the rest at the task's start (the leader's participant and the sensors' noise drawn from the
trial's seed as in ``comanip sim trial``), and the tablet reports ``ready``; the hardware backend
biases the F/T boxes at that resting load. ``POST /task/go`` starts it: the leader lifts (the
rest's support fades over ``LIFT_S``) and performs the task, and says "done" when it sees the
board settled at the goal. Its "done" shows on the tablet (``GET /task``), where the hardware
backend reads it (under ``comanip serve`` and ``comanip hardware run`` alike). ``DELETE /task``
puts the board back on its rest.

Faults (``--fault NAME[:ARG][@SECONDS]``, seconds after the next trial starts, or ``POST /fault``
at once), each cleared by ``POST /clear``:

    kill-worker           SIGKILL to the control process (the one that showed the task on the tablet)
    term-worker           SIGTERM to it
    stall-worker:SECONDS  SIGSTOP to it, SIGCONT SECONDS later (a frozen or swapped-out process)
    starve-cpu:N          N busy processes beside it until cleared (a loaded machine)
    stall-rosbridge:SECONDS  rosbridge's link to the robot holds every message that long, then
                          delivers what each topic queued (its advertised queue_size) at once
    joint-states-stop     Baxter stops publishing the arms' joint states (head and grippers go on)
    null-effort           the arms' joint states carry null efforts (rosbridge's NaN)
    drop-websocket        every rosbridge connection is closed
    refuse-type:TYPE      rosbridge cannot load TYPE (status errors; e.g. baxter_core_msgs/JointCommand)
    silence-netft:SIDE    the F/T box of SIDE (left, right) stops sending
    restart-rdt:SIDE      that box begins a new RDT stream at sequence 1
    wrap-rdt              both boxes' next stream begins 25 records before the uint32 sequence wraps
    ignore-start:N        each box ignores the next N start requests
    lose-body             motion capture loses the board (Motive: untracked; Cortex: no marker seen)
    reset-frames          motion capture's frame counter begins again at 1
    robot-disable         Baxter is disabled (/robot/state enabled = false)
    robot-estop           Baxter's e-stop button is pressed (/robot/state stopped = true)

For each fault the lab measures how long after it the robot was safe: both arms in position hold
and the base's achieved twist at zero (``GET /status``, ``faults``). ``robot-disable`` and
``robot-estop`` power Baxter's motors off, as on the robot: the arms do not hold but fall
(``arms_off_after_s``), and the robot's end of the board drops.
"""

from __future__ import annotations

import contextlib
import gc
import json
import math
import os
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from control.backends.hardware.arms import BAXTER_JOINT_LIMITS_RAD, BAXTER_NEUTRAL_RAD, JOINTS
from control.backends.hardware.netft import SEQ_MODULUS
from control.backends.sim.lab import SimLab
from control.config import GRAVITY_MPS2, LabConfig
from control.errors import ConfigError
from control.humans.leader import HumanLeader
from control.humans.params import ParticipantParams
from control.load import spin, stop
from control.sitl.baxter import DEFAULT_TORQUE_BANDWIDTH_HZ, SIDES, SitlBase, SitlBaxter
from control.sitl.devices import (
    ROBOT_TOPICS,
    CortexServer,
    NatNetServer,
    NetFTBox,
    RosbridgeServer,
    check_robot_message,
)
from control.tasks import Task, make_task
from control.trial import trial_streams
from control.types import BaseTwist

LIFT_S = 0.5
SETTLE_S = 0.3
REST_STIFFNESS_NPM = 20000.0
REST_DAMPING_NSPM = 600.0
JOINT_STATES_HZ = 100.0
OTHER_JOINTS_HZ = 50.0
ROBOT_STATE_HZ = 20.0
ODOM_HZ = 50.0
FAULTS = (
    "joint-states-stop",
    "null-effort",
    "drop-websocket",
    "refuse-type",
    "silence-netft",
    "restart-rdt",
    "wrap-rdt",
    "ignore-start",
    "lose-body",
    "reset-frames",
    "robot-disable",
    "robot-estop",
    "kill-worker",
    "term-worker",
    "stall-worker",
    "starve-cpu",
    "stall-rosbridge",
)
# The control process's faults act on the process that showed the trial on the tablet (its pid
# comes with the task, ``control_pid``).
PROCESS_FAULTS = ("kill-worker", "term-worker", "stall-worker")
ARM_STARTS = ("paper", "neutral", "random")
MOCAP_SYSTEMS = ("natnet", "cortex")  # comanip sitl --mocap
# Sensor axes in the board frame (the backend's rotation_b): the right box is mounted upside
# down, so the path through a rotated sensor frame is exercised on every trial.
SENSOR_ROTATIONS = {"left": np.eye(3), "right": np.diag([1.0, -1.0, -1.0])}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, PermissionError):
        return False
    return True


def parse_fault(text: str) -> tuple[str, str | None, float | None]:
    """``NAME[:ARG][@SECONDS]`` -> (name, arg, seconds). Raises ConfigError naming the problem."""
    at: float | None = None
    if "@" in text:
        text, _, when = text.partition("@")
        try:
            at = float(when)
        except ValueError:
            raise ConfigError(f"--fault: {when!r} is not a number of seconds") from None
        if not math.isfinite(at) or at < 0:
            raise ConfigError(f"--fault: the time must be >= 0 s, got {when}")
    name, _, arg = text.partition(":")
    if name not in FAULTS:
        raise ConfigError(f"--fault: unknown fault {name!r}; known: {', '.join(FAULTS)}")
    if name in ("refuse-type", "ignore-start") and not arg:
        raise ConfigError(f"--fault {name} needs an argument ({name}:{'TYPE' if name == 'refuse-type' else 'N'})")
    if name in ("silence-netft", "restart-rdt") and arg not in SIDES:
        raise ConfigError(f"--fault {name} needs a side: {name}:left or {name}:right")
    if name == "ignore-start" and not arg.isdigit():
        raise ConfigError(f"--fault ignore-start:N needs a whole number, got {arg!r}")
    if name == "starve-cpu" and not (arg.isdigit() and 1 <= int(arg) <= 64):
        raise ConfigError(f"--fault starve-cpu:N needs a number of busy processes (1-64), got {arg!r}")
    if name in ("stall-worker", "stall-rosbridge"):
        try:
            stall = float(arg)
        except ValueError:
            raise ConfigError(f"--fault {name}:SECONDS needs a number of seconds, got {arg!r}") from None
        if not 0.0 < stall <= 60.0:
            raise ConfigError(f"--fault {name}:SECONDS must be within 0-60 s, got {arg!r}")
    return name, arg or None, at


@dataclass
class FaultRecord:
    name: str
    arg: str | None
    t: float
    arms_hold_after_s: float | None = None
    base_zero_after_s: float | None = None
    # Baxter's motors powered off (disabled, e-stopped): the arms do not hold, they fall.
    arms_off_after_s: float | None = None

    def to_json(self) -> dict[str, Any]:
        arms = self.arms_hold_after_s if self.arms_hold_after_s is not None else self.arms_off_after_s
        safe = None if arms is None or self.base_zero_after_s is None else max(arms, self.base_zero_after_s)
        return {
            "name": self.name,
            "arg": self.arg,
            "t_monotonic": self.t,
            "arms_hold_after_s": self.arms_hold_after_s,
            "arms_off_after_s": self.arms_off_after_s,
            "base_zero_after_s": self.base_zero_after_s,
            "safe_after_s": safe,
        }


@dataclass
class TabletTask:
    trial_id: str
    task: Task
    seed: int
    participant: dict[str, Any] | None
    metadata: dict[str, Any] = field(default_factory=dict)
    ready: bool = False
    go_t: float | None = None
    done: bool = False
    done_t: float | None = None
    ready_at: float = math.inf
    go_t_lab: float = 0.0


class SitlLab:
    """The world thread and every device; see the module docstring."""

    def __init__(
        self,
        *,
        seed: int = 0,
        natnet_version: tuple[int, int] = (3, 1),
        mocap: str = "natnet",
        config: LabConfig | None = None,
        arm_start: str = "paper",
        base_watchdog_s: float = 0.5,
        gravity_error: float = 0.0,
        ros_latency_s: float = 0.001,
        timing_probe_s: float = 0.5,
        torque_bandwidth_hz: float = DEFAULT_TORQUE_BANDWIDTH_HZ,
    ) -> None:
        if arm_start not in ARM_STARTS:
            raise ConfigError(f"--arm-start: unknown {arm_start!r}; known: {', '.join(ARM_STARTS)}")
        self.config = config or LabConfig()
        self.seed = seed
        self.arm_start = arm_start
        self.rng = np.random.default_rng(seed)
        if not 0.0 <= gravity_error <= 0.5:
            raise ConfigError(
                f"--gravity-error must be within 0-0.5 (a share of the gravity torque), got {gravity_error}"
            )
        if not 0.0 <= torque_bandwidth_hz <= 1000.0:
            raise ConfigError(f"--torque-bandwidth-hz must be within 0-1000 Hz (0: instant), got {torque_bandwidth_hz}")
        self.baxter = SitlBaxter(
            self.config.arm, gravity_error, dt_s=self.config.physics.dt_s, torque_bandwidth_hz=torque_bandwidth_hz
        )
        self.base = SitlBase(base_watchdog_s)
        rate = self.config.sensors.ft_rate_hz
        self.boxes = {side: NetFTBox(side, rng=self.rng, rate_hz=rate) for side in SIDES}
        if mocap not in MOCAP_SYSTEMS:
            raise ConfigError(f"--mocap: unknown {mocap!r}; known: {', '.join(MOCAP_SYSTEMS)}")
        self.mocap: NatNetServer | CortexServer = (
            NatNetServer(version=natnet_version) if mocap == "natnet" else CortexServer()
        )
        if not 0.0 <= ros_latency_s <= 0.1:
            raise ConfigError(f"--ros-latency-ms must be within 0-100 ms, got {1e3 * ros_latency_s:g}")
        self.ros = RosbridgeServer(self._on_publish, latency_s=ros_latency_s, topic_types=ROBOT_TOPICS)
        if not 0.0 <= timing_probe_s <= 10.0:
            raise ConfigError(f"--timing-probe-s must be within 0-10 s (0: no probe), got {timing_probe_s}")
        self.timing_probe_s = timing_probe_s  # written to [hardware.timing] probe_s
        self.lock = threading.RLock()
        self.lab: SimLab | None = None
        self.leader: HumanLeader | None = None
        self.task: TabletTask | None = None
        self.rest_level = 1.0
        self.rest_target = 1.0
        self.rest_height = 0.0
        self.world_t = 0.0
        self.sim_clock_s = 0.0  # the robot's own clock: the simulation's time, never reset
        self.pending: list[tuple[float | None, str, str | None]] = []  # (due monotonic or None = after go + s)
        self.after_go: list[tuple[float, str, str | None]] = []
        self.faults: list[FaultRecord] = []
        self.control_pid: int | None = None
        self.push: tuple[np.ndarray, float, str] | None = (
            None  # (force in the board frame, until, where: handles | middle)
        )
        self.starvers: list[subprocess.Popen[bytes]] = []
        self.flags: dict[str, Any] = {
            "joint_states_stop": False,
            "null_effort": False,
            "enabled": True,
            "stopped": False,
        }
        self.arms_hold_since: float | None = None
        self.arms_off_since: float | None = None
        self.base_zero_since: float | None = None
        self.overruns = 0
        self.ticks = 0
        self.last_leader: dict[str, Any] | None = None  # the last trial's leader.experience()
        self.running = False
        self.thread: threading.Thread | None = None
        self._rebuild: TabletTask | None = None
        self._last_seq: dict[str, int] = {}
        self.layout: dict[str, Any] = {}
        # Motive's clock (its frames' timestamps): the wall time each world tick was due, in
        # seconds since the lab started, as a camera system's hardware-timed frames keep it. (Not
        # the physics time: a starved lab that falls behind and re-anchors loses physics time,
        # which a real Motive never does.)
        self._clock0 = time.perf_counter()
        self.tick_due_s = 0.0
        self._build(None)

    # -- the world -------------------------------------------------------------------------
    def _build(self, trial: TabletTask | None) -> None:
        """Lay the lab out anew: the board on its rest at the task's start, Baxter holding it."""
        cfg = self.config
        task = trial.task if trial else make_task("translation", "left")
        seed = trial.seed if trial else self.seed
        rng_leader, _rf, rng_noise_l, _rnf, rng_sensors = trial_streams(seed)
        params = (
            ParticipantParams.from_dict(trial.participant)
            if trial and trial.participant
            else ParticipantParams.sample(rng_leader)
        )
        sensor_seed = int(rng_sensors.integers(2**31))
        old = self.lab
        lab = SimLab(cfg, robot=True, seed=sensor_seed, grip_board=self.arm_start == "paper")
        lab.connect(task.start)
        if self.arm_start != "paper":
            pb = lab._pb
            if self.arm_start == "neutral":
                q = np.array(BAXTER_NEUTRAL_RAD * 2)
            else:
                lo = np.array([lim[0] for lim in BAXTER_JOINT_LIMITS_RAD] * 2)
                hi = np.array([lim[1] for lim in BAXTER_JOINT_LIMITS_RAD] * 2)
                q = self.rng.uniform(lo + 0.2 * (hi - lo), hi - 0.2 * (hi - lo))
            for j, v in zip(lab.arm_joints, q, strict=True):
                pb.resetJointState(lab.robot_id, j, float(v), physicsClientId=lab.client)
        lab.arm_effort = self.baxter.effort
        self.baxter.reset()
        self.base.reset()
        if old is not None:
            old.disconnect()
        # The world thread must not pause for a full collection of everything built so far.
        gc.collect()
        gc.freeze()
        with self.lock:
            self.lab = lab
            self.leader = HumanLeader(task, params, cfg.board, lab.height, rng_noise_l, lab.dt) if trial else None
            self.rest_level = self.rest_target = 1.0
            self.rest_height = float(lab.board_state.position[2])
            self.world_t = 0.0
            self._last_seq = {}
            base = lab.base_pose
            board = lab.board_state
            rt = board.rotation.T
            offset = rt @ (np.array([base[0], base[1], board.position[2]]) - board.position)
            self.layout = {
                "sensor_points_b": {
                    side: [float(v) for v in lab.sensor_points_b.get(side, np.zeros(3))] for side in SIDES
                },
                "base_offset_b": [float(offset[0]), float(offset[1]), 0.0],
                "base_yaw_rel_rad": float(base[2] - board.yaw),
            }

    def start(self) -> None:
        self.running = True
        self.thread = threading.Thread(target=self._run, name="sitl-world", daemon=True)
        self.thread.start()

    def stop(self) -> None:
        self.running = False
        self.stop_starving()
        if self.thread is not None:
            self.thread.join(timeout=2.0)
        for box in self.boxes.values():
            box.close()
        self.mocap.close()
        self.ros.close()
        if self.lab is not None:
            self.lab.disconnect()

    def _run(self) -> None:
        dt = self.config.physics.dt_s
        next_t = time.perf_counter()
        while self.running:
            rebuild = self._rebuild
            if rebuild is not None:
                self._build(rebuild)
                self._rebuild = None
                rebuild.ready_at = time.monotonic() + SETTLE_S
                next_t = time.perf_counter()
            self.tick_due_s = next_t + dt - self._clock0  # when this tick's step ends, on schedule
            self._tick(dt)
            next_t += dt
            delay = next_t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.05:
                self.overruns += 1
                next_t = time.perf_counter()

    def _tick(self, dt: float) -> None:
        now = time.monotonic()
        self._due_faults(now)
        with self.lock:
            lab, leader, trial = self.lab, self.leader, self.task
        assert lab is not None
        self.sim_clock_s += dt
        self.baxter.now = self.sim_clock_s
        self.baxter.enabled = bool(self.flags["enabled"])
        self.baxter.stopped = bool(self.flags["stopped"])
        if trial is not None and not trial.ready and now >= trial.ready_at:
            trial.ready = True
        hands = []
        if leader is not None and trial is not None and trial.go_t is not None:
            hands.append(leader.step(lab.t - trial.go_t_lab, lab.board_state, lab.history))
            if leader.done and not trial.done:
                trial.done, trial.done_t = True, now
        push = self.push
        if push is not None and now < push[1] and leader is None:
            # An operator's push at the leader's handles (comanip hardware check --frames).
            m = lab.board_state.m
            f = push[0]
            world = (
                np.array(
                    [
                        m[0] * f[0] + m[1] * f[1] + m[2] * f[2],
                        m[3] * f[0] + m[4] * f[1] + m[5] * f[2],
                        m[6] * f[0] + m[7] * f[1] + m[8] * f[2],
                    ]
                )
                / 2.0
            )
            points = (
                self.config.board.handle_points_b(-1)
                if push[2] == "handles"
                else np.array([[0.0, 0.1, 0.0], [0.0, -0.1, 0.0]])
            )
            p = lab.board_state.p
            world_points = np.array(
                [
                    [
                        p[0] + m[0] * b[0] + m[1] * b[1] + m[2] * b[2],
                        p[1] + m[3] * b[0] + m[4] * b[1] + m[5] * b[2],
                        p[2] + m[6] * b[0] + m[7] * b[1] + m[8] * b[2],
                    ]
                    for b in points
                ]
            )
            hands.append((np.array([world, world]), world_points))
        self._rest(lab, dt)
        command = (
            self.base.current(self.sim_clock_s) if self.baxter.enabled and not self.baxter.stopped else BaseTwist()
        )
        lab.step(hands, command)
        self.ticks += 1
        self._publish(lab)
        self._track_safety(lab, now)

    def _rest(self, lab: SimLab, dt: float) -> None:
        """The rest stand under the board's centre: it carries the board's weight, fading out
        over LIFT_S once the leader lifts and back in when the trial is over."""
        step = dt / LIFT_S
        self.rest_level = (
            min(self.rest_target, self.rest_level + step)
            if self.rest_target > self.rest_level
            else max(self.rest_target, self.rest_level - step)
        )
        if self.rest_level <= 0.0:
            return
        board = lab.board_state
        lift = self.rest_level * (
            lab.board_mass * GRAVITY_MPS2
            + REST_STIFFNESS_NPM * (self.rest_height - board.position[2])
            - REST_DAMPING_NSPM * board.velocity[2]
        )
        lab.apply_hand_forces(np.array([[0.0, 0.0, max(lift, 0.0)]]), board.position.reshape(1, 3))

    def _publish(self, lab: SimLab) -> None:
        if not lab.grips:  # arms free of the board (--arm-start neutral|random): the sensors read no load
            for side, model in lab.ft_models.items():
                sample = model.sample(lab.t, np.zeros(6))
                if sample is not None:
                    lab.last_ft[side] = sample
        for side, box in self.boxes.items():
            sample = lab.last_ft.get(side)
            if sample is not None and self._last_seq.get(side) != sample.seq:
                self._last_seq[side] = sample.seq
                wrench_b = np.concatenate([sample.force_n, sample.torque_nm])
                rot = SENSOR_ROTATIONS[side]
                box.publish(np.concatenate([rot.T @ wrench_b[:3], rot.T @ wrench_b[3:]]))
        pose = lab.last_pose
        if pose is not None and self._last_seq.get("mocap") != pose.seq:
            self._last_seq["mocap"] = pose.seq
            self.mocap.publish(pose.position_m, pose.quaternion_xyzw, self.tick_due_s - (lab.t - pose.t))
        every = max(1, round(1.0 / (JOINT_STATES_HZ * lab.dt)))
        if self.ticks % every == 0 and lab.last_joints is not None and not self.flags["joint_states_stop"]:
            j = lab.last_joints
            effort = [math.nan] * 14 if self.flags["null_effort"] else j.tau_nm.tolist()
            names = [f"{side}_{n}" for side in SIDES for n in JOINTS]
            self.ros.publish(
                "/robot/joint_states",
                {"name": names, "position": j.q_rad.tolist(), "velocity": j.qd_radps.tolist(), "effort": effort},
            )
        other = max(1, round(1.0 / (OTHER_JOINTS_HZ * lab.dt)))
        if self.ticks % other == 0:
            self.ros.publish(
                "/robot/joint_states", {"name": ["head_pan"], "position": [0.0], "velocity": [0.0], "effort": [0.0]}
            )
            for side in SIDES:
                self.ros.publish(
                    "/robot/joint_states",
                    {"name": [f"{side}_gripper"], "position": [0.02], "velocity": [0.0], "effort": [0.0]},
                )
        odom_every = max(1, round(1.0 / (ODOM_HZ * lab.dt)))
        if self.ticks % odom_every == 0:
            # The base driver's odometry (nav_msgs/Odometry): its achieved twist, in its own frame.
            v = lab.base_twist
            twist = {
                "linear": {"x": v.vx_mps, "y": v.vy_mps, "z": 0.0},
                "angular": {"x": 0.0, "y": 0.0, "z": v.wz_radps},
            }
            self.ros.publish(
                "/odom", {"header": {"frame_id": "odom"}, "child_frame_id": "base_link", "twist": {"twist": twist}}
            )
        state_every = max(1, round(1.0 / (ROBOT_STATE_HZ * lab.dt)))
        if self.ticks % state_every == 0:
            stopped = bool(self.flags["stopped"])
            self.ros.publish(
                "/robot/state",
                {
                    "enabled": bool(self.flags["enabled"]) and not stopped,
                    "stopped": stopped,
                    "error": False,
                    "estop_button": 1 if stopped else 0,
                    "estop_source": 0,
                },
            )

    def _track_safety(self, lab: SimLab, now: float) -> None:
        modes = self.baxter.modes().values()
        held = all(mode in ("hold", "position") for mode in modes)
        off = all(mode == "off" for mode in modes)
        still = float(np.linalg.norm(lab.base_twist.as_array())) < 1e-3
        self.arms_hold_since = (self.arms_hold_since or now) if held else None
        self.arms_off_since = (self.arms_off_since or now) if off else None
        self.base_zero_since = (self.base_zero_since or now) if still else None
        for fault in self.faults:
            if fault.arms_hold_after_s is None and held:
                fault.arms_hold_after_s = round(now - fault.t, 4)
            if fault.arms_off_after_s is None and off:
                fault.arms_off_after_s = round(now - fault.t, 4)
            if fault.base_zero_after_s is None and still:
                fault.base_zero_after_s = round(now - fault.t, 4)

    # -- commands from rosbridge -----------------------------------------------------------
    def _on_publish(self, topic: str, kind: str, msg: dict[str, Any]) -> str | None:
        # Baxter's command timeout and the base's watchdog run on the robot's own clock: the
        # simulation's (a lab that falls behind the wall clock does not time its commands out).
        now = self.sim_clock_s
        error = check_robot_message(topic, kind, msg)
        if error is not None:
            return error
        parts = topic.split("/")
        if kind == "baxter_core_msgs/JointCommand":
            return self.baxter.command(parts[3], int(msg["mode"]), [float(v) for v in msg["command"]], now)
        if (
            kind == "std_msgs/Float64"
            and topic.endswith("/joint_command_timeout")
            and len(parts) == 5
            and parts[3] in SIDES
        ):
            self.baxter.set_timeout(parts[3], float(msg["data"]))
            return None
        if topic.endswith("/suppress_gravity_compensation") and len(parts) == 5 and parts[3] in SIDES:
            self.baxter.suppress_gravity(parts[3], now)
            return None
        if kind == "geometry_msgs/Twist":
            lin, ang = msg["linear"], msg["angular"]
            self.base.command(BaseTwist(float(lin["x"]), float(lin["y"]), float(ang["z"])), now)
            return None
        return None

    # -- the tablet ------------------------------------------------------------------------
    def show_task(self, body: dict[str, Any]) -> dict[str, Any]:
        try:
            task = make_task(str(body["task"]), str(body["direction"]), timeout_s=float(body.get("timeout_s", 40.0)))
            trial = TabletTask(
                trial_id=str(body["trial_id"]),
                task=task,
                seed=int(body.get("seed", self.seed)),
                participant=body.get("participant"),
                metadata=dict(body.get("metadata") or {}),
            )
            control_pid = None if body.get("control_pid") is None else int(body["control_pid"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(
                f"tablet: a task needs trial_id, task, direction (and may have seed, participant, timeout_s): {exc}"
            ) from None
        with self.lock:
            self.task = trial
            if control_pid is not None:
                self.control_pid = control_pid
        self._rebuild = trial
        return self.tablet_state()

    def go(self) -> dict[str, Any]:
        with self.lock:
            trial, lab = self.task, self.lab
            if trial is None or not trial.ready or lab is None:
                raise ConfigError("tablet: no task is ready")
            trial.go_t = time.monotonic()
            trial.go_t_lab = lab.t
            self.rest_target = 0.0
            for delay, name, arg in self.after_go:
                self.pending.append((trial.go_t + delay, name, arg))
            self.after_go.clear()
        return self.tablet_state()

    def push_board(self, body: dict[str, Any]) -> dict[str, Any]:
        """``POST /push {"force_n": [fx, fy, fz], "seconds": S, "at": "handles" | "middle"}``: an
        operator's push on the board, at the leader's handles or at the board's middle, in the
        board's frame (between trials only)."""
        try:
            force = np.array([float(v) for v in body["force_n"]], dtype=float)
            seconds = float(body.get("seconds", 2.0))
            at = str(body.get("at", "handles"))
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"push: needs force_n [fx, fy, fz] (N, board frame) and seconds: {exc}") from None
        if at not in ("handles", "middle"):
            raise ConfigError(f"push: at must be 'handles' (the leader's) or 'middle' (the board's), got {at!r}")
        if (
            force.shape != (3,)
            or not np.all(np.isfinite(force))
            or float(np.linalg.norm(force)) > 100.0
            or not 0.0 < seconds <= 10.0
        ):
            raise ConfigError("push: force_n must be 3 finite numbers of at most 100 N in all, seconds within 0-10")
        self.push = (force, time.monotonic() + seconds, at)
        return {"force_n": force.tolist(), "seconds": seconds, "at": at}

    def clear_task(self) -> dict[str, Any]:
        with self.lock:
            if self.leader is not None:
                self.last_leader = self.leader.experience()
            self.task = None
            self.leader = None
            self.rest_target = 1.0
        return self.tablet_state()

    def tablet_state(self) -> dict[str, Any]:
        trial = self.task
        if trial is None:
            return {"trial_id": None, "ready": False, "running": False, "done": False, "leader": self.last_leader}
        return {
            "trial_id": trial.trial_id,
            "task": trial.task.kind,
            "direction": trial.task.direction,
            "ready": trial.ready,
            "running": trial.go_t is not None and not trial.done,
            "done": trial.done,
            "done_after_s": None if trial.done_t is None or trial.go_t is None else round(trial.done_t - trial.go_t, 3),
            # What the simulated leader felt and did (its fine adjustments, whether it said done):
            # the lab's own record, which the hardware path cannot see; kept after the trial.
            "leader": None if self.leader is None else self.leader.experience(),
        }

    # -- faults ----------------------------------------------------------------------------
    def inject(
        self, name: str, arg: str | None = None, after_s: float | None = None, *, after_go: bool = False
    ) -> None:
        if after_go:
            self.after_go.append((after_s or 0.0, name, arg))
        else:
            self.pending.append((time.monotonic() + (after_s or 0.0), name, arg))

    def _due_faults(self, now: float) -> None:
        if not self.pending:
            return
        due = [p for p in self.pending if p[0] is not None and p[0] <= now]
        if not due:
            return
        self.pending = [p for p in self.pending if p not in due]
        for _, name, arg in due:
            self._apply(name, arg, now)

    def _apply(self, name: str, arg: str | None, now: float) -> None:
        if name == "joint-states-stop":
            self.flags["joint_states_stop"] = True
        elif name == "null-effort":
            self.flags["null_effort"] = True
        elif name == "drop-websocket":
            # Closing waits for each client's close frame: never in the world thread.
            threading.Thread(target=self.ros.drop_connections, name="sitl-drop", daemon=True).start()
        elif name == "refuse-type" and arg:
            self.ros.refused.add(arg)
        elif name == "silence-netft" and arg:
            self.boxes[arg].silent = True
        elif name == "restart-rdt" and arg:
            self.boxes[arg].jump_sequence(0)
        elif name == "wrap-rdt":
            for box in self.boxes.values():
                box.next_stream_seq = SEQ_MODULUS - 26
        elif name == "ignore-start" and arg:
            for box in self.boxes.values():
                box.ignore_starts = int(arg)
        elif name == "lose-body":
            self.mocap.untracked = True
        elif name == "reset-frames":
            self.mocap.reset_frames()
        elif name == "robot-disable":
            self.flags["enabled"] = False
        elif name == "robot-estop":
            self.flags["stopped"] = True
        elif name in PROCESS_FAULTS:
            self._signal_worker(name, arg)
        elif name == "starve-cpu" and arg:
            self._starve(int(arg))
        elif name == "stall-rosbridge":
            self.ros.stall(float(arg or 0.5))
        self.faults.append(FaultRecord(name, arg, now))

    def _signal_worker(self, name: str, arg: str | None) -> None:
        pid = self.control_pid
        if pid is None:
            return  # no control process has shown a task: nothing to act on
        sig = {"kill-worker": signal.SIGKILL, "term-worker": signal.SIGTERM, "stall-worker": signal.SIGSTOP}[name]
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, sig)
        if name == "stall-worker":
            timer = threading.Timer(float(arg or 1.0), lambda: os.kill(pid, signal.SIGCONT) if _alive(pid) else None)
            timer.daemon = True
            timer.start()

    def _starve(self, n: int) -> None:
        """N busy processes (lowest priority is not asked for: they compete as other work does)."""
        self.starvers += spin(n)

    def stop_starving(self) -> None:
        stop(self.starvers)
        self.starvers.clear()

    def clear(self) -> None:
        """Every fault off; the fault log, the arm statistics and the last leader's record emptied."""
        self.last_leader = None
        self.flags.update(joint_states_stop=False, null_effort=False, enabled=True, stopped=False)
        self.ros.refused.clear()
        for box in self.boxes.values():
            box.silent = False
            box.ignore_starts = 0
        self.mocap.untracked = False
        self.pending.clear()
        self.after_go.clear()
        self.faults.clear()
        self.baxter.clear_stats()
        self.stop_starving()

    def status(self) -> dict[str, Any]:
        lab = self.lab
        board = lab.board_state if lab else None
        now = time.monotonic()
        return {
            "t_monotonic": now,
            "ticks": self.ticks,
            "overruns": self.overruns,
            "sim_time_s": lab.t if lab else 0.0,
            "board": None
            if board is None
            else {
                "x": float(board.position[0]),
                "y": float(board.position[1]),
                "z": float(board.position[2]),
                "yaw": float(board.yaw),
            },
            "base_twist": None if lab is None else lab.base_twist.as_array().tolist(),
            "rest_level": self.rest_level,
            "arms": self.baxter.stats(),
            "arms_hold_since": self.arms_hold_since,
            "arms_off_since": self.arms_off_since,
            "base_zero_since": self.base_zero_since,
            "robot": {"enabled": self.flags["enabled"], "stopped": self.flags["stopped"]},
            "tablet": self.tablet_state(),
            "faults": [f.to_json() for f in self.faults],
            "devices": {
                "netft": {s: b.stats() for s, b in self.boxes.items()},
                "mocap": self.mocap.stats(),
                "rosbridge": self.ros.stats(),
                "base_commands": self.base.commands,
            },
        }

    def hardware_toml(self) -> str:
        """The hardware description of this lab, as a lab writes one for its devices."""
        lines = [
            "# Written by `comanip sitl`: the software-in-the-loop lab on loopback.",
            "[hardware]",
            f"base_offset_b = {json.dumps(self.layout['base_offset_b'])}",
            f"base_yaw_rel_rad = {self.layout['base_yaw_rel_rad']!r}",
            "",
            "[hardware.timing]",
            f"probe_s = {self.timing_probe_s!r}",
            "",
        ]
        for side, box in self.boxes.items():
            rot = SENSOR_ROTATIONS[side]
            lines += [
                f"[hardware.netft.{side}]",
                'host = "127.0.0.1"',
                f"port = {box.port}",
                f"http_port = {box.http_port}",
                f"position_b = {json.dumps(self.layout['sensor_points_b'][side])}",
                f"rotation_b = {json.dumps([[float(v) for v in row] for row in rot])}",
                "",
            ]
        lines += [
            *self.mocap.config_lines(),
            "",
            "[hardware.ros]",
            f'url = "{self.ros.url}"',
            'base_topic = "/cmd_vel"',
            "joint_command_timeout_s = 0.05",
            "",
        ]
        return "\n".join(lines)
