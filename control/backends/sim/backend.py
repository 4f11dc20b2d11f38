"""The pybullet lab behind the backend contract: Baxter follows, a simulated human leads.

``send(command)`` advances the world by one tick: the leader's hands act, the base follows the
command within the wheels' limits, the arms hold their impedance, the physics steps.
"""

from __future__ import annotations

from collections.abc import Callable

from control.backends.base import Backend
from control.backends.sim.lab import SimLab
from control.config import LabConfig
from control.humans.leader import HumanLeader
from control.types import Command, Observation


class SimBackend(Backend):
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
