"""The backends' registry (control/backends/__init__.py): each kind by name, behind one contract."""

from __future__ import annotations

import pytest

from control.backends import BACKENDS, make_backend
from control.backends.base import Backend
from control.backends.sim.backend import SimBackend
from control.backends.sim.dyad import DyadBackend
from control.config import LabConfig


def test_every_kind_is_made_by_name_and_an_unknown_one_is_named() -> None:
    assert set(BACKENDS) == {"sim", "dyad", "hardware"}
    lab = LabConfig()
    sim = make_backend("sim", lab, seed=1, start_pose=(0.0, 0.0, 0.0))
    dyad = make_backend("dyad", lab, seed=1, start_pose=(0.0, 0.0, 0.0))
    assert isinstance(sim, SimBackend)
    assert isinstance(dyad, DyadBackend)
    assert all(isinstance(b, Backend) for b in (sim, dyad))
    assert sim.dt == dyad.dt == lab.physics.dt_s
    with pytest.raises(ValueError, match="no backend 'mujoco'; known: dyad, hardware, sim"):
        make_backend("mujoco")
