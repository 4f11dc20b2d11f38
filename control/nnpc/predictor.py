"""The real-time NNPC predictor: the trained LSTM in numpy, state carried across ticks.

The paper's exact scheme re-runs the network over the whole 150-step window for each of the 50
predicted steps: 7,500 LSTM steps per tick. Here the LSTM's state is carried from one motion-
capture sample to the next (one step per new sample), and the 50-step prediction continues from
a copy of that state (the new sample's step gives the first predicted twist, 49 more give the
rest): 50 LSTM steps per tick (``comanip bench nnpc`` counts them). The cell is fused: one matrix-vector
product of ``[W_ih W_hh]`` with ``[x; h]`` per layer and step, read where the state lies (no
vector is copied), and one tanh for all four gates (the sigmoids' rows stored halved:
``sigmoid(z) = (1 + tanh(z / 2)) / 2``). Everything is float32 and preallocated.

Its accuracy against the exact scheme is measured by ``comanip nnpc eval``; its speed by
``comanip bench nnpc``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from control.nnpc.model import HORIZON, NNPCWeights, load_model, shipped_model_path
from control.types import FloatArray

F32 = NDArray[np.float32]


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


class _State:
    """One copy of the network's state, laid out so that no step copies a vector.

    ``chain`` holds ``[x0; h0; h1; ...]``: layer ``k`` reads the window ``[h_{k-1}; h_k]`` (its
    input and its own last output, ``x0`` for layer 0) as one contiguous vector, which is what the
    fused ``[W_ih W_hh]`` product takes, and writes its new ``h_k`` in place. Per layer ``cell``
    holds ``[c; g; f; i; o]``: the product writes the gates behind the carried cell ``c``, so that
    ``[f; i] * [c; g]`` is one multiplication and ``c = f c + i g`` the sum of its halves."""

    def __init__(self, layers: int, hidden: int) -> None:
        h = hidden
        self.chain = np.zeros((layers + 1) * h, dtype=np.float32)
        self.cell = np.zeros((layers, 5 * h), dtype=np.float32)
        self.x0 = self.chain[:h]
        self.h_last = self.chain[layers * h :]
        # Per layer: (window, gates, sigmoids, [f; i], [c; g], c, h, o).
        self.views = [
            (
                self.chain[k * h : (k + 2) * h],
                cell[h:],
                cell[2 * h :],
                cell[2 * h : 4 * h],
                cell[: 2 * h],
                cell[:h],
                self.chain[(k + 1) * h : (k + 2) * h],
                cell[4 * h :],
            )
            for k, cell in enumerate(self.cell)
        ]

    def copy_from(self, other: _State) -> None:
        self.chain[:] = other.chain
        self.cell[:] = other.cell

    def zero(self) -> None:
        self.chain[:] = 0.0
        self.cell[:] = 0.0


class LSTMPredictor(TwistPredictor):
    """Streaming iterated prediction with the trained network (see the module docstring)."""

    name = "lstm"

    def __init__(self, weights: NNPCWeights) -> None:
        self.weights = weights
        h = weights.hidden
        self.hidden = h
        self.layers = weights.layers
        # Reorder torch's (i, f, g, o) gate rows to (g, f, i, o) and halve the sigmoids' rows and
        # biases (exact: a power of two), so that one tanh gives all four gates:
        # sigmoid(z) = (1 + tanh(z / 2)) / 2.
        order = np.concatenate([np.arange(2 * h, 3 * h), np.arange(h, 2 * h), np.arange(0, h), np.arange(3 * h, 4 * h)])
        scale = np.full(4 * h, 0.5, dtype=np.float32)
        scale[:h] = 1.0
        self.w = [
            np.ascontiguousarray(
                (np.concatenate([weights.w_ih[i], weights.w_hh[i]], axis=1)[order] * scale[:, None]).astype(np.float32)
            )
            for i in range(self.layers)
        ]
        self.b = [(weights.b[i][order] * scale).astype(np.float32) for i in range(self.layers)]
        self.w_in = weights.w_in
        self.b_in = weights.b_in
        self.w_out = weights.w_out
        self.b_out = weights.b_out
        self.mean = weights.standardisation.mean.astype(np.float32)
        self.std = weights.standardisation.std.astype(np.float32)
        # Constants as vectors: numpy takes a vector operand faster than a scalar one.
        self._half = np.full(3 * h, 0.5, dtype=np.float32)
        self._zero = np.zeros(h, dtype=np.float32)
        self._product = np.zeros(2 * h, dtype=np.float32)
        self._fc, self._ig = self._product[:h], self._product[h:]
        self.state = _State(self.layers, h)  # carried from one motion-capture sample to the next
        self._rollout = _State(self.layers, h)  # the prediction's copy
        self.next = np.zeros(6, dtype=np.float32)
        self.steps = 0
        self.steps_run = 0  # every LSTM step taken, pushes and predictions (for the benchmark)
        self.trajectory = np.zeros((HORIZON, 6), dtype=np.float32)

    @classmethod
    def from_file(cls, path: str | Path) -> LSTMPredictor:
        """Load a model file (every problem is reported here, never at the first tick)."""
        return cls(load_model(path))

    def reset(self) -> None:
        self.state.zero()
        self.next[:] = 0.0
        self.steps = 0

    def _step(self, x: F32, state: _State, out: F32) -> F32:
        """One network step on standardised ``x``: updates ``state`` in place; writes the next step."""
        self.steps_run += 1
        z = state.x0
        np.matmul(self.w_in, x, out=z)
        z += self.b_in
        np.maximum(z, self._zero, out=z)
        product, fc, ig, half = self._product, self._fc, self._ig, self._half
        for w, b, (window, gates, sig, fi, cg, c, h, o) in zip(self.w, self.b, state.views, strict=True):
            np.matmul(w, window, out=gates)
            gates += b
            np.tanh(gates, out=gates)
            sig *= half
            sig += half
            np.multiply(fi, cg, out=product)
            np.add(fc, ig, out=c)
            np.tanh(c, out=h)
            h *= o
        np.matmul(self.w_out, state.h_last, out=out)
        out += self.b_out
        out += x
        return out

    def push(self, twist: NDArray[np.floating]) -> None:
        x = ((np.asarray(twist, dtype=np.float32) - self.mean) / self.std).astype(np.float32)
        self._step(x, self.state, self.next)
        self.steps += 1

    def predict_all(self, horizon_steps: int = HORIZON) -> NDArray[np.float64]:
        """The next ``horizon`` twists (physical units), from a copy of the carried state."""
        rollout = self._rollout
        rollout.copy_from(self.state)
        traj = self.trajectory
        traj[0] = self.next
        for k in range(1, horizon_steps):
            self._step(traj[k - 1], rollout, traj[k])
        return (traj[:horizon_steps] * self.std + self.mean).astype(np.float64)

    def predict(self, horizon_steps: int) -> NDArray[np.float64]:
        return self.predict_all(horizon_steps)[horizon_steps - 1]

    def twin(self) -> LSTMPredictor:
        """A second predictor on the same network (its weights shared, not copied) with a state
        of its own."""
        twin = object.__new__(LSTMPredictor)
        twin.__dict__.update(self.__dict__)
        h = self.hidden
        twin._product = np.zeros(2 * h, dtype=np.float32)
        twin._fc, twin._ig = twin._product[:h], twin._product[h:]
        twin.state = _State(self.layers, h)
        twin._rollout = _State(self.layers, h)
        twin.next = np.zeros(6, dtype=np.float32)
        twin.trajectory = np.zeros((HORIZON, 6), dtype=np.float32)
        twin.steps = twin.steps_run = 0
        return twin


# The lab's mirror image (y -> -y) acts on a board twist (vx, vy, vz, wx, wy, wz) by negating vy,
# wx and wz: a left translation becomes a right one, a ccw turn a cw one.
MIRROR = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])


class MirrorSymmetric(TwistPredictor):
    """A predictor made exactly symmetric under the lab's mirror image: the mean of its own
    prediction and the mirror image of its prediction for the mirrored history (two states, one
    network). The lab, its tasks and its people are mirror-symmetric; a trained network is not
    quite, and NNPC, which keeps whatever twist it predicts, turns a spurious bias into motion:
    the LSTM of 2026-12-24 yawed the board at about 0.01 rad/s by itself under a symmetric
    anterior pull (one trained on mirrored data as well: 0.09 rad/s), and NNPC completed 0 of 96
    counter-clockwise rotation attempts against 39 of 68 clockwise in the 16-participant virtual
    study. Twice the network's cost."""

    def __init__(self, direct: LSTMPredictor) -> None:
        self.direct, self.mirrored = direct, direct.twin()
        self.name = direct.name

    def reset(self) -> None:
        self.direct.reset()
        self.mirrored.reset()

    def push(self, twist: FloatArray) -> None:
        self.direct.push(twist)
        self.mirrored.push(np.asarray(twist) * MIRROR)

    def predict_all(self, horizon_steps: int = HORIZON) -> FloatArray:
        return (self.direct.predict_all(horizon_steps) + self.mirrored.predict_all(horizon_steps) * MIRROR) * 0.5

    def predict(self, horizon_steps: int) -> FloatArray:
        return self.predict_all(horizon_steps)[horizon_steps - 1]


PREDICTORS = ("auto", "lstm", "constant-velocity")


def make_predictor(kind: str = "auto", model_path: str | None = None, *, symmetric: bool = True) -> TwistPredictor:
    """The predictor ``kind`` (:data:`PREDICTORS`): ``auto`` is the trained LSTM when its model
    file is there, else the constant-velocity stand-in (symmetric by construction);
    ``model_path`` defaults to the shipped model; ``symmetric``: the LSTM made exactly
    mirror-symmetric (:class:`MirrorSymmetric`). A model file is loaded and checked here, not
    at the first tick."""
    if kind == "constant-velocity":
        return ConstantVelocityPredictor()
    if kind == "auto" and model_path is None and not shipped_model_path().exists():
        return ConstantVelocityPredictor()
    lstm = LSTMPredictor.from_file(model_path or shipped_model_path())
    return MirrorSymmetric(lstm) if symmetric else lstm
