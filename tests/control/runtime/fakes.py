"""A backend of the tests' own, behind the backend contract alone (no pybullet, no sockets)."""

from collections.abc import Iterator

import numpy as np

from control.backends.base import Backend, Sample
from control.types import BaseTwist, Command, Observation, PoseSample, WrenchSample


class FakeBackend(Backend):
    """A backend of the test's, behind the contract alone (control/backends/base.py): no
    pybullet, no sockets. Its board rests at the start; it counts every hold and disconnect."""

    def __init__(self) -> None:
        self.t = 0.0
        self.holds = 0
        self.disconnects = 0
        self.sent: list[Command] = []
        self.ended = False

    @property
    def recorded_sensor_points_b(self) -> dict[str, np.ndarray]:
        return {"left": np.array([1.0, 0.2, 0.0]), "right": np.array([1.0, -0.2, 0.0])}

    def connect(self) -> None:
        return None

    def disconnect(self) -> None:
        self.disconnects += 1

    def trial_time(self) -> float:
        return self.t

    def time_origin(self) -> float:
        return 0.0  # its samples carry the trial's time

    def read(self) -> Observation:
        seq = round(self.t / self.dt)
        ft = {side: WrenchSample(self.t, np.array([0.0, 0.0, -50.0]), np.zeros(3), seq) for side in ("left", "right")}
        pose = PoseSample(self.t, np.array([0.0, 0.0, 0.8]), np.array([0.0, 0.0, 0.0, 1.0]), seq)
        return Observation(self.t, ft, self.recorded_sensor_points_b, pose, None, BaseTwist(), np.zeros(3))

    def send(self, command: Command) -> Command:
        self.sent.append(command)
        self.t += self.dt
        return command

    def samples(self, obs: Observation) -> Iterator[Sample]:
        assert obs.pose is not None
        yield PoseSample.CHANNEL, obs.pose

    def hold(self) -> None:
        self.holds += 1

    def end_trial(self) -> None:
        self.ended = True
