"""The completion window of a trial and its average speeds (section "Metrics": the 5 % / 95 %
crossings of the main coordinate, plus the 0.5 s buffer). Shared by the control process (trial
results) and the server's analysis (:mod:`server.analysis.metrics`, which documents the choices),
so it lives on the control side: ``control/`` never imports ``server/``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
COMPLETION_BUFFER_S = 0.5
START_FRACTION = 0.05
END_FRACTION = 0.95
SETTLE_S = 0.25


@dataclass(frozen=True)
class CompletionWindow:
    """Start and end of the task in the paper's sense, and the completion time (s)."""

    t_start: float
    t_end: float
    completion_time_s: float


def completion_window(t: FloatArray, main: FloatArray) -> CompletionWindow | None:
    """Completion time: from the first crossing of 5% of the start-to-end distance to the time
    the motion settles beyond 95% of it (and stays there), plus 0.5 s; ``None`` when it cannot
    be computed (:func:`completion_window_or_reason` says why).

    ``main`` is y (translation) or theta_z unwrapped (rotation). The start and end values are
    the trial's own first and last samples, as the paper uses; crossing times are interpolated.
    """
    return completion_window_or_reason(t, main)[0]


def completion_window_or_reason(t: FloatArray, main: FloatArray) -> tuple[CompletionWindow | None, str]:
    if t.size < 2:
        return None, "fewer than 2 samples"
    start, end = float(main[0]), float(main[-1])
    span = end - start
    if abs(span) < 1e-9:
        return None, "the board ends where it starts: no start-to-end distance"
    frac = (main - start) / span
    beyond = np.nonzero(frac > START_FRACTION)[0]
    if beyond.size == 0:
        return None, "the board never moved beyond 5 % of the start-to-end distance"
    below = np.nonzero(frac < END_FRACTION)[0]
    i_end = int(below[-1]) + 1 if below.size else 0
    if i_end >= t.size - 1:
        return None, "the board had not settled beyond 95 % of the distance when the data ends"
    t0 = crossing(t, frac, START_FRACTION, int(beyond[0]))
    t1 = max(t0, crossing(t, frac, END_FRACTION, i_end))
    # Settled: over the data's last SETTLE_S the task coordinate moves at under a quarter of the
    # trial's mean speed between 5 % and 95 % (else the data ends mid-movement).
    tail = np.nonzero(t >= t[-1] - SETTLE_S)[0]
    if tail.size >= 2 and t1 > t0:
        tail_speed = abs(float(main[-1] - main[tail[0]])) / max(float(t[-1] - t[tail[0]]), 1e-9)
        if tail_speed > 0.25 * abs(span) * (END_FRACTION - START_FRACTION) / (t1 - t0):
            return None, "the board was still moving when the data ends (not settled)"
    return CompletionWindow(t_start=t0, t_end=t1, completion_time_s=t1 - t0 + COMPLETION_BUFFER_S), ""


def crossing(t: FloatArray, frac: FloatArray, level: float, i: int) -> float:
    """Interpolated time at which ``frac`` passes ``level`` between samples i-1 and i."""
    if i <= 0:
        return float(t[0])
    f0, f1 = float(frac[i - 1]), float(frac[i])
    w = 0.0 if f1 == f0 else (level - f0) / (f1 - f0)
    return float(t[i - 1] + min(max(w, 0.0), 1.0) * (t[i] - t[i - 1]))


def smoothed_rate(t: FloatArray, x: FloatArray, cutoff_hz: float = 4.0) -> FloatArray:
    """Time derivative of a sampled signal after a zero-phase 2nd-order Butterworth low-pass."""
    if t.size < 16:
        return np.gradient(x, t) if t.size > 1 else np.zeros_like(x)
    rate = 1.0 / float(np.median(np.diff(t)))
    from scipy.signal import butter, filtfilt  # only where used (~1.5 s to import: not in the control process's start)

    b, a = butter(2, min(cutoff_hz / (rate / 2.0), 0.99))
    return np.gradient(filtfilt(b, a, x), t)


def average_speeds(
    t: FloatArray, x: FloatArray, y: FloatArray, theta: FloatArray, window: CompletionWindow | None
) -> tuple[float, float]:
    """|mean v_y| (m/s, board frame) and |mean omega_z| (rad/s) over the completion window:
    Table avg_std's averages of the signed velocities (server/analysis/metrics.py says why)."""
    vy = -np.sin(theta) * smoothed_rate(t, x) + np.cos(theta) * smoothed_rate(t, y)
    wz = smoothed_rate(t, theta)
    if window is None:
        mask = np.ones_like(t, dtype=bool)
    else:
        mask = (t >= window.t_start) & (t <= window.t_end)
        if not mask.any():
            mask = np.ones_like(t, dtype=bool)
    return abs(float(np.mean(vy[mask]))), abs(float(np.mean(wz[mask])))
