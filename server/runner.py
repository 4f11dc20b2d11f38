"""What the protocol server needs from the control process, and its implementation on the
supervisor. The server never imports pybullet or torch: it sends typed messages.

A :class:`TrialRunner` starts one trial at a time and reports every trial's end through the
``on_ended`` callback it was given (from another thread), including a crash of the control
process mid-trial (reported by the supervisor as ``aborted`` with the reason).
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from control.runtime import messages as m
from control.vocabulary import Outcome


class RunnerError(RuntimeError):
    """The control process could not run the request (not running, refused, timed out).
    ``held_presses``: it refused a start because it holds these E-STOP presses, not yet reset."""

    def __init__(self, message: str, *, held_presses: list[str] | None = None) -> None:
        super().__init__(message)
        self.held_presses = list(held_presses or [])


@dataclass(frozen=True)
class TrialRequest:
    trial_key: str
    controller: str
    task: str
    direction: str
    seed: int
    timeout_s: float
    leader: str = "simulated"
    participant_model: dict[str, Any] | None = None
    # How the simulated leader reads the partner's operating instructions (control.humans.instructions).
    instructions: dict[str, Any] | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    follower: str = "robot"  # "human": a simulated human-human dyad (no robot, no controller)
    sighted: bool = False
    # The controller's parameters over the paper's (the study file's [parameters.LABEL]).
    controller_params: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class TrialOutcome:
    trial_key: str
    outcome: Outcome
    reason: str
    path: str | None
    checksum: str | None
    result: dict[str, Any]
    samples: dict[str, int]


class TrialRunner(Protocol):
    def start(self) -> None: ...

    def run_trial(self, request: TrialRequest) -> str:
        """Start the trial; return its data file's path once the control process has started it."""
        ...

    def stop_trial(self, trial_key: str, reason: str, *, completed: bool = False) -> bool:
        """Ask the running trial to stop (``completed``: the operator says the task is done);
        False when that trial is not running there."""
        ...

    def estop(self, reason: str) -> None: ...

    def release_estop(self, press_ids: list[str]) -> None:
        """An operator reset the E-STOP: the control worker forgets these presses from its own
        line (until then it starts no trial)."""
        ...

    def on_stop_line(self, callback: Callable[[socket.socket], None]) -> None:
        """Give ``callback`` each control worker's own E-STOP line (server/estop_process.py) as
        the worker starts (none: this runner has no worker)."""
        ...

    def show_pose(self, trial_key: str, t: float, board_pose: list[float], base_pose: list[float] | None) -> bool:
        """Between trials, put the 3D view where a recorded trial was at ``t``; False when the
        view cannot show it (no view, no control process, or a trial runs)."""
        ...

    def subscribe(self, listener: Callable[[Any], None]) -> None:
        """Also give ``listener`` every event of the control process (telemetry, safety, ...)."""
        ...

    def status(self) -> dict[str, Any]: ...

    def shutdown(self) -> None: ...


class SupervisedRunner:
    """Runs trials in the supervised control worker (sim or hardware backend)."""

    def __init__(
        self,
        on_ended: Callable[[TrialOutcome], None],
        *,
        backend: str = "sim",
        out_dir: Path,
        realtime: bool = False,
        viser: bool = False,
        viser_port: int = 0,
        start_timeout_s: float = 60.0,
        hardware_config: str | None = None,
        dry_run: bool = False,
        lsl: bool = False,
    ) -> None:
        from server.supervisor import Supervisor

        self.on_ended = on_ended
        self.backend = backend
        self.out_dir = out_dir
        self.realtime = realtime
        self.viser = viser
        self.viser_port = viser_port
        self.start_timeout_s = start_timeout_s
        self.hardware_config = hardware_config
        self.dry_run = dry_run
        self.lsl = lsl
        self.supervisor = Supervisor(on_event=self._on_event)
        self._lock = threading.Lock()
        self._ready = threading.Event()  # started and configured: a trial may be sent
        self._listeners: list[Callable[[Any], None]] = []

    def _on_event(self, event: Any) -> None:
        if isinstance(event, m.TrialEnded):
            self.on_ended(
                TrialOutcome(
                    event.trial_id, event.outcome, event.reason, event.path, event.checksum, event.result, event.samples
                )
            )
        for listener in self._listeners:
            listener(event)

    def subscribe(self, listener: Callable[[Any], None]) -> None:
        self._listeners.append(listener)

    def start(self) -> None:
        try:
            self.supervisor.start(self.start_timeout_s)
            self._configure("passive")
        finally:
            self._ready.set()  # tried: a start now finds it running (configured on demand) or not

    def _configure(self, controller: str, params: dict[str, Any] | None = None) -> None:
        state = self.supervisor.configure(
            backend=self.backend,
            controller=controller,
            controller_params=dict(params or {}),
            realtime=self.realtime,
            out_dir=str(self.out_dir),
            viser=self.viser,
            viser_port=self.viser_port,
            hardware_config=self.hardware_config,
            dry_run=self.dry_run,
            lsl=self.lsl,
        )
        if isinstance(state, m.Error):
            self.supervisor.configuration = None  # not applied: the next trial configures again
            raise RunnerError(f"the control process refused the configuration: {state.message}")

    def run_trial(self, request: TrialRequest) -> str:
        # A start while the control process is still starting waits for it (it was refused by the
        # worker before: "configure the worker before starting a trial").
        if not self._ready.wait(self.start_timeout_s):
            raise RunnerError(f"the control process did not become ready within {self.start_timeout_s:.0f} s")
        with self._lock:
            if self.supervisor.process is None:
                raise RunnerError("the control process is not running")
            if self.supervisor.current_trial is not None:
                raise RunnerError(f"the control process is running trial {self.supervisor.current_trial.trial_id}")
            configured = self.supervisor.configuration
            robot = request.follower == "robot"
            if configured is None or (
                robot
                and (configured.controller, configured.controller_params)
                != (request.controller, request.controller_params)
            ):
                self._configure(
                    request.controller if robot else "passive", request.controller_params if robot else None
                )
            self.supervisor.start_trial(
                trial_id=request.trial_key,
                task=request.task,
                direction=request.direction,
                seed=request.seed,
                participant=request.participant_model,
                instructions=request.instructions,
                leader=request.leader,
                timeout_s=request.timeout_s,
                metadata=request.metadata,
                follower=request.follower,
                sighted=request.sighted,
            )

            def answers(e: Any) -> bool:
                if isinstance(e, m.Error):  # only this start's refusal (not, e.g., a racing stop's)
                    if e.about is None:  # a message the worker could not read: this start's, if it names it
                        return e.received is not None and request.trial_key in e.received
                    return e.about == "start_trial" and e.trial_id in (None, request.trial_key)
                return isinstance(e, (m.TrialStarted, m.TrialEnded)) and e.trial_id == request.trial_key

            try:
                event = self.supervisor.wait_for(answers, 30.0)
            except TimeoutError:
                raise RunnerError("the control process did not start the trial within 30 s") from None
            if isinstance(event, m.Error):
                raise RunnerError(
                    f"the control process refused the trial: {event.message}",
                    held_presses=event.press_ids if event.code == "estop_held" else None,
                )
            return event.path or ""

    def stop_trial(self, trial_key: str, reason: str, *, completed: bool = False) -> bool:
        current = self.supervisor.current_trial
        if current is None or current.trial_id != trial_key:
            return False
        self.supervisor.stop_trial(reason, completed=completed)
        return True

    def estop(self, reason: str) -> None:
        self.supervisor.estop(reason)

    def release_estop(self, press_ids: list[str]) -> None:
        if self.supervisor.process is not None:
            self.supervisor.release_estop(press_ids)

    def on_stop_line(self, callback: Callable[[socket.socket], None]) -> None:
        self.supervisor.on_stop_line = callback
        if self.supervisor.stop_line is not None:  # a worker already runs
            callback(self.supervisor.stop_line)

    def show_pose(self, trial_key: str, t: float, board_pose: list[float], base_pose: list[float] | None) -> bool:
        s = self.supervisor
        if not self.viser or s.process is None or s.current_trial is not None:
            return False
        s.send(m.ShowPose(trial_id=trial_key, t=t, board_pose=board_pose, base_pose=base_pose))
        return True

    def status(self) -> dict[str, Any]:
        s = self.supervisor
        state = s.last_state
        return {
            "backend": self.backend,
            "running": s.process is not None,
            "state": state.state if state else None,
            "controller": s.configuration.controller if s.configuration else None,
            "trial": s.current_trial.trial_id if s.current_trial else None,
            "viser_port": state.viser_port if state else None,
            "deadline_misses": state.deadline_misses if state else 0,
            "estop_held": state.estop_held if state else 0,
            "crashes": list(s.crashes),
        }

    def shutdown(self) -> None:
        self.supervisor.shutdown()


class NoRobot:
    """``COMANIP_CONTROL=none``: the protocol runs, but no trial can start."""

    def start(self) -> None:
        return None

    def run_trial(self, request: TrialRequest) -> str:
        raise RunnerError("this server has no control process (COMANIP_CONTROL=none)")

    def stop_trial(self, trial_key: str, reason: str, *, completed: bool = False) -> bool:
        return False

    def estop(self, reason: str) -> None:
        return None

    def release_estop(self, press_ids: list[str]) -> None:
        return None

    def on_stop_line(self, callback: Callable[[socket.socket], None]) -> None:
        return None

    def show_pose(self, trial_key: str, t: float, board_pose: list[float], base_pose: list[float] | None) -> bool:
        return False

    def subscribe(self, listener: Callable[[Any], None]) -> None:
        return None

    def status(self) -> dict[str, Any]:
        return {
            "running": False,
            "state": None,
            "controller": None,
            "trial": None,
            "viser_port": None,
            "deadline_misses": 0,
            "estop_held": 0,
            "crashes": [],
        }

    def shutdown(self) -> None:
        return None
