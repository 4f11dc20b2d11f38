"""Variable impedance laws of Duchaine and Gosselin as the paper uses them.

Eq. forcevic: ``F = m p'' + c p' - alpha F' p'`` and Eq. torquevic: ``tau = I th'' + b th' - beta tau' th'``
are the same first-order law in the velocity ``v = p'``: ``m v' = F - (c - alpha F') v``. Over one
tick we hold ``F``, ``F'`` (zero-order hold) and solve it exactly, so the discrete law matches the
continuous one at the sample times (the paper: "discretized and implemented as a discrete LTI
system, solving for the desired velocity at each time step").
"""

from __future__ import annotations

import math


def vic_velocity_step(
    v: float, force: float, force_rate: float, mass: float, damping: float, weight: float, dt: float
) -> float:
    """One exact ZOH step of ``m v' = F - (c - alpha F') v``.

    ``c_eff = c - alpha F'`` is the effective damping over the step; for ``c_eff`` near zero the
    limit ``v + F dt / m`` (a pure integrator) is used.
    """
    c_eff = damping - weight * force_rate
    x = c_eff * dt / mass
    if abs(x) < 1e-9:
        return v + force * dt / mass
    if x > 50.0 or x < -50.0:
        x = 50.0 if x > 0 else -50.0
    decay = math.exp(-x)
    return decay * v + (1.0 - decay) * force / c_eff
