"""The real-time NNPC predictor: the trained LSTM in numpy, state carried across ticks.

The paper's exact scheme re-runs the network over the whole 150-step window for each of the 50
predicted steps: 7,500 LSTM steps per tick. Here the LSTM's state is carried from one motion-
capture sample to the next (one step per new sample), and the 50-step prediction continues from
a copy of that state (the new sample's step gives the first predicted twist, 49 more give the
rest): 50 LSTM steps per tick (``comanip bench nnpc`` counts them). The cell is fused: one matrix-vector
product of ``[W_ih W_hh]`` with ``[x; h]`` per layer and step, gates reordered so the three
sigmoids are one contiguous call. Everything is float32 and preallocated.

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


class LSTMPredictor(TwistPredictor):
    """Streaming iterated prediction with the trained network (see the module docstring)."""

    name = "lstm"

    def __init__(self, weights: NNPCWeights) -> None:
        self.weights = weights
        h = weights.hidden
        self.hidden = h
        self.layers = weights.layers
        # Reorder torch's (i, f, g, o) gate rows to (i, f, o, g): one sigmoid over 3H rows.
        order = np.concatenate([np.arange(0, 2 * h), np.arange(3 * h, 4 * h), np.arange(2 * h, 3 * h)])
        self.w = [np.ascontiguousarray(np.concatenate([weights.w_ih[i], weights.w_hh[i]], axis=1)[order]) for i in range(self.layers)]
        self.b = [weights.b[i][order].copy() for i in range(self.layers)]
        self.w_in = weights.w_in
        self.b_in = weights.b_in
        self.w_out = weights.w_out
        self.b_out = weights.b_out
        self.mean = weights.standardisation.mean.astype(np.float32)
        self.std = weights.standardisation.std.astype(np.float32)
        self._xh = [np.zeros(2 * h, dtype=np.float32) for _ in range(self.layers)]
        self._gates = np.zeros(4 * h, dtype=np.float32)
        self._z = np.zeros(h, dtype=np.float32)
        self.h = np.zeros((self.layers, h), dtype=np.float32)
        self.c = np.zeros((self.layers, h), dtype=np.float32)
        self._h2 = np.zeros_like(self.h)
        self._c2 = np.zeros_like(self.c)
        self.next = np.zeros(6, dtype=np.float32)
        self.steps = 0
        self.steps_run = 0  # every LSTM step taken, pushes and predictions (for the benchmark)
        self.trajectory = np.zeros((HORIZON, 6), dtype=np.float32)

    @classmethod
    def from_file(cls, path: str | Path) -> LSTMPredictor:
        """Load a model file (every problem is reported here, never at the first tick)."""
        return cls(load_model(path))

    def reset(self) -> None:
        self.h[:] = 0.0
        self.c[:] = 0.0
        self.next[:] = 0.0
        self.steps = 0

    def _step(self, x: F32, h: F32, c: F32, out: F32) -> F32:
        """One network step on standardised ``x``: updates ``h``, ``c`` in place; writes the next step."""
        self.steps_run += 1
        hid = self.hidden
        z = self._z
        np.matmul(self.w_in, x, out=z)
        z += self.b_in
        np.maximum(z, 0.0, out=z)
        gates = self._gates
        inp = z
        for layer in range(self.layers):
            xh = self._xh[layer]
            xh[:hid] = inp
            xh[hid:] = h[layer]
            np.matmul(self.w[layer], xh, out=gates)
            gates += self.b[layer]
            sig = gates[: 3 * hid]
            np.negative(sig, out=sig)
            np.exp(sig, out=sig)
            sig += 1.0
            np.reciprocal(sig, out=sig)
            g = gates[3 * hid :]
            np.tanh(g, out=g)
            cl = c[layer]
            cl *= sig[hid : 2 * hid]
            cl += sig[:hid] * g
            hl = h[layer]
            np.tanh(cl, out=hl)
            hl *= sig[2 * hid : 3 * hid]
            inp = hl
        np.matmul(self.w_out, inp, out=out)
        out += self.b_out
        out += x
        return out

    def push(self, twist: NDArray[np.floating]) -> None:
        x = ((np.asarray(twist, dtype=np.float32) - self.mean) / self.std).astype(np.float32)
        self._step(x, self.h, self.c, self.next)
        self.steps += 1

    def predict_all(self, horizon_steps: int = HORIZON) -> NDArray[np.float64]:
        """The next ``horizon`` twists (physical units), from a copy of the carried state."""
        h2, c2 = self._h2, self._c2
        h2[:] = self.h
        c2[:] = self.c
        traj = self.trajectory
        traj[0] = self.next
        for k in range(1, horizon_steps):
            self._step(traj[k - 1], h2, c2, traj[k])
        return (traj[:horizon_steps] * self.std + self.mean).astype(np.float64)

    def predict(self, horizon_steps: int) -> NDArray[np.float64]:
        return self.predict_all(horizon_steps)[horizon_steps - 1]
