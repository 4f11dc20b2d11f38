"""The controller contract: pure ``step(observation, dt) -> Command``, no I/O, no clocks."""

from __future__ import annotations

from abc import ABC, abstractmethod

from control.types import Command, Observation


class Controller(ABC):
    """A follower controller. Parameters live in a frozen config passed at construction."""

    name: str = ""

    @abstractmethod
    def reset(self) -> None:
        """Forget all internal state (start of a trial)."""

    @abstractmethod
    def step(self, observation: Observation, dt: float) -> Command:
        """Compute this tick's command from the newest observation.

        Args:
            observation: the backend's newest samples, each with its own timestamp.
            dt: the tick period in seconds.

        Returns:
            The base twist (base frame) and the controller's mode.
        """
