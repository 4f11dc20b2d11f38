"""Trial metrics as the paper defines them (sections "Metric Observations", "Minimum-Jerk",
"Interaction Forces" and "Results and Discussion: Metrics").

Where the paper is ambiguous, this module decides, and says so:

* **Start and end values** of a trial are its own first and last samples of the task's
  coordinate (``y`` for a translation, ``theta_z`` unwrapped for a rotation), as the paper's
  "distance between the starting and ending y or theta_z positions".
* **Completion time**: from the first crossing of 5 % of that distance to the time the motion
  settles beyond 95 % (and stays there), plus 0.5 s. Crossing times are interpolated between
  samples. Not computable when the board never passes 5 %, or has not settled when the data
  ends (it passes 95 % only at the last sample, or still moves over the last 0.25 s at more
  than a quarter of its mean speed).
* **The MJ reference** (Eq. calc_min_jerk) runs from the start value to the end value over the
  completion window itself, ``t_hat = (t - t0) / (tf - t0)`` with ``t0`` the task's start (the 5 %
  crossing) and ``tf`` its end (settled beyond 95 %): the paper's words ("t_0 is the starting
  time and t_f is the ending time", the start and end of the task as its completion time defines
  them). Table avg_std's own numbers decide between this and a reference fitted through the
  trial's crossings (which this module used before 2026-12-20): an exact MJ movement whose window
  lasts the table's mean (6.68 s, 1.35 m) has, against this reference, an MJE of 157 at 200 Hz
  (the mean residual is 8.7 % of the distance for any MJ movement: the reference starts at 0 %
  where the movement is at 5 %), against the table's 149.91; against a fitted reference it has
  0, and the table's value would need every human trial to stray by 8 % of the distance. It
  also gives the paper's correlation of MJE with completion time (Figs. metcom/ang_mj_comp)
  without further assumption: the sum grows with the window's samples.
* **MJE** (Eq. mje): the sum, over the samples in ``[t0, tf]``, of the *absolute* residuals
  ``|x_mj - x_a|`` (the printed sum is signed, but signed residuals cancel, and the paper's
  values, e.g. 149.91 for translations, are large and positive). Its unit is metres (radians
  for a rotation) times samples, so it depends on the sample rate (the paper's: 200 Hz);
  ``mje_mean`` (the mean absolute residual) does not. ``mje_signed`` is the printed sum.
* **MTM and the tables' torque change are one quantity** (Eq. mtm): ``sum_k (tau'_k^2 +
  tau'_{k+1}^2)`` over the samples of the completion window on the 200 Hz motion-capture time
  base, ``tau'`` the time derivative of tau_z at the board centre (N·m/s) after the paper's
  20 Hz low-pass. The paper names Ivaldi's torque change ``integral (tau_1'^2 + tau_2'^2) dt``
  for Tables trans/rot/avg_std (its column is ``Delta tau_z'``) and Eq. mtm for the controllers'
  table; they are the same measure, and Table avg_std's numbers (387 937 for translations, 488
  454 for rotations) can only be the sum: for a 7 s trial at 200 Hz they mean an rms tau_z' of
  12-14 N·m/s, a plausible rate for hands that flex a 1.2 m board, whereas the same numbers as
  ``integral ... dt`` would need an rms of 240 N·m/s (a torque swinging by 25 N·m ten times a
  second). A sum depends on the sample rate: at the paper's 200 Hz it is comparable with the
  table; at another rate multiply by 200 / rate. So the project computes one number, ``mtm``,
  and compares it with the table's column (``experiments/analysis/reference_hhi.toml`` holds it
  as ``mtm``). The former ``torque_change`` (the integral) is gone: with the table's values it
  was ~300x too small and manufactured a "huge" difference between controllers and humans.
* **Interaction force** (Eqs. ftot, fext): ``F_e = m a`` with ``a`` from the motion capture
  differentiated twice and rotated into the board frame, ``F_i = F_t - F_e`` with ``F_t`` the
  measured force; ``avg_interaction_force_x_n`` is the signed mean of ``F_i,x`` (+: towards the
  follower's end) and ``interaction_ratio`` is ``mean |F_i| / mean |F_e|`` in the plane.
* **t90**: from the 5 % crossing to the first 90 % crossing, actual (``t90_s``) and for the MJ
  reference over the same window (``t90_mj_s``).
* **Average lateral and angular velocity** (Table avg_std's v_y,avg and omega_z,avg): the
  magnitude of the *mean signed* velocity over the completion window, not the mean speed; v_y
  is the board centre's velocity along the board's own Y axis (the paper's axes are the
  board's, Fig. tabdir: "Y is lateral"), which for a translation is the world's y and for a
  turn about one end is omega l / 2 (the table's rotations: 0.17 m/s against 0.26 rad/s x
  0.61 m; control.tasks.dyad_pivot_x_m). The table leaves it open; its own numbers decide: a translation's
  omega_z,avg of 0.004 +- 0.003 rad/s is a net heading change of ~0.03 rad over a trial, whereas
  a mean |omega_z| that small would need a 1.2 m board carried by two walking people to wobble
  by less than 0.3 degrees. And for monotonic moves the table's means satisfy
  ``v_avg = 0.9 D / (t_c - 0.5 s)`` for both task types (control/tasks.py), which is the net
  displacement over the window. ``avg_velocity``/``max_velocity`` and ``max_angular_velocity``
  are speeds (magnitudes at each sample).
* Forces are averaged over the completion window.

A metric that cannot be computed is ``None`` with its reason in ``not_computable``: never a
silent zero.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from server.analysis.series import TrialSeries

FloatArray = NDArray[np.float64]
# The completion window lives in control/completion.py (the control process needs it too).
from control.completion import (  # noqa: E402  (re-exported: analysis scripts import them from here)
    COMPLETION_BUFFER_S as COMPLETION_BUFFER_S,
)
from control.completion import (  # noqa: E402
    END_FRACTION,
    START_FRACTION,
    completion_window_or_reason,
    crossing,
    smoothed_rate,
)
from control.completion import (  # noqa: E402
    SETTLE_S as SETTLE_S,
)
from control.completion import (  # noqa: E402
    CompletionWindow as CompletionWindow,
)
from control.completion import (  # noqa: E402
    average_speeds as average_speeds,
)
from control.completion import (  # noqa: E402
    completion_window as completion_window,
)

# -- the full per-trial set --------------------------------------------------------------------
FORCE_CUTOFF_HZ = 20.0
UNITS = {
    "completion_time_s": "s",
    "t_start_s": "s",
    "t_end_s": "s",
    "mje": "m·samples (rad·samples for a rotation)",
    "mje_mean": "m (rad for a rotation)",
    "mje_signed": "m·samples (rad·samples)",
    "mtm": "(N·m/s)^2 (a sum over 200 Hz samples)",
    "t90_s": "s",
    "t90_mj_s": "s",
    "avg_velocity": "m/s",
    "max_velocity": "m/s",
    "avg_lateral_velocity": "m/s",
    "avg_angular_velocity": "rad/s",
    "max_angular_velocity": "rad/s",
    "avg_force": "N",
    "max_force": "N",
    "avg_torque": "N·m",
    "max_torque": "N·m",
    "avg_interaction_force_x": "N",
    "interaction_ratio": "1",
}
METRICS = tuple(UNITS)
MOTION_METRICS = (
    "completion_time_s",
    "t_start_s",
    "t_end_s",
    "mje",
    "mje_mean",
    "mje_signed",
    "t90_s",
    "t90_mj_s",
    "avg_velocity",
    "max_velocity",
    "avg_lateral_velocity",
    "avg_angular_velocity",
    "max_angular_velocity",
)
WRENCH_METRICS = tuple(k for k in METRICS if k not in MOTION_METRICS)


def mj_shape(s: FloatArray | float) -> Any:
    """Eq. calc_min_jerk's normalised position ``10 s^3 - 15 s^4 + 6 s^5``."""
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def mj_inverse(fraction: float) -> float:
    """The normalised time at which the MJ movement has covered ``fraction`` of its distance."""
    lo, hi = 0.0, 1.0  # the shape rises monotonically from 0 to 1: bisection to 1e-15
    while hi - lo > 1e-15:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if mj_shape(mid) < fraction else (lo, mid)
    return 0.5 * (lo + hi)


S05, S90, S95 = mj_inverse(START_FRACTION), mj_inverse(0.90), mj_inverse(END_FRACTION)


def mj_reference(t: FloatArray, main: FloatArray, t5: float, t95: float) -> tuple[FloatArray, float, float]:
    """The MJ reference (Eq. calc_min_jerk, as the paper states it): from the trial's first to
    its last value of the task's coordinate, ``t_hat = (t - t0) / (tf - t0)`` with ``t0`` the
    task's start (``t5``, the 5 % crossing) and ``tf`` its end (``t95``, settled beyond 95 %): its
    value at each time of ``t`` inside ``[t0, tf]`` (NaN outside), ``t0`` and the duration."""
    duration = t95 - t5
    inside = (t >= t5) & (t <= t95)
    reference = np.full(t.shape, np.nan)
    reference[inside] = float(main[0]) + (float(main[-1]) - float(main[0])) * mj_shape((t[inside] - t5) / duration)
    return reference, t5, duration


def _lowpass(t: FloatArray, x: FloatArray, cutoff_hz: float) -> FloatArray:
    rate = 1.0 / float(np.median(np.diff(t)))
    if t.size < 16 or cutoff_hz >= rate / 2.0:
        return x
    from scipy.signal import butter, filtfilt  # only where used (~1.5 s to import)

    b, a = butter(2, cutoff_hz / (rate / 2.0))
    return np.asarray(filtfilt(b, a, x, axis=0))


def mtm(t: FloatArray, tau_z: FloatArray, mask: NDArray[np.bool_]) -> float:
    """Eq. mtm: ``sum_t (tau'_t^2 + tau'_{t+1}^2)`` over the masked samples (the table's
    ``Delta tau_z'``), tau' the time derivative of the (low-passed) z-torque."""
    rate = np.gradient(tau_z, t)[mask]
    return float(np.sum(rate[:-1] ** 2 + rate[1:] ** 2))


def _mean_max(values: FloatArray) -> tuple[float, float]:
    return float(np.mean(values)), float(np.max(values))


def trial_metrics(series: TrialSeries) -> dict[str, Any]:
    """Every per-trial metric of the paper for one trial (see the module docstring)."""
    t, main = series.t, series.main
    out: dict[str, Any] = dict.fromkeys(METRICS)
    why: dict[str, str] = {}

    def cannot(names: tuple[str, ...] | list[str], reason: str) -> None:
        for name in names:
            if out.get(name) is None:
                why.setdefault(name, reason)

    start, end = float(main[0]), float(main[-1])
    span = end - start
    found, reason = completion_window_or_reason(t, main)
    window = None
    if found is None:
        cannot(list(MOTION_METRICS) + list(WRENCH_METRICS), reason)
    else:
        t5, t95 = found.t_start, found.t_end
        window = (t5, t95)
        out["t_start_s"], out["t_end_s"], out["completion_time_s"] = t5, t95, found.completion_time_s
        reference, _t0, duration = mj_reference(t, main, t5, t95)
        ref_mask = np.isfinite(reference)
        residual = reference[ref_mask] - main[ref_mask]
        out["mje"] = float(np.sum(np.abs(residual)))
        out["mje_mean"] = float(np.mean(np.abs(residual)))
        out["mje_signed"] = float(np.sum(residual))
        frac = (main - start) / span
        i90 = np.nonzero(frac >= 0.90)[0]
        out["t90_s"] = crossing(t, frac, 0.90, int(i90[0])) - t5
        out["t90_mj_s"] = S90 * duration
    if window is None:
        return _finish(series, out, why)
    mask = (t >= window[0]) & (t <= window[1])
    if np.count_nonzero(mask) < 3:
        cannot(list(MOTION_METRICS) + list(WRENCH_METRICS), "the completion window holds fewer than 3 samples")
        return _finish(series, out, why)
    vx, vy, wz = (smoothed_rate(t, series.pose[:, k]) for k in range(3))
    speed = np.hypot(vx, vy)
    out["avg_velocity"], out["max_velocity"] = _mean_max(speed[mask])
    # Table avg_std's averages are of the signed velocities, v_y in the board frame (see the
    # module docstring).
    theta = series.pose[:, 2]
    lateral = -np.sin(theta) * vx + np.cos(theta) * vy
    out["avg_lateral_velocity"] = abs(float(np.mean(lateral[mask])))
    out["avg_angular_velocity"] = abs(float(np.mean(wz[mask])))
    out["max_angular_velocity"] = float(np.max(np.abs(wz[mask])))
    if series.wrench is None:
        cannot(WRENCH_METRICS, "the trial has no force data")
        return _finish(series, out, why)
    wrench = _lowpass(t, series.wrench, FORCE_CUTOFF_HZ)
    force_xy = np.hypot(wrench[:, 0], wrench[:, 1])
    out["avg_force"], out["max_force"] = _mean_max(force_xy[mask])
    out["avg_torque"], out["max_torque"] = _mean_max(np.abs(wrench[mask, 5]))
    out["mtm"] = mtm(t, wrench[:, 5], mask)
    # Eqs. ftot / fext in the board frame.
    ax_w, ay_w = np.gradient(vx, t), np.gradient(vy, t)
    c, s = np.cos(series.pose[:, 2]), np.sin(series.pose[:, 2])
    fe = series.board_mass_kg * np.column_stack([c * ax_w + s * ay_w, -s * ax_w + c * ay_w])
    fi = wrench[:, :2] - fe
    out["avg_interaction_force_x"] = float(np.mean(fi[mask, 0]))
    fe_mag = float(np.mean(np.hypot(fe[mask, 0], fe[mask, 1])))
    if fe_mag < 1e-9:
        cannot(["interaction_ratio"], "no external force (the board did not accelerate)")
    else:
        out["interaction_ratio"] = float(np.mean(np.hypot(fi[mask, 0], fi[mask, 1]))) / fe_mag
    return _finish(series, out, why)


def _finish(series: TrialSeries, values: dict[str, Any], why: dict[str, str]) -> dict[str, Any]:
    for name, value in values.items():
        if value is not None and not math.isfinite(value):
            values[name] = None
            why.setdefault(name, "not finite")
    return {"task": series.task, "samples": int(series.t.size), **values, "units": UNITS, "not_computable": why}
