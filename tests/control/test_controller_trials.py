"""The paper's controllers as the robot follower in the lab, with the simulated leader."""

import numpy as np
import pytest

from control.humans.leader import MAX_ADJUSTMENTS, settle_bounds, tolerance_scale
from control.trial import run_sim_trial

POSITION_TOL_M = 0.06
ANGLE_TOL_RAD = 0.07


# One direction of each task in the suite; the other two are its slow runs.
@pytest.mark.parametrize(
    ("task", "direction"),
    [
        ("translation", "left"),
        pytest.param("translation", "right", marks=pytest.mark.slow),
        pytest.param("rotation", "cw", marks=pytest.mark.slow),
        ("rotation", "ccw"),
    ],
)
def test_evic_reads_the_simulated_leaders_cue_in_every_direction(task, direction):
    """Algorithm 1 finds the leader's intent from its cues (the leader knows nothing of EVIC).
    Whether the trial then completes is the people model's prediction, not asserted; a trial
    that completes ends where the leader accepted it."""
    result = run_sim_trial(task, direction, seed=1, follower="robot", controller="evic", timeout_s=25.0)
    modes = [m for _, m in result.follower_modes]
    wanted = {
        "translation": {"left": "left_translation", "right": "right_translation"},
        "rotation": {"cw": "left_rotation", "ccw": "right_rotation"},
    }
    assert wanted[task][direction] in modes  # (a first misreading is possible, as the paper saw)
    if result.status == "completed":
        adjustments = result.extra["leader_experience"]["adjustments"]
        if adjustments < MAX_ADJUSTMENTS:
            widen = tolerance_scale(adjustments)
            assert result.final_position_error_m < POSITION_TOL_M * widen + 0.01
            assert result.final_angle_error_rad < ANGLE_TOL_RAD * widen + 0.01
        else:  # after its last one the leader settles for a board that is nearly there
            pos_max, ang_max = settle_bounds(result.task)
            assert result.final_position_error_m < pos_max + 0.01
            assert result.final_angle_error_rad < ang_max + 0.01


def test_bmvic_rotates_the_board_on_a_lateral_push_meant_as_translation():
    bmvic = run_sim_trial("translation", "left", seed=2, follower="robot", controller="bmvic")
    _t, _, y, yaw = bmvic.trajectory.T
    early = np.abs(y) < 0.3
    assert np.abs(yaw[early]).max() > 0.08
    # ... and it does not complete: the confusion ends in a safety stop or a timeout.
    assert bmvic.status in ("aborted", "timeout")


def test_a_safety_stop_ends_the_trial_as_aborted_with_its_reason():
    result = run_sim_trial("translation", "right", seed=1, follower="robot", controller="bmvic")
    assert result.status == "aborted"
    assert result.extra["safety_events"][0]["rule"] in ("wrench_limit", "stale_ft", "stale_pose")
    assert result.extra["abort_reason"]
