"""The backend contract shared by the pybullet lab and the hardware (lerobot-style)."""

from __future__ import annotations

from abc import ABC, abstractmethod

from control.safety import SafetyConfig
from control.types import Command, Observation


class Backend(ABC):
    """A robot with its sensors; controllers cannot tell implementations apart."""

    @abstractmethod
    def connect(self) -> None:
        """Open devices or build the simulated world."""

    @abstractmethod
    def disconnect(self) -> None:
        """Stop the robot and release devices. Safe to call twice."""

    @abstractmethod
    def read(self) -> Observation:
        """Return the newest sample of every stream, each with its own timestamp."""

    @abstractmethod
    def send(self, command: Command) -> Command:
        """Apply a command for one tick.

        Returns:
            The command as actually applied, after the backend's own clamping (wheel limits).
        """

    def safety_config(self) -> SafetyConfig:
        """The safety layer's limits for trials on this backend (the hardware's own, from its
        configuration; the defaults elsewhere)."""
        return SafetyConfig()
