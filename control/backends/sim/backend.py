"""The pybullet lab behind the backend contract: Baxter follows, a simulated human leads.

``send(command)`` advances the world by one tick: the leader's hands act, the base follows the
command within the wheels' limits, the arms hold their impedance, the physics steps.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from control.backends.base import Backend, Sample
from control.backends.sim.lab import SimLab
from control.config import LabConfig
from control.humans.leader import HumanLeader
from control.results import TrialResult, pose_summary
from control.tasks import Task
from control.types import Command, FloatArray, Observation, PoseSample, WrenchSample


def sim_result(
    task: Task, lab: SimLab, leader: HumanLeader, modes: list[tuple[float, str]], extra: dict[str, Any]
) -> TrialResult:
    """A simulated trial's result from the lab's own record of it (its motion capture in memory)
    and the simulated leader."""
    poses = lab.channels.mocap
    t = np.array([p.t for p in poses])
    xyz = np.array([p.position_m for p in poses])
    quats = np.array([p.quaternion_xyzw for p in poses])
    summary = pose_summary(task, t, xyz, quats)
    board = lab.board_state
    goal = task.goal
    p = leader.params
    extra = {
        **extra,
        "leader_experience": leader.experience(),
        "leader_learned": {"cue_gain": p.cue_gain, "pace": p.pace, "firmness": p.firmness},
    }
    pos_err = math.hypot(board.position[0] - goal[0], board.position[1] - goal[1])
    ang_err = abs((board.yaw - goal[2] + math.pi) % (2 * math.pi) - math.pi)
    return TrialResult(
        task=task,
        status="completed" if leader.done else "aborted" if "abort_reason" in extra else "timeout",
        sim_time_s=lab.t,
        done_time_s=leader.done_t,
        completion_time_s=summary["completion_time_s"],
        final_position_error_m=pos_err,
        final_angle_error_rad=ang_err,
        avg_lateral_velocity_mps=summary["avg_lateral_velocity_mps"],
        avg_angular_velocity_radps=summary["avg_angular_velocity_radps"],
        samples=lab.channels.counts(),
        leader_corrections=leader.corrections,
        follower_modes=modes,
        trajectory=summary["trajectory"],
        extra=extra,
    )


class SimulatedLab(Backend):
    """What the pybullet lab's backends share over a trial's life: the simulation's own clock
    and step, its sensors recorded as each produces a new sample, the result from the lab's own
    record, the 3D view drawn from the world. One trial per backend: its end tears the world
    down."""

    splits_cpu = True
    lab: SimLab
    last_seq: dict[str, int]  # the newest recorded sample of each sensor (each is recorded once)

    @property
    def dt(self) -> float:  # type: ignore[override]
        return float(self.lab.dt)

    def start_trial_clock(self) -> None:
        return None  # the simulation's clock starts at 0 with the world

    def trial_time(self) -> float:
        return float(self.lab.t)

    def time_origin(self) -> float:
        return 0.0  # the simulation stamps its samples with its own clock, from the trial's start

    def samples(self, obs: Observation) -> Iterator[Sample]:
        last = self.last_seq
        for name, sample in obs.ft.items():
            if last.get(name) != sample.seq:
                last[name] = sample.seq
                yield WrenchSample.channel_of(name), sample
        if obs.pose is not None and last.get("mocap") != obs.pose.seq:
            last["mocap"] = obs.pose.seq
            yield PoseSample.CHANNEL, obs.pose

    def end_trial(self) -> None:
        self.disconnect()

    def result(self, leader: Any, modes: list[tuple[float, str]], extra: dict[str, Any]) -> dict[str, Any]:
        if not isinstance(leader, HumanLeader):
            return {}  # an interactive leader: no simulated "done" to measure from
        return sim_result(leader.task, self.lab, leader, modes, extra).to_json()

    def attach_view(self, view: Any, task: Any) -> None:
        view.show_task(task)
        if not view.mesh_nodes:
            # Baxter's meshes, read once (about half a second) before the loop's first tick.
            try:
                view.set_robot_meshes(self.lab.visual_parts())
            except Exception as exc:  # the view is a view: the trial runs without them
                print(
                    f"3D view: Baxter's meshes could not be read ({exc}); drawn as lines", file=sys.stderr, flush=True
                )

    def draw(self, view: Any, leader: Any) -> None:
        lab = self.lab
        due = view.due()
        meshes = bool(view.mesh_nodes)
        view.update(
            lab.board_state.position,
            np.asarray(lab.board_quat),
            lab.base_pose,
            lab.board_state.points_world(leader.points_b),
            lab.arm_polyline() if due and not meshes else None,
            link_frames=lab.link_frames(view.mesh_carriers) if due and meshes else None,
        )


class SimBackend(SimulatedLab):
    """Baxter in the pybullet lab with a simulated human leader at the other end.

    Args:
        config: the lab's configuration.
        seed: seeds sensor noise; the leader brings its own generator.
        leader_factory: builds the leader once the lab exists (it needs the board's height).
        start_pose: the board's start pose (x, y, theta) in the world.
    """

    def __init__(
        self,
        config: LabConfig | None = None,
        *,
        seed: int = 0,
        leader: HumanLeader | None = None,
        start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        self.config = config or LabConfig()
        self.lab = SimLab(self.config, robot=True, seed=seed)
        self.leader = leader
        self.start_pose = start_pose
        self.connected = False
        # CPU seconds in the simulated leader's steps, counted when the control process sets a
        # clock (the trial's CPU split); the in-process trials and benchmarks read none.
        self.people_clock: Callable[[], float] | None = None
        self.people_s = 0.0
        self.last_seq = {}

    @property
    def recorded_sensor_points_b(self) -> dict[str, FloatArray]:
        return dict(self.lab.sensor_points_b)  # Baxter's wrists

    def connect(self) -> None:
        self.lab.connect(self.start_pose)
        self.connected = True

    def disconnect(self) -> None:
        if self.connected:
            self.lab.disconnect()
            self.connected = False

    def read(self) -> Observation:
        lab = self.lab
        return Observation(
            t=lab.t,
            ft=dict(lab.last_ft),
            sensor_positions_b=lab.sensor_points_b,
            pose=lab.last_pose,
            joints=lab.last_joints,
            base_twist=lab.base_twist,
            base_pose_world=lab.base_pose.copy(),
        )

    def send(self, command: Command) -> Command:
        lab = self.lab
        hands = []
        if self.leader is not None:
            clock = self.people_clock
            if clock is None:
                hands.append(self.leader.step(lab.t, lab.board_state, lab.history))
            else:
                t0 = clock()
                hands.append(self.leader.step(lab.t, lab.board_state, lab.history))
                self.people_s += clock() - t0
        if command.arm_q_cmd is not None:
            lab.set_arm_q_cmd(command.arm_q_cmd)
        lab.step(hands, command.twist)
        return Command(twist=lab.base_twist, arm_q_cmd=command.arm_q_cmd, mode=command.mode, stop=command.stop)
