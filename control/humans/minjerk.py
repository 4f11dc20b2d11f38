"""The minimum-jerk trajectory, Eq. calc_min_jerk."""

from __future__ import annotations


def min_jerk(t_hat: float) -> float:
    """Eq. calc_min_jerk: normalised MJ position 10 t^3 - 15 t^4 + 6 t^5 for t in [0, 1]."""
    t = 0.0 if t_hat < 0.0 else 1.0 if t_hat > 1.0 else t_hat
    return t * t * t * (10.0 + t * (-15.0 + 6.0 * t))


def min_jerk_rate(t_hat: float) -> float:
    """d/dt_hat of :func:`min_jerk`: 30 t^2 - 60 t^3 + 30 t^4 (peak 1.875 at t = 0.5)."""
    t = 0.0 if t_hat < 0.0 else 1.0 if t_hat > 1.0 else t_hat
    return t * t * (30.0 + t * (-60.0 + 30.0 * t))


MJ_PEAK_RATE = 1.875
