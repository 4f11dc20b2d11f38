"""One tick of the follower: controller (with its estimation), then the safety layer.

Data flows one way: backend -> estimation -> controller -> safety -> backend.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from control.controllers.base import Controller
from control.safety import SafetyLayer
from control.types import Command, Observation


@dataclass
class FollowerPipeline:
    controller: Controller
    safety: SafetyLayer
    mode_timeline: list[tuple[float, str]] = field(default_factory=list)
    last_command: Command | None = None

    def reset(self) -> None:
        self.controller.reset()
        self.safety.reset()
        self.mode_timeline.clear()

    def tick(self, observation: Observation, dt: float) -> Command:
        """The safe command for this tick; mode changes are kept in ``mode_timeline``."""
        command = self.controller.step(observation, dt)
        safe = self.safety.filter(observation, command, dt)
        mode = safe.mode
        if not self.mode_timeline or self.mode_timeline[-1][1] != mode:
            self.mode_timeline.append((observation.t, mode))
        self.last_command = safe
        return safe
