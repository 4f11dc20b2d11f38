"""The passive controller: the base never moves (the arms' impedance still yields)."""

from __future__ import annotations

from control.controllers.base import Controller, ControllerContext
from control.types import Command, Observation


class PassiveController(Controller):
    name = "passive"

    def __init__(self, context: ControllerContext | None = None) -> None:
        self.context = context

    def reset(self) -> None:
        return None

    def step(self, observation: Observation, dt: float) -> Command:
        return Command(mode="passive")
