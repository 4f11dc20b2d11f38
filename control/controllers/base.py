"""The controller contract: pure ``step(observation, dt) -> Command``, no I/O, no clocks.

Follower controllers share one shape: estimation (:mod:`control.estimation`) turns the raw
observation into the board's state and the partner's wrench, the controller's law turns that into
a desired board twist, and Eq. transport_theorem turns that into a base twist.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

from control.config import BoardConfig, MecanumConfig, SensorConfig
from control.controllers.motion import board_to_base_twist
from control.estimation.estimator import Estimate, Estimator, EstimatorConfig
from control.types import Command, Observation


@dataclass(frozen=True)
class ControllerContext:
    """What a controller may know about the set-up (no access to the backend itself)."""

    board: BoardConfig = field(default_factory=BoardConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    mecanum: MecanumConfig = field(default_factory=MecanumConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)


class Controller(ABC):
    """A follower controller. Parameters live in a frozen config passed at construction."""

    name: str = ""

    @abstractmethod
    def reset(self) -> None:
        """Forget all internal state (start of a trial)."""

    @abstractmethod
    def step(self, observation: Observation, dt: float) -> Command:
        """Compute this tick's command from the newest observation.

        Args:
            observation: the backend's newest samples, each with its own timestamp.
            dt: the tick period in seconds.

        Returns:
            The base twist (base frame) and the controller's mode.
        """


class BoardFollower(Controller):
    """A controller that decides the board's twist from the estimate (the paper's three)."""

    def __init__(self, context: ControllerContext) -> None:
        self.context = context
        self.estimator = Estimator(context.board, context.sensors, context.estimator)

    def reset(self) -> None:
        self.estimator.reset()

    @abstractmethod
    def board_twist(self, est: Estimate, dt: float) -> tuple[float, float, float, str]:
        """Desired board twist ``(vx, vy, wz)`` in the board frame and the mode's name."""

    def step(self, observation: Observation, dt: float) -> Command:
        est = self.estimator.update(observation)
        if not est.valid:
            return Command(mode="waiting")
        vx, vy, wz, mode = self.board_twist(est, dt)
        return Command(twist=board_to_base_twist(vx, vy, wz, est.base_offset_b, est.base_yaw_rel), mode=mode)
