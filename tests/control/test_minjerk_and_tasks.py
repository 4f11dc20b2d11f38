"""The minimum-jerk equation and the study's tasks."""

import math

import pytest

from control.errors import ConfigError
from control.humans.minjerk import MJ_PEAK_RATE, min_jerk, min_jerk_rate
from control.tasks import make_task


def test_min_jerk_matches_the_closed_form_polynomial():
    for t in (0.0, 0.1, 0.25, 0.5, 0.8, 1.0):
        assert min_jerk(t) == pytest.approx(10 * t**3 - 15 * t**4 + 6 * t**5)
    assert min_jerk(-1.0) == 0.0
    assert min_jerk(2.0) == 1.0
    assert min_jerk_rate(0.5) == pytest.approx(MJ_PEAK_RATE)


def test_translation_left_moves_along_plus_y_and_rotation_ccw_increases_theta():
    left = make_task("translation", "left", distance_m=1.0)
    assert left.goal == pytest.approx((0.0, 1.0, 0.0))
    ccw = make_task("rotation", "ccw", angle_rad=math.pi / 2)
    assert ccw.goal == pytest.approx((0.0, 0.0, math.pi / 2))
    assert ccw.algorithm1_label == "right_rotation"
    assert make_task("rotation", "cw").algorithm1_label == "left_rotation"


def test_translation_follows_the_board_heading():
    task = make_task("translation", "right", distance_m=2.0, start=(1.0, 1.0, math.pi / 2))
    assert task.goal == pytest.approx((3.0, 1.0, math.pi / 2))


@pytest.mark.parametrize(
    ("kind", "direction", "fragment"),
    [("jump", "left", "'jump'"), ("translation", "cw", "'cw'"), ("rotation", "up", "'up'")],
)
def test_unknown_task_or_direction_is_named_in_the_error(kind, direction, fragment):
    with pytest.raises(ConfigError, match=fragment):
        make_task(kind, direction)


def test_non_positive_distance_is_rejected_by_name():
    with pytest.raises(ConfigError, match="distance_m"):
        make_task("translation", "left", distance_m=0.0)
