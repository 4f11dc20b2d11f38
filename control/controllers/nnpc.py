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
from control.validate import choice, in_range, integer, positive

PREDICTION_STEPS = 50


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

    def predict_all(self, horizon_steps: int) -> FloatArray:
        """The next ``horizon_steps`` twists, (horizon_steps, 6)."""
        return np.stack([self.predict(k) for k in range(1, horizon_steps + 1)])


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

    def predict_all(self, horizon_steps: int) -> FloatArray:
        return np.repeat(self.last[None], horizon_steps, axis=0)


@dataclass(frozen=True)
class NNPCConfig:
    """NNPC's parameters.

    ``horizon_steps``: which step of the 50-step prediction is commanded. The paper predicts 50
    steps (0.25 s) and commands "the predicted velocity of the center of mass" without saying
    which step; commanding the 50th makes the loop unstable in the lab (the prediction's lead
    feeds back through the grip), while 5 steps (25 ms) keeps it stable. The loop computes the
    prediction only that far; the predictor gives all 50 steps on demand.
    ``predictor``: ``auto`` (the trained LSTM when its model file is there, else the stand-in),
    ``lstm`` or ``constant-velocity``; ``model_path`` defaults to the shipped model.
    """

    horizon_steps: int = 5
    max_vx_mps: float = 0.5
    max_vy_mps: float = 0.5
    max_wz_radps: float = 0.6
    predictor: str = "auto"
    model_path: str | None = None

    def __post_init__(self) -> None:
        choice("predictor", self.predictor, ("auto", "lstm", "constant-velocity"))
        integer("horizon_steps", self.horizon_steps)
        in_range("horizon_steps", self.horizon_steps, 1, PREDICTION_STEPS)
        positive("max_vx_mps", self.max_vx_mps)
        positive("max_vy_mps", self.max_vy_mps)
        positive("max_wz_radps", self.max_wz_radps)


def make_predictor(config: NNPCConfig) -> TwistPredictor:
    """The configured predictor; a model file is loaded and checked here, not at the first tick."""
    if config.predictor == "constant-velocity":
        return ConstantVelocityPredictor()
    from control.nnpc.model import shipped_model_path
    from control.nnpc.predictor import LSTMPredictor

    path = config.model_path or shipped_model_path()
    if config.predictor == "auto" and config.model_path is None and not shipped_model_path().exists():
        return ConstantVelocityPredictor()
    return LSTMPredictor.from_file(path)


class NNPCController(BoardFollower):
    name = "nnpc"

    def __init__(self, context: ControllerContext, config: NNPCConfig | None = None, predictor: TwistPredictor | None = None) -> None:
        super().__init__(context)
        self.config = config or NNPCConfig()
        self.predictor = predictor or make_predictor(self.config)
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
            # Only as far as the commanded step: the full 50-step rollout (1.9 ms) would take a
            # whole 2 ms tick of the 500 Hz loop; ``predictor.predict_all(50)`` gives it on demand.
            self._predicted[:] = self.predictor.predict_all(c.horizon_steps)[c.horizon_steps - 1]
        predicted = self._predicted
        return (
            saturate(float(predicted[0]), c.max_vx_mps),
            saturate(float(predicted[1]), c.max_vy_mps),
            saturate(float(predicted[5]), c.max_wz_radps),
            f"nnpc:{self.predictor.name}",
        )
