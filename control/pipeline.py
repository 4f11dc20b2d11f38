"""One tick of the follower: controller (with its estimation), then the safety layer.

Data flows one way: backend -> estimation -> controller -> safety -> backend. The trial loop
(:mod:`control.runtime.loop`) calls :meth:`FollowerPipeline.tick` and, once the backend has
applied the command, :meth:`FollowerPipeline.applied`, which keeps the mode timeline.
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
    # The modes of the commands as applied, (t, mode) at each change.
    mode_timeline: list[tuple[float, str]] = field(default_factory=list)
    # This tick's commands: the controller's own, and the safe one after the safety layer.
    last_controller_command: Command | None = None
    last_command: Command | None = None

    def reset(self) -> None:
        self.controller.reset()
        self.safety.reset()
        self.mode_timeline.clear()
        self.last_controller_command = self.last_command = None

    def tick(self, observation: Observation, dt: float) -> Command:
        """The safe command for this tick (the controller's own: ``last_controller_command``)."""
        command = self.controller.step(observation, dt)
        safe = self.safety.filter(observation, command, dt)
        self.last_controller_command = command
        self.last_command = safe
        return safe

    def applied(self, t: float, command: Command) -> bool:
        """Note the command as the backend applied it at ``t``; whether its mode changed."""
        mode = command.mode
        if self.mode_timeline and self.mode_timeline[-1][1] == mode:
            return False
        self.mode_timeline.append((t, mode))
        return True
