"""The backend contract shared by the pybullet lab and the hardware (lerobot-style), over the
whole life of a trial: the control worker's loop (control/runtime/worker.py) asks nothing else of
a backend and never asks which kind it has.

A trial on any backend: ``start_trial_clock()``; each tick ``read()``, ``send(command)`` and
``samples(obs)`` (what the trial file records of the devices) and ``leader_said_done()``; to stop
at once ``hold()``; at its end ``status()``, ``hold()``, ``end_trial()`` and ``result(...)``. ``connect()`` and
``disconnect()`` bracket a backend's life (one trial for a simulated lab, many on hardware).
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Iterator
from typing import Any

from control.safety import SafetyConfig
from control.types import Command, FloatArray, JointCommandSent, Observation, Recorded

# What the trial file records of a device: the channel and the sample (control/types.py's message set).
Sample = tuple[str, Recorded]


class Backend(ABC):
    """A robot with its sensors; controllers cannot tell implementations apart, nor can the loop."""

    # The loop's period (s): the simulation's step, or the hardware loop's 500 Hz.
    dt: float = 0.002
    # Where a trial's CPU went can be split (the simulated people's steps counted apart,
    # ``people_s``): the simulated labs only; a hardware loop reads no CPU clock.
    splits_cpu: bool = False
    # A robot is there to stop: a safety stop ends the trial (a human-human dyad has none, and its
    # trial is not ended by the robot's limits).
    has_robot: bool = True
    people_s: float = 0.0
    # The joint command sent this tick, where there is one to record.
    last_joint_command: JointCommandSent | None = None
    _trial_t0: float = 0.0  # the clock at the trial's start (start_trial_clock)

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

    @property
    @abstractmethod
    def recorded_sensor_points_b(self) -> dict[str, FloatArray]:
        """Where the F/T sensors the trial file records hold the board (board frame, m)."""

    def safety_config(self) -> SafetyConfig:
        """The safety layer's limits for trials on this backend (the hardware's own, from its
        configuration; the defaults elsewhere)."""
        return SafetyConfig()

    def clock(self) -> float:
        """The backend's clock (s)."""
        return time.monotonic()

    def start_trial_clock(self) -> None:
        """A trial starts now: :meth:`trial_time` counts from here."""
        self._trial_t0 = self.clock()

    def trial_time(self) -> float:
        """Seconds since the trial started."""
        return self.clock() - self._trial_t0

    def time_origin(self) -> float:
        """Where the trial's start is on the clock the backend's samples and observations are
        stamped with (here :meth:`clock`'s): the trial file records their times less this."""
        return self._trial_t0

    def hold(self) -> None:
        """Stop the robot this instant: arms in position hold, the base at zero. A simulated
        robot needs nothing here: it moves only in the loop's steps, and the safety layer's stop
        command is its next one."""
        return None

    @abstractmethod
    def samples(self, obs: Observation) -> Iterator[Sample]:
        """What the trial file records of the devices this tick, at their own rates, besides
        what the loop records of every tick (joints, commands, the base, modes)."""

    def end_trial(self) -> None:
        """After a trial (the robot was held): what the backend does between trials."""
        return None

    def leader_said_done(self) -> bool:
        """Whether the leader has said the trial is done on a device of the backend's (the
        hardware's tablet). The loop asks every tick: it answers from what it already has. A
        simulated leader's "done" is the loop's own to read (``TrialLoop.leader``)."""
        return False

    def status(self) -> dict[str, Any]:
        """The devices' state and statistics at a trial's end (none for a simulated lab)."""
        return {}

    def result(self, leader: Any, modes: list[tuple[float, str]], extra: dict[str, Any]) -> dict[str, Any]:
        """The trial's result (its metrics) at its end, where the backend can compute it from
        what it holds (a simulated lab with a simulated leader); empty otherwise."""
        return {}

    def attach_view(self, view: Any, task: Any) -> None:
        """A 3D view watches the trial about to start (a simulated lab draws itself)."""
        return None

    def draw(self, view: Any, leader: Any) -> None:
        """Update the 3D view for this tick (a simulated lab's scene)."""
        return None
