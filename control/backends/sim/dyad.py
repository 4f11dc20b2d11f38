"""A human-human dyad in the pybullet lab behind the backend contract: a simulated leader and a
simulated (blind or sighted) follower carry the board; no robot.

It lets the control process record human-human trials exactly as it records robot trials (the
same loop, recorder and trial file): ``read()`` gives the leader's two handle sensors and the
motion capture, ``send()`` ignores the (passive) command and advances the world with both
people's hands.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from control.backends.sim.backend import SimulatedLab
from control.backends.sim.lab import SimLab
from control.config import LabConfig
from control.humans.follower import HumanFollower
from control.humans.leader import HumanLeader
from control.types import BaseTwist, Command, FloatArray, Observation


class DyadBackend(SimulatedLab):
    has_robot = False

    def __init__(self, config: LabConfig, *, seed: int, start_pose: tuple[float, float, float]) -> None:
        self.config = config
        self.lab = SimLab(config, robot=False, seed=seed)
        self.start_pose = start_pose
        self.leader: HumanLeader | None = None
        self.follower: HumanFollower | None = None
        self.connected = False
        self.people_clock: Callable[[], float] | None = None  # as SimBackend's: the people's CPU share
        self.people_s = 0.0
        self.last_seq: dict[str, int] = {}
        points = config.board.handle_points_b(-1)
        self.sensor_points_b: dict[str, FloatArray] = {
            "left": np.asarray(points[0], dtype=float),
            "right": np.asarray(points[1], dtype=float),
        }

    @property
    def recorded_sensor_points_b(self) -> dict[str, FloatArray]:
        return self.sensor_points_b  # the leader's handles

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
            sensor_positions_b=self.sensor_points_b,
            pose=lab.last_pose,
            joints=None,
            base_twist=BaseTwist(),
            base_pose_world=np.zeros(3),
        )

    def send(self, command: Command) -> Command:
        lab = self.lab
        if self.leader is None or self.follower is None:
            raise RuntimeError("set the dyad's leader and follower before the first tick")
        clock = self.people_clock
        t0 = clock() if clock is not None else 0.0
        hands = [
            self.leader.step(lab.t, lab.board_state, lab.history),
            self.follower.step(lab.t, lab.board_state, lab.history),
        ]
        if clock is not None:
            self.people_s += clock() - t0
        lab.step(hands)
        return Command(mode="dyad")
