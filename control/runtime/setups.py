"""Where a trial's backend, people and description come from, per configured backend kind.

The control worker runs every trial the same way (:class:`control.runtime.loop.TrialLoop`); what
differs between the simulated lab and the lab's hardware is set up here, behind one protocol,
:class:`TrialSetup`, chosen by the configured backend's name (:data:`TRIAL_SETUPS`), so that the
worker never asks which kind it runs:

* :class:`SimulatedTrials`: each trial builds its own simulated lab (the robot's, or a dyad's with
  a human follower) and its simulated people; between trials there is no robot to hold.
* :class:`HardwareTrials`: the lab's robot and devices, connected at configuration and kept across
  trials (``session``: held between trials too, on an E-STOP); a real person leads, and the trial
  is shown on the leader's tablet. Always paced in real time, with the deadline budget enforced.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

from control.backends import make_backend
from control.backends.base import Backend
from control.config import LabConfig
from control.humans.body import Leader
from control.humans.follower import HumanFollower
from control.humans.instructions import Reading
from control.humans.interactive import InteractiveLeader, LeaderInput
from control.humans.leader import HumanLeader
from control.humans.params import ParticipantParams
from control.runtime import messages as m
from control.runtime.realtime import request as request_realtime
from control.tasks import Task
from control.trial import trial_streams


@dataclass
class OpenedTrial:
    """A trial's backend, connected and prepared; the controller it runs (a dyad's is the passive
    one: the robot is not there); its leader (None: a real person); its file's description."""

    backend: Backend
    controller: str
    leader: Leader | None
    metadata: dict[str, Any]


class TrialSetup(Protocol):
    # Real time whatever the configuration says (a real robot): paced, the deadline budget
    # enforced, the heap frozen before each trial.
    always_realtime: ClassVar[bool]

    @property
    def session(self) -> Backend | None:
        """The backend kept across trials (held between trials and on an E-STOP), if any."""

    def configure(self, msg: m.Configure, lab: LabConfig, *, os_realtime: bool) -> None: ...

    def open(self, spec: m.StartTrial, task: Task, cfg: m.Configure, lab: LabConfig) -> OpenedTrial: ...

    def close(self) -> None: ...


class SimulatedTrials:
    """Each trial in a simulated lab of its own, with its simulated people."""

    always_realtime: ClassVar[bool] = False

    def __init__(self, leader_input: LeaderInput) -> None:
        self.leader_input = leader_input  # the console's keys, for an interactive leader

    @property
    def session(self) -> Backend | None:
        return None

    def configure(self, msg: m.Configure, lab: LabConfig, *, os_realtime: bool) -> None:
        return None

    def open(self, spec: m.StartTrial, task: Task, cfg: m.Configure, lab: LabConfig) -> OpenedTrial:
        rng_leader, rng_follower, rng_noise, rng_noise_f, rng_sensors = trial_streams(spec.seed)
        params = (
            ParticipantParams.from_dict(spec.participant) if spec.participant else ParticipantParams.sample(rng_leader)
        )
        reading = Reading.from_dict(spec.instructions, "instructions")
        dyad = spec.follower == "human"
        if dyad and spec.leader != "simulated":
            raise ValueError("a human-human trial needs the simulated leader")
        backend: Any = make_backend(
            "dyad" if dyad else "sim", lab, seed=int(rng_sensors.integers(2**31)), start_pose=task.start
        )
        backend.connect()
        dt = lab.physics.dt_s
        if spec.leader == "interactive":
            leader: Leader = InteractiveLeader(task, lab.board, backend.lab.height, dt, self.leader_input)
        elif dyad:
            leader = HumanLeader(
                task, params, lab.board, backend.lab.height, rng_noise, dt, partner_sighted=spec.sighted
            )
            follower_params = (
                ParticipantParams.from_dict(spec.follower_participant)
                if spec.follower_participant
                else ParticipantParams.sample(rng_follower)
            )
            backend.follower = HumanFollower(
                follower_params, lab.board, backend.lab.height, rng_noise_f, dt, sighted=spec.sighted, task=task
            )
        else:
            leader = HumanLeader(task, params, lab.board, backend.lab.height, rng_noise, dt, instructions=reading)
        backend.leader = leader
        backend.people_clock = time.thread_time  # the people's share of the trial's CPU split
        metadata = {
            "controller": "human" if dyad else cfg.controller,
            "follower": "human-sighted" if dyad and spec.sighted else "human-blind" if dyad else "robot",
            "backend": cfg.backend,
            "realtime": cfg.realtime,
            "leader": spec.leader,
            "participant": params.__dict__ if spec.leader == "simulated" else None,
            "instructions": reading.to_dict() if spec.leader == "simulated" else None,
            "dt_s": dt,
        }
        return OpenedTrial(backend, "passive" if dyad else cfg.controller, leader, metadata)

    def close(self) -> None:
        return None


class HardwareTrials:
    """The lab's robot and devices, connected once per configuration and kept across trials."""

    always_realtime: ClassVar[bool] = True

    def __init__(self, leader_input: LeaderInput) -> None:
        self.backend: Any = None  # the connected HardwareBackend
        self._key: tuple[str | None, bool] | None = None

    @property
    def session(self) -> Backend | None:
        return self.backend

    def configure(self, msg: m.Configure, lab: LabConfig, *, os_realtime: bool) -> None:
        """Connect the devices of ``msg.hardware_config`` (again only when it or the dry run
        changed); ``os_realtime``: this is the control process, which asks the OS for real-time
        scheduling (not an in-process caller such as a test)."""
        if not msg.hardware_config:
            raise ValueError(
                "the hardware backend needs hardware_config (COMANIP_HARDWARE_CONFIG: the lab's hardware TOML)"
            )
        from control.backends.hardware.backend import load_hardware_config

        wanted = (msg.hardware_config, msg.dry_run)
        if self.backend is not None and self._key == wanted:
            return
        self.close()
        hw_config = load_hardware_config(msg.hardware_config)
        backend: Any = make_backend("hardware", hw_config, dry_run=msg.dry_run or None)
        if os_realtime and not backend.dry_run:
            # Before the devices start their threads: they inherit the scheduling.
            backend.realtime = request_realtime(hw_config.realtime)
        backend.connect()
        self.backend, self._key = backend, wanted

    def open(self, spec: m.StartTrial, task: Task, cfg: m.Configure, lab: LabConfig) -> OpenedTrial:
        """A real person leads; the trial ends when the leader says done on the tablet, when the
        operator says it is done (``StopTrial(completed=True)``) or stops it, or at its timeout."""
        backend = self.backend
        if backend is None:
            raise ValueError("configure the hardware backend before starting a trial")
        if spec.leader != "simulated" or spec.follower != "robot":
            raise ValueError("on hardware the leader is the participant and the follower the robot")
        metadata = {
            "controller": cfg.controller,
            "backend": "hardware",
            "dry_run": backend.dry_run,
            "realtime": True,
            "leader": "participant",
            "follower": "robot",
            "dt_s": backend.dt,
            "raw_device_channels": True,
        }
        backend.prepare(
            {
                "trial_id": spec.trial_id,
                "task": spec.task,
                "direction": spec.direction,
                "seed": spec.seed,
                "timeout_s": spec.timeout_s,
                "participant": spec.participant,
                "metadata": spec.metadata,
            }
        )
        backend.drain()  # what arrived before the trial is not the trial's
        return OpenedTrial(backend, cfg.controller, None, metadata)

    def close(self) -> None:
        """A zero twist, then the devices are released."""
        if self.backend is not None:
            self.backend.disconnect()
            self.backend, self._key = None, None


# The configured backend kind (``Configure.backend``) -> how its trials are set up.
TRIAL_SETUPS: dict[str, type[SimulatedTrials] | type[HardwareTrials]] = {
    "sim": SimulatedTrials,
    "hardware": HardwareTrials,
}
