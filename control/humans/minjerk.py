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


class PlanProfile:
    """A person's planned movement of extent ``D`` (normalised position 0..1 against phase 0..1).

    * ``D <= D_steady``: Eq. calc_min_jerk with peak speed ``v sqrt(D / D_steady)`` (duration
      ``1.875 D / v_peak``).
    * ``D > D_steady``: accelerate to ``v`` over ``T_a = D_steady / v`` (the speed rising as the
      MJ position shape does), cruise at ``v``, slow down symmetrically: the plateau of Fig. cvel.
      At ``D = D_steady`` both shapes take the same time.
    """

    def __init__(self, extent: float, speed: float, steady_extent: float, *, min_duration_s: float = 0.0) -> None:
        self.extent = extent
        self.cruise = extent > steady_extent
        if self.cruise:
            self.ramp_s = steady_extent / speed
            # The ramps cover v T_a / 2 each, so the cruise lasts D / v - T_a.
            self.duration_s = self.ramp_s + extent / speed
            self.speed = speed
        else:
            peak = speed * (extent / steady_extent) ** 0.5
            self.duration_s = max(MJ_PEAK_RATE * extent / peak, min_duration_s)

    def position(self, s: float) -> float:
        if not self.cruise:
            return min_jerk(s)
        t = min(max(s, 0.0), 1.0) * self.duration_s
        ta, v, total = self.ramp_s, self.speed, self.duration_s
        if t < ta:
            d = v * ta * _ramp_area(t / ta)
        elif t > total - ta:
            d = self.extent - v * ta * _ramp_area((total - t) / ta)
        else:
            d = v * ta / 2.0 + v * (t - ta)
        return d / self.extent

    def phase_of(self, fraction: float, iterations: int = 30) -> float:
        """The phase at which the plan has covered ``fraction`` (bisection: position is monotonic)."""
        lo, hi = 0.0, 1.0
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            if self.position(mid) < fraction:
                lo = mid
            else:
                hi = mid
        return hi

    def rate(self, s: float) -> float:
        """d position / d phase."""
        if not self.cruise:
            return min_jerk_rate(s)
        t = min(max(s, 0.0), 1.0) * self.duration_s
        ta, total = self.ramp_s, self.duration_s
        v = self.speed * (min_jerk(t / ta) if t < ta else min_jerk((total - t) / ta) if t > total - ta else 1.0)
        return v * self.duration_s / self.extent


def _ramp_area(u: float) -> float:
    """The integral of the MJ shape from 0 to u (1/2 at u = 1)."""
    return u**4 * (2.5 + u * (-3.0 + u))
