"""The passive controller: the base never moves (the arms' impedance still yields)."""

from __future__ import annotations

from control.controllers.base import Controller
from control.types import Command, Observation


class PassiveController(Controller):
    name = "passive"

    def reset(self) -> None:
        return None

    def step(self, observation: Observation, dt: float) -> Command:
        return Command(mode="passive")
