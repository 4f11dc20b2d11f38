"""Simulated dyad trials end to end: completion, determinism, the leader's cues."""

import numpy as np
import pytest

from control.config import LabConfig
from control.controllers import CONTROLLERS
from control.errors import ConfigError
from control.humans.follower import evidence
from control.trial import run_sim_trial


@pytest.mark.parametrize(
    ("task", "direction"), [("translation", "left"), ("translation", "right"), ("rotation", "cw"), ("rotation", "ccw")]
)
def test_blind_human_dyad_completes_the_task_in_each_direction(task, direction):
    result = run_sim_trial(task, direction, seed=7)
    assert result.status == "completed"
    assert result.final_position_error_m < 0.06
    assert result.final_angle_error_rad < 0.07
    assert result.completion_time_s is not None
    assert 3.0 < result.completion_time_s < 20.0  # Table avg_std: 7.1 +- 2.9 s (rotations), 7.2 +- 1.6 s
    moved = (
        result.trajectory[-1, 2 if task == "translation" else 3]
        - result.trajectory[0, 2 if task == "translation" else 3]
    )
    assert np.sign(moved) == (1.0 if direction in ("left", "ccw") else -1.0)


@pytest.mark.slow  # six whole trials; each kind of dyad completing is the suite's (above, and test_worker)
def test_sighted_dyad_is_not_slower_than_blind_on_average():
    blind = [run_sim_trial("translation", "left", seed=s).completion_time_s or np.inf for s in range(3)]
    sighted = [run_sim_trial("translation", "left", seed=s, sighted=True).completion_time_s or np.inf for s in range(3)]
    assert np.mean(sighted) <= np.mean(blind)


def test_blind_follower_first_mistakes_a_translation_for_a_rotation_then_translates():
    # Section lmsc: "the follower often guessed the leader's intent incorrectly, and began to
    # rotate"; here 4 of the blind right translations of seeds 0-19 begin so, seed 5 among them.
    result = run_sim_trial("translation", "right", seed=5)
    modes = [m for _, m in result.follower_modes]
    assert modes[0] == "rotate"
    assert "translate" in modes
    assert result.leader_corrections >= 1


def test_same_seed_gives_identical_samples_and_another_seed_does_not():
    a = run_sim_trial("rotation", "ccw", seed=11, timeout_s=3.0)
    b = run_sim_trial("rotation", "ccw", seed=11, timeout_s=3.0)
    c = run_sim_trial("rotation", "ccw", seed=12, timeout_s=3.0)
    np.testing.assert_array_equal(a.trajectory, b.trajectory)
    assert a.samples == b.samples
    assert not np.array_equal(a.trajectory, c.trajectory)


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_every_registered_controller_runs_a_trial_as_the_robot_follower(name):
    result = run_sim_trial("translation", "left", seed=2, follower="robot", controller=name, timeout_s=6.0)
    assert result.samples["joints"] > 0
    assert result.samples["ft_left"] > 0
    assert result.extra["controller"] == name


def test_admittance_follower_completes_a_translation_with_the_simulated_leader():
    result = run_sim_trial("translation", "right", seed=4, follower="robot", controller="admittance")
    assert result.status == "completed"


def test_blind_follower_evidence_reads_the_papers_cues_not_thresholds():
    # A sideways push that agrees with the roll (tau_z = -3, tau_x = +1.5: a left translation) is
    # evidence for translating; the same roll with no push, for rotating.
    t, r = evidence(-3.0, 1.5, 0.0, 0.0, "hold", 3.0, 1.5)
    assert t > r
    t, r = evidence(0.0, 1.5, 0.0, 0.0, "hold", 3.0, 1.5)
    assert r > t == 0.0
    # Continuous, not a threshold test: half the cue is half the evidence.
    assert evidence(-1.5, 1.5, 0.0, 0.0, "hold", 3.0, 1.5)[0] == pytest.approx(
        0.5 * evidence(-3.0, 1.5, 0.0, 0.0, "hold", 3.0, 1.5)[0]
    )
    # A rotating follower that feels the leader resist the turn early on reads "translate";
    # late in the turn the same resistance is the leader slowing down.
    assert evidence(4.0, 2.0, -0.2, -0.2, "rotate", 3.0, 1.5)[0] > 0.0
    assert evidence(4.0, 2.0, -0.2, -1.2, "rotate", 3.0, 1.5)[0] == 0.0
    # A translating follower reads a z-torque against the yaw as straightening, not a turn.
    assert evidence(4.0, 2.0, -0.2, -0.2, "translate", 3.0, 1.5) == (0.0, 0.0)
    # A twist beyond the person's scale that keeps turning the board from the heading it
    # translates at is a turn, with no roll at all (the sign of a tau_x near zero is noise) ...
    assert evidence(4.0, 0.0, 0.2, 0.2, "translate", 3.0, 1.5)[1] == pytest.approx(4.0 / 3.0 - 1.0)
    # ... unless a roll that agrees with a translation explains it (a push pivots the board).
    assert evidence(4.0, -1.5, 0.2, 0.2, "translate", 3.0, 1.5)[1] == 0.0
    # A rotating follower whose board the leader flexes back early in the turn reads "not a
    # turn" even when the board has stopped turning (section lmsc's flexed arm).
    assert evidence(-4.0, 0.0, 0.0, 0.2, "rotate", 3.0, 1.5)[0] == pytest.approx(4.0 / 3.0 - 1.0)
    assert evidence(-4.0, 0.0, 0.0, 0.8, "rotate", 3.0, 1.5)[0] == 0.0


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"task": "fly", "direction": "left"}, "'fly'"),
        ({"task": "rotation", "direction": "left"}, "'left'"),
        ({"task": "translation", "direction": "left", "follower": "dog"}, "'dog'"),
        ({"task": "translation", "direction": "left", "follower": "robot", "controller": "magic"}, "'magic'"),
    ],
)
def test_bad_trial_arguments_raise_config_errors_naming_the_value(kwargs, fragment):
    with pytest.raises(ConfigError, match=fragment):
        run_sim_trial(seed=1, **kwargs)


def test_non_integer_seed_is_rejected():
    with pytest.raises(ConfigError, match="seed"):
        run_sim_trial("translation", "left", seed=1.5)  # type: ignore[arg-type]


def test_lab_config_defaults_are_the_papers():
    cfg = LabConfig()
    assert cfg.board.mass_kg == 10.3
    assert (cfg.board.length_m, cfg.board.width_m, cfg.board.thickness_m) == (1.22, 0.59, 0.02)
    assert cfg.arm.kp_nm_per_rad == (40.0, 120.0, 40.0, 16.0, 8.0, 10.0, 12.0)
    assert cfg.arm.kd_nms_per_rad == (7.0, 8.0, 4.0, 7.0, 1.5, 1.5, 1.0)
    assert cfg.physics.rate_hz == 500.0
