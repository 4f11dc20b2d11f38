"""One simulated trial: a human leader with a human or robot follower, start to "done".

Run one from the shell::

    comanip sim trial --leader human --follower human --task translation --direction left --seed 1 --json
"""

from __future__ import annotations

from typing import Any

import numpy as np

from control.backends import make_backend
from control.backends.sim.backend import sim_result
from control.config import LabConfig
from control.controllers import make_controller
from control.controllers.base import ControllerContext
from control.humans.follower import HumanFollower
from control.humans.instructions import UNINSTRUCTED, Reading
from control.humans.leader import HumanLeader
from control.humans.params import ParticipantParams
from control.pipeline import FollowerPipeline
from control.results import TrialResult
from control.runtime.loop import TrialLoop
from control.safety import SafetyConfig, SafetyLayer
from control.tasks import dyad_pivot_x_m, make_task
from control.validate import choice
from control.validate import seed as validate_seed

FOLLOWERS = ("human", "robot")
# One person model meets every partner: what a participant learned in practice arrives in its
# parameters' learned fields (control/humans/adaptation.py), never as a strategy per controller.


def trial_streams(seed: int) -> list[np.random.Generator]:
    """A trial's random streams from its seed: leader, follower, their noises, sensors."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(5)]


def dyad(seed: int, population: dict[str, Any] | None = None) -> tuple[ParticipantParams, ParticipantParams]:
    """The leader and follower a seed draws (as :func:`run_sim_trial` does from its own seed)."""
    rng_leader, rng_follower, *_ = trial_streams(seed)
    return ParticipantParams.sample(rng_leader, population), ParticipantParams.sample(rng_follower, population)


def repeat_seed(dyad_seed: int, trial: int) -> int:
    """The seed of a dyad's ``trial``-th trial when the same two people (``dyad(dyad_seed)``) do
    several: their hands' noise and the sensors' are new each trial, as a real dyad's are."""
    return (dyad_seed * 1_000_003 + 7919 * (trial + 1)) % (2**31 - 1)


def run_sim_trial(
    task: str,
    direction: str,
    *,
    seed: int,
    leader: str = "human",
    follower: str = "human",
    sighted: bool = False,
    controller: str = "admittance",
    config: LabConfig | None = None,
    safety: SafetyConfig | None = None,
    leader_params: ParticipantParams | None = None,
    follower_params: ParticipantParams | None = None,
    timeout_s: float = 40.0,
    capture: dict[str, Any] | None = None,
    distance_m: float | None = None,
    instructions: Reading | None = None,
    controller_params: dict[str, Any] | None = None,
) -> TrialResult:
    """Run one trial in the lab and return its result.

    Args:
        task: ``translation``, ``rotation`` or ``anterior``.
        direction: ``left|right`` (translation), ``cw|ccw`` (rotation), ``forward|backward``.
        seed: everything random (participants, noise, biases) derives from it.
        leader: only ``human`` (the simulated participant leads).
        follower: ``human`` (a simulated person, blind unless ``sighted``) or ``robot``.
        controller: the robot's controller when ``follower == "robot"``.
        config: the lab; the paper's set-up by default.
        leader_params, follower_params: override the participants drawn from the seed.
        instructions: how the leader reads the robot partner's operating instructions
            (:mod:`control.humans.instructions`); none: as with a human partner.
        timeout_s: the trial ends unfinished after this much simulated time.
        capture: if given, receives the raw samples (``mocap``, ``ft``) of the trial.
        distance_m: a translation's length (the study's by default).
        controller_params: the robot controller's parameters over the paper's
            (:func:`control.controllers.controller_config`).

    Raises:
        ConfigError: an unknown task, direction, role or controller, or a bad seed.
    """
    validate_seed("seed", seed)
    choice("leader", leader, ("human",))
    choice("follower", follower, FOLLOWERS)
    cfg = config or LabConfig()
    pivot = dyad_pivot_x_m(task, cfg.board.length_m) if follower == "human" else 0.0
    the_task = make_task(task, direction, timeout_s=timeout_s, distance_m=distance_m, pivot_x_m=pivot)
    rng_leader, rng_follower, rng_noise_l, rng_noise_f, rng_sensors = trial_streams(seed)
    lp = leader_params or ParticipantParams.sample(rng_leader)
    fp = follower_params or ParticipantParams.sample(rng_follower)
    sensor_seed = int(rng_sensors.integers(2**31))
    dt = cfg.physics.dt_s
    extra: dict[str, Any] = {
        "leader": "human",
        "follower": follower if follower == "robot" else ("sighted" if sighted else "blind"),
    }

    if follower == "robot":
        context = ControllerContext(board=cfg.board, sensors=cfg.sensors, mecanum=cfg.mecanum)
        pipeline = FollowerPipeline(make_controller(controller, context, controller_params), SafetyLayer(safety))
        backend: Any = make_backend("sim", cfg, seed=sensor_seed, start_pose=the_task.start)
    else:
        # The robot is not there: the human follower acts, and the pipeline's controller is the
        # passive one (as in the control worker's human-human trials).
        pipeline = FollowerPipeline(make_controller("passive"), SafetyLayer(safety))
        backend = make_backend("dyad", cfg, seed=sensor_seed, start_pose=the_task.start)
    backend.connect()
    lab = backend.lab
    if follower == "robot":
        human = HumanLeader(
            the_task, lp, cfg.board, lab.height, rng_noise_l, dt, instructions=instructions or UNINSTRUCTED
        )
    else:
        human = HumanLeader(the_task, lp, cfg.board, lab.height, rng_noise_l, dt, partner_sighted=sighted)
        partner = HumanFollower(fp, cfg.board, lab.height, rng_noise_f, dt, sighted=sighted, task=the_task)
        backend.follower = partner
    backend.leader = human
    pipeline.reset()
    loop = TrialLoop(backend=backend, pipeline=pipeline, leader=human, t_end=the_task.timeout_s)
    try:
        outcome, _ = loop.run()
    finally:
        backend.disconnect()
    if follower == "robot":
        extra["controller"] = controller
        if controller_params:
            extra["controller_params"] = dict(controller_params)
        extra["mode_timeline"] = [{"t": round(t, 3), "mode": m} for t, m in pipeline.mode_timeline]
        extra["safety_events"] = [e.to_json() for e in pipeline.safety.events]
        follower_modes = pipeline.mode_timeline
        if outcome == "aborted":
            extra["abort_reason"] = pipeline.safety.events[0].detail if pipeline.safety.events else "safety stop"
    else:
        follower_modes = partner.mode_changes
    if capture is not None:
        capture["mocap"] = list(lab.channels.mocap)
        capture["ft"] = {k: list(v) for k, v in lab.channels.ft.items()}
    return sim_result(the_task, lab, human, follower_modes, extra)
