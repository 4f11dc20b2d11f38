"""NNPC, motion side: a predicted board twist through Eq. transport_theorem to the base.

The predictor sees the filtered board twist at the motion-capture rate (200 Hz) and predicts the
twist ``horizon_steps`` ahead by iterated prediction; NNPC commands that predicted planar twist,
each DOF saturated to ``[-v_max, v_max]`` (the paper: "v_max is determined empirically for each
DOF"). Until the trained LSTM exists (Order 4), :class:`ConstantVelocityPredictor` stands in.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from control.controllers.base import BoardFollower, ControllerContext
from control.controllers.motion import saturate
from control.estimation.estimator import Estimate
from control.types import FloatArray
from control.validate import integer, positive


class TwistPredictor(ABC):
    """Predicts the board twist (vx, vy, vz, wx, wy, wz; board frame) from its history."""

    name: str = ""

    @abstractmethod
    def reset(self) -> None: ...

    @abstractmethod
    def push(self, twist: FloatArray) -> None:
        """Append one measured twist (called at the predictor's rate)."""

    @abstractmethod
    def predict(self, horizon_steps: int) -> FloatArray:
        """The twist ``horizon_steps`` ahead (6,)."""


class ConstantVelocityPredictor(TwistPredictor):
    """The stand-in: the future twist equals the newest one."""

    name = "constant-velocity"

    def __init__(self) -> None:
        self.last = np.zeros(6)

    def reset(self) -> None:
        self.last[:] = 0.0

    def push(self, twist: FloatArray) -> None:
        self.last[:] = twist

    def predict(self, horizon_steps: int) -> FloatArray:
        return self.last


@dataclass(frozen=True)
class NNPCConfig:
    horizon_steps: int = 50
    max_vx_mps: float = 0.5
    max_vy_mps: float = 0.5
    max_wz_radps: float = 0.6

    def __post_init__(self) -> None:
        integer("horizon_steps", self.horizon_steps)
        positive("horizon_steps", self.horizon_steps)
        positive("max_vx_mps", self.max_vx_mps)
        positive("max_vy_mps", self.max_vy_mps)
        positive("max_wz_radps", self.max_wz_radps)


class NNPCController(BoardFollower):
    name = "nnpc"

    def __init__(self, context: ControllerContext, config: NNPCConfig | None = None, predictor: TwistPredictor | None = None) -> None:
        super().__init__(context)
        self.config = config or NNPCConfig()
        self.predictor = predictor or ConstantVelocityPredictor()
        self._pose_time = float("-inf")
        self._predicted = np.zeros(6)

    def reset(self) -> None:
        super().reset()
        self.predictor.reset()
        self._pose_time = float("-inf")
        self._predicted[:] = 0.0

    def board_twist(self, est: Estimate, dt: float) -> tuple[float, float, float, str]:
        c = self.config
        if est.pose_time != self._pose_time:  # the predictor runs at the motion-capture rate
            self._pose_time = est.pose_time
            self.predictor.push(est.twist)
            self._predicted[:] = self.predictor.predict(c.horizon_steps)
        predicted = self._predicted
        return (
            saturate(float(predicted[0]), c.max_vx_mps),
            saturate(float(predicted[1]), c.max_vy_mps),
            saturate(float(predicted[5]), c.max_wz_radps),
            f"nnpc:{self.predictor.name}",
        )
