"""NNPC, motion side: a predicted board twist through Eq. transport_theorem to the base.

The predictor sees the filtered board twist at the motion-capture rate (200 Hz) and predicts the
twist ``horizon_steps`` ahead by iterated prediction; NNPC commands that predicted planar twist,
each DOF saturated to ``[-v_max, v_max]`` (the paper: "v_max is determined empirically for each
DOF"). The predictors (the trained LSTM, and the constant-velocity stand-in used when no model
file is there) are in :mod:`control.nnpc.predictor`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.controllers.base import BoardFollower, ControllerContext
from control.controllers.motion import saturate
from control.estimation.estimator import Estimate
from control.nnpc.predictor import PREDICTORS, TwistPredictor, make_predictor
from control.validate import choice, in_range, integer, positive

PREDICTION_STEPS = 50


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
    ``symmetric``: the LSTM's prediction made exactly mirror-symmetric (the mean of its own and
    the mirror image of the mirrored history's; twice its cost): without it the shipped network's
    small left-right bias, which NNPC keeps as motion, turned the board by itself.
    """

    horizon_steps: int = 5
    max_vx_mps: float = 0.5
    max_vy_mps: float = 0.5
    max_wz_radps: float = 0.6
    predictor: str = "auto"
    model_path: str | None = None
    # The LSTM made exactly symmetric under the lab's mirror image (control.nnpc.predictor.MirrorSymmetric).
    symmetric: bool = True

    def __post_init__(self) -> None:
        choice("predictor", self.predictor, PREDICTORS)
        integer("horizon_steps", self.horizon_steps)
        in_range("horizon_steps", self.horizon_steps, 1, PREDICTION_STEPS)
        positive("max_vx_mps", self.max_vx_mps)
        positive("max_vy_mps", self.max_vy_mps)
        positive("max_wz_radps", self.max_wz_radps)


class NNPCController(BoardFollower):
    name = "nnpc"

    def __init__(
        self, context: ControllerContext, config: NNPCConfig | None = None, predictor: TwistPredictor | None = None
    ) -> None:
        super().__init__(context)
        self.config = config or NNPCConfig()
        self.predictor = predictor or make_predictor(
            self.config.predictor, self.config.model_path, symmetric=self.config.symmetric
        )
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
