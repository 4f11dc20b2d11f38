"""The real-time NNPC predictor: the trained LSTM in numpy, state carried across ticks.

The paper's exact scheme re-runs the network over the whole 150-step window for each of the 50
predicted steps: 7,500 LSTM steps per tick. Here the LSTM's state is carried from one motion-
capture sample to the next (one step per new sample), and the 50-step prediction continues from
a copy of that state (the new sample's step gives the first predicted twist, 49 more give the
rest): 50 LSTM steps per tick (``comanip bench nnpc`` counts them). The cell is fused: one matrix-vector
product of ``[W_ih W_hh]`` with ``[x; h]`` per layer and step, gates reordered so the three
sigmoids are one contiguous call (their rows stored negated, so the exponential reads the
product as it is). Everything is float32 and preallocated.

Its accuracy against the exact scheme is measured by ``comanip nnpc eval``; its speed by
``comanip bench nnpc``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from control.controllers.nnpc import TwistPredictor
from control.nnpc.model import HORIZON, NNPCWeights, load_model

F32 = NDArray[np.float32]


class _State:
    """One copy of the network's state, laid out for the fused cell: per layer the vector
    ``[x; h]`` its matrix-vector product reads (``h`` is its second half, written in place by the
    step) and the cell ``c``; views of both made once."""

    def __init__(self, layers: int, hidden: int) -> None:
        self.xh = np.zeros((layers, 2 * hidden), dtype=np.float32)
        self.c = np.zeros((layers, hidden), dtype=np.float32)
        self.x_in = [self.xh[i, :hidden] for i in range(layers)]
        self.h = [self.xh[i, hidden:] for i in range(layers)]
        self.cl = [self.c[i] for i in range(layers)]

    def copy_from(self, other: _State) -> None:
        self.xh[:] = other.xh
        self.c[:] = other.c

    def zero(self) -> None:
        self.xh[:] = 0.0
        self.c[:] = 0.0


class LSTMPredictor(TwistPredictor):
    """Streaming iterated prediction with the trained network (see the module docstring)."""

    name = "lstm"

    def __init__(self, weights: NNPCWeights) -> None:
        self.weights = weights
        h = weights.hidden
        self.hidden = h
        self.layers = weights.layers
        # Reorder torch's (i, f, g, o) gate rows to (i, f, o, g): one exponential over 3H rows.
        # The sigmoid rows are stored negated, so ``exp`` reads ``-(W [x; h] + b)`` straight from
        # the product (negation is exact: the same numbers as negating after it).
        order = np.concatenate([np.arange(0, 2 * h), np.arange(3 * h, 4 * h), np.arange(2 * h, 3 * h)])
        sign = np.ones(4 * h, dtype=np.float32)
        sign[: 3 * h] = -1.0
        self.w = [np.ascontiguousarray(np.concatenate([weights.w_ih[i], weights.w_hh[i]], axis=1)[order] * sign[:, None]) for i in range(self.layers)]
        self.b = [(weights.b[i][order] * sign).astype(np.float32) for i in range(self.layers)]
        self.w_in = weights.w_in
        self.b_in = weights.b_in
        self.w_out = weights.w_out
        self.b_out = weights.b_out
        self.mean = weights.standardisation.mean.astype(np.float32)
        self.std = weights.standardisation.std.astype(np.float32)
        self._gates = np.zeros(4 * h, dtype=np.float32)
        g = self._gates
        self._sig, self._i, self._f, self._o, self._g = g[: 3 * h], g[:h], g[h : 2 * h], g[2 * h : 3 * h], g[3 * h :]
        self._ig = np.zeros(h, dtype=np.float32)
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
        z = state.x_in[0]
        np.matmul(self.w_in, x, out=z)
        z += self.b_in
        np.maximum(z, 0.0, out=z)
        gates, sig, gi, gf, go, gg, ig = self._gates, self._sig, self._i, self._f, self._o, self._g, self._ig
        last = self.layers - 1
        for layer in range(self.layers):
            np.matmul(self.w[layer], state.xh[layer], out=gates)
            gates += self.b[layer]
            np.exp(sig, out=sig)
            sig += 1.0
            np.reciprocal(sig, out=sig)
            np.tanh(gg, out=gg)
            cl = state.cl[layer]
            cl *= gf
            np.multiply(gi, gg, out=ig)
            cl += ig
            hl = state.h[layer]
            np.tanh(cl, out=hl)
            hl *= go
            if layer < last:
                state.x_in[layer + 1][:] = hl
        np.matmul(self.w_out, state.h[last], out=out)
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
