"""Sensor models of the lab: F/T at 100 Hz, motion capture at 200 Hz, joints at 500 Hz.

Each model decides from the one simulation clock whether a sample is due, adds its noise and bias,
and stamps the sample with that clock. No wall clock is read anywhere.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from control.config import SensorConfig
from control.geometry import quat_mul
from control.types import FloatArray, PoseSample, WrenchSample


class RateGate:
    """True once per period of the simulation clock, first at ``t = first_s`` (one period by default)."""

    def __init__(self, rate_hz: float, dt: float, first_s: float | None = None) -> None:
        self.period = 1.0 / rate_hz
        self.next_t = self.period if first_s is None else first_s
        self.scheduled = self.next_t
        self.eps = dt * 1e-3

    def due(self, t: float) -> bool:
        """Whether a sample is due at tick time ``t``; its scheduled time is then ``scheduled``."""
        if t + self.eps >= self.next_t:
            self.scheduled = self.next_t
            self.next_t += self.period
            return True
        return False


class ForceTorqueModel:
    """A 6-axis F/T sensor: true wrench + constant bias + white noise, at its own rate."""

    def __init__(self, config: SensorConfig, rng: np.random.Generator, dt: float) -> None:
        self.config = config
        self.rng = rng
        self.gate = RateGate(config.ft_rate_hz, dt)
        self.bias = np.concatenate(
            [rng.normal(0.0, config.ft_force_bias_n, 3), rng.normal(0.0, config.ft_torque_bias_nm, 3)]
        )
        self.noise_std = np.array([config.ft_force_noise_n] * 3 + [config.ft_torque_noise_nm] * 3)
        self.seq = 0

    def sample(self, t: float, wrench: FloatArray) -> WrenchSample | None:
        """``wrench`` (6,) is the true force and torque at the sensor in the board frame."""
        if not self.gate.due(t):
            return None
        return self.measure(t, wrench)

    def measure(self, t: float, wrench: FloatArray) -> WrenchSample:
        """A sample now (the caller has checked ``gate``): true wrench + bias + noise."""
        measured = wrench + self.bias + self.noise_std * self.rng.standard_normal(6)
        self.seq += 1
        return WrenchSample(t=t, force_n=measured[:3], torque_nm=measured[3:], seq=self.seq)


class MocapModel:
    """Board pose from motion capture: delayed by a latency, with position and angle noise.

    The true poses of the last few steps are kept as plain float tuples (a ring of
    ``(t, x, y, z, qx, qy, qz, qw)``): the lab pushes one every 2 ms tick, and a sample reads two.
    """

    def __init__(self, config: SensorConfig, rng: np.random.Generator, dt: float) -> None:
        self.config = config
        self.rng = rng
        self.gate = RateGate(config.mocap_rate_hz, dt)
        self.dt = dt
        self.size = round(config.mocap_latency_s / dt) + 2
        self.buffer: list[tuple[float, ...]] = [(0.0,) * 8] * self.size
        self.count = 0
        self.seq = 0
        # One draw of standard normals per sample, scaled: position noise, then (if any) half the
        # angle noise (the same numbers as drawing each with its own ``normal`` call).
        angle = config.mocap_angle_noise_rad
        self._noise_scale = np.array([config.mocap_position_noise_m] * 3 + ([0.5 * angle] * 3 if angle > 0.0 else []))

    def push(self, t: float, position: Sequence[float], quaternion: Sequence[float]) -> None:
        """The board's true pose at ``t``: position and quaternion (x, y, z, w)."""
        self.buffer[self.count % self.size] = (t, *position, *quaternion)
        self.count += 1

    def sample(self, t: float) -> PoseSample | None:
        """A pose sample if one is due at tick ``t``.

        Motion capture runs on its own 200 Hz clock, which the 500 Hz ticks do not divide: the
        sample is stamped with its capture time on that clock and shows the board as it was one
        latency before, interpolated between the physics steps around that moment.
        """
        if not self.gate.due(t):
            return None
        stamp = self.gate.scheduled
        target = stamp - self.config.mocap_latency_s
        size, buffer = self.size, self.buffer
        newest = self.count - 1
        oldest = max(0, self.count - size)
        back = math.ceil((buffer[newest % size][0] - target) / self.dt - 1e-9)
        k = min(max(newest - back, oldest), newest)
        # Plain floats (a 200 Hz sample of 8 numbers: numpy's per-call cost dominated it).
        a = buffer[k % size]
        b = buffer[min(k + 1, newest) % size]
        w = 0.0 if b[0] <= a[0] else min(max((target - a[0]) / (b[0] - a[0]), 0.0), 1.0)
        sign = 1.0 if a[4] * b[4] + a[5] * b[5] + a[6] * b[6] + a[7] * b[7] >= 0.0 else -1.0
        q = [a[i] + w * (sign * b[i] - a[i]) for i in (4, 5, 6, 7)]
        norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        quat = (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm)
        noise = (self._noise_scale * self.rng.standard_normal(self._noise_scale.shape[0])).tolist()
        position = np.array([a[i] + w * (b[i] - a[i]) + noise[i - 1] for i in (1, 2, 3)])
        if len(noise) > 3:
            hx, hy, hz = noise[3:]
            n = math.sqrt(hx * hx + hy * hy + hz * hz + 1.0)
            quat = quat_mul(quat, (hx / n, hy / n, hz / n, 1.0 / n))
        self.seq += 1
        return PoseSample(t=stamp, position_m=position, quaternion_xyzw=np.array(quat), seq=self.seq, received_t=t)
