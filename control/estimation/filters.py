"""Second-order low-pass filters (Butterworth biquads), streaming and allocation-free.

The paper low-passes forces "near 20 Hz to represent human response ranges" (section
"Interaction Forces") and the board's velocity with "a 2nd order low-pass filter" (NNPC).
"""

from __future__ import annotations

import math

import numpy as np

from control.types import FloatArray
from control.validate import positive


def butterworth2(cutoff_hz: float, rate_hz: float) -> tuple[tuple[float, float, float], tuple[float, float]]:
    """Coefficients of a 2nd-order Butterworth low-pass by the bilinear transform with prewarping.

    Prewarping puts the -3 dB point exactly at ``cutoff_hz``. Returns ``(b0, b1, b2), (a1, a2)``
    for ``y[n] = b0 x[n] + b1 x[n-1] + b2 x[n-2] - a1 y[n-1] - a2 y[n-2]``.
    """
    positive("cutoff_hz", cutoff_hz)
    positive("rate_hz", rate_hz)
    if cutoff_hz >= rate_hz / 2:
        raise ValueError(f"cutoff_hz={cutoff_hz} must be below the Nyquist frequency {rate_hz / 2}")
    k = math.tan(math.pi * cutoff_hz / rate_hz)
    q = 1.0 / math.sqrt(2.0)
    norm = 1.0 / (1.0 + k / q + k * k)
    b0 = k * k * norm
    return (b0, 2.0 * b0, b0), (2.0 * (k * k - 1.0) * norm, (1.0 - k / q + k * k) * norm)


class LowPass2:
    """A bank of identical 2nd-order low-pass filters over ``channels`` signals.

    ``step`` writes into a preallocated output; the first sample initialises the state so that a
    constant input passes unchanged from the start (no start-up transient).
    """

    def __init__(self, cutoff_hz: float, rate_hz: float, channels: int) -> None:
        (self.b0, self.b1, self.b2), (self.a1, self.a2) = butterworth2(cutoff_hz, rate_hz)
        self.x1 = np.zeros(channels)
        self.x2 = np.zeros(channels)
        self.y1 = np.zeros(channels)
        self.y2 = np.zeros(channels)
        self.out = np.zeros(channels)
        self.primed = False

    def reset(self) -> None:
        self.primed = False

    def step(self, x: FloatArray) -> FloatArray:
        if not self.primed:
            self.x1[:] = x
            self.x2[:] = x
            self.y1[:] = x
            self.y2[:] = x
            self.primed = True
        out = self.out
        np.multiply(x, self.b0, out=out)
        out += self.b1 * self.x1
        out += self.b2 * self.x2
        out -= self.a1 * self.y1
        out -= self.a2 * self.y2
        self.x2[:] = self.x1
        self.x1[:] = x
        self.y2[:] = self.y1
        self.y1[:] = out
        return out
