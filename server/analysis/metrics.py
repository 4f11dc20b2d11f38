"""Trial metrics as the paper defines them (section "Results and Discussion", Metrics).

Only what the lab needs so far lives here; the full set arrives with the analysis package.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.signal import butter, filtfilt

FloatArray = NDArray[np.float64]
COMPLETION_BUFFER_S = 0.5
START_FRACTION = 0.05
END_FRACTION = 0.95


@dataclass(frozen=True)
class CompletionWindow:
    """Start and end of the task in the paper's sense, and the completion time (s)."""

    t_start: float
    t_end: float
    completion_time_s: float


def completion_window(t: FloatArray, main: FloatArray) -> CompletionWindow | None:
    """Completion time: from the first sample beyond 5% of the start-to-end distance to the time
    the motion settles beyond 95% of it (and stays there), plus 0.5 s.

    ``main`` is y (translation) or theta_z unwrapped (rotation). The start and end values are
    the trial's own first and last samples, as the paper uses. Returns ``None`` when the board
    never moved beyond 5%.
    """
    if t.size < 2:
        return None
    start, end = float(main[0]), float(main[-1])
    span = end - start
    if abs(span) < 1e-9:
        return None
    frac = (main - start) / span
    beyond = np.nonzero(frac > START_FRACTION)[0]
    if beyond.size == 0:
        return None
    i_start = int(beyond[0])
    below = np.nonzero(frac < END_FRACTION)[0]
    i_end = int(below[-1]) + 1 if below.size else 0
    i_end = min(max(i_end, i_start), t.size - 1)
    t0, t1 = float(t[i_start]), float(t[i_end])
    return CompletionWindow(t_start=t0, t_end=t1, completion_time_s=t1 - t0 + COMPLETION_BUFFER_S)


def smoothed_rate(t: FloatArray, x: FloatArray, cutoff_hz: float = 4.0) -> FloatArray:
    """Time derivative of a sampled signal after a zero-phase 2nd-order Butterworth low-pass."""
    if t.size < 16:
        return np.gradient(x, t) if t.size > 1 else np.zeros_like(x)
    rate = 1.0 / float(np.median(np.diff(t)))
    b, a = butter(2, min(cutoff_hz / (rate / 2.0), 0.99))
    return np.gradient(filtfilt(b, a, x), t)


def average_speeds(t: FloatArray, y: FloatArray, theta: FloatArray, window: CompletionWindow | None) -> tuple[float, float]:
    """Mean |v_y| (m/s) and mean |omega_z| (rad/s) over the completion window."""
    vy = smoothed_rate(t, y)
    wz = smoothed_rate(t, theta)
    if window is None:
        mask = np.ones_like(t, dtype=bool)
    else:
        mask = (t >= window.t_start) & (t <= window.t_end)
        if not mask.any():
            mask = np.ones_like(t, dtype=bool)
    return float(np.mean(np.abs(vy[mask]))), float(np.mean(np.abs(wz[mask])))
