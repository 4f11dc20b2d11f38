"""The simulated people: one model for every partner, its population, noise, plan and learning."""

from __future__ import annotations

import ast
import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from control.errors import ConfigError
from control.humans import adaptation
from control.humans.body import HandNoise, OUNoise, SmoothNoise
from control.humans.instructions import Reading
from control.humans.minjerk import MJ_PEAK_RATE, PlanProfile
from control.humans.params import LEARNED, ParticipantParams, load_population, read_population, validate_population

HUMANS = Path(__file__).resolve().parents[2] / "control" / "humans"


def test_the_person_model_knows_no_controller():
    """Nothing under control/humans imports a controller or names one: the same person meets
    EVIC, NNPC, BMVIC and a human partner."""
    for path in HUMANS.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                assert not node.module.startswith("control.controllers"), f"{path.name} imports {node.module}"
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                assert node.value.lower() not in ("evic", "nnpc", "bmvic", "trigger", "firm"), (
                    f"{path.name} names {node.value!r}"
                )
    import control.trial as trial

    assert not hasattr(trial, "LEADER_STRATEGY")
    from control.humans.leader import HumanLeader

    assert "strategy" not in HumanLeader.__init__.__code__.co_varnames


def test_the_learning_rule_gives_the_same_change_for_the_same_experience_with_any_partner():
    late = {"response_latency_s": 3.0, "speed_ratio": 0.8, "corrections": 0}
    a, b = adaptation.Learner(), adaptation.Learner()
    assert a.update("A", "translation", late, practice=True) == b.update("B", "translation", late, practice=True)
    after = a.current("A")
    assert after["cue_gain"] > 1.0
    assert after["pace"] < 1.0
    assert after["firmness"] == 1.0
    # A partner who runs ahead towards the goal is gone along with: no firmer hold for it.
    prompt_and_fast = {"response_latency_s": 0.4, "speed_ratio": 1.2, "corrections": 0, "ahead_time_s": 3.0}
    learned = adaptation.adapt(adaptation.START, prompt_and_fast)
    assert learned["firmness"] == 1.0
    assert learned["cue_gain"] < 1.0
    assert learned["pace"] > 1.0
    # Only a board that went against the intent makes it hold harder.
    assert adaptation.adapt(adaptation.START, {**prompt_and_fast, "corrections": 1})["firmness"] > 1.0


def _practise(experience_of, attempts: int = 40) -> list[dict[str, float]]:
    """The habits after each of ``attempts`` practice attempts with a partner whose answer to the
    habits it meets is ``experience_of(habits)``."""
    learner = adaptation.Learner()
    out = []
    for _ in range(attempts):
        out.append(learner.update("A", "translation", experience_of(learner.current("A")), practice=True))
    return out


def test_learning_converges_with_a_partner_that_helps():
    """A partner that answers at once and carries the board at its own speed (1.15 times what the
    person plans at pace 1): cue strength falls, pace converges to the partner's speed, firmness
    stays at 1; each habit's distance to its limit shrinks by 1 - RATE an attempt."""
    own = 1.15
    history = _practise(
        lambda habits: {"response_latency_s": 0.3, "corrections": 0, "speed_ratio": own / habits["pace"]}
    )
    last = history[-1]
    assert last["cue_gain"] == pytest.approx(adaptation.CUE_LESS, abs=1e-4)
    assert last["pace"] == pytest.approx(own, abs=1e-4)
    assert last["firmness"] == 1.0
    gaps = [abs(h["pace"] - own) for h in history[:8]]
    assert all(b == pytest.approx((1.0 - adaptation.RATE) * a, rel=1e-9) for a, b in itertools.pairwise(gaps))


def test_learning_converges_with_a_partner_that_resists():
    """A partner that answers late and pushes the board the wrong way (the leader corrects): cue
    strength and firmness rise to their targets and stop there, pace is left alone (a move that
    never got to 95 % says nothing of speed)."""
    history = _practise(lambda habits: {"response_latency_s": None, "corrections": 2, "speed_ratio": None})
    last = history[-1]
    assert last["cue_gain"] == pytest.approx(adaptation.CUE_MORE, abs=1e-4)
    assert last["firmness"] == pytest.approx(adaptation.FIRMER, abs=1e-4)
    assert last["pace"] == 1.0
    steps = [abs(b["firmness"] - a["firmness"]) for a, b in itertools.pairwise(history)]
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(steps))


def test_learning_stops_after_the_first_trials_of_a_type_but_practice_always_teaches():
    slow = {"response_latency_s": None, "speed_ratio": 0.8}
    learner = adaptation.Learner()
    for _ in range(adaptation.LEARNING_TRIALS):
        learner.update("A", "rotation", slow)
    frozen = learner.current("A")
    learner.update("A", "rotation", slow)
    assert learner.current("A") == frozen
    assert learner.update("A", "translation", slow) != frozen  # another task type still teaches
    for _ in range(50):
        learner.update("A", "translation", slow, practice=True)
    for name, (lo, hi) in adaptation.BOUNDS.items():
        assert lo <= learner.current("A")[name] <= hi


def test_the_bundled_population_validates_and_draws_the_same_person_from_the_same_seed():
    pop = load_population()
    assert set(pop) == {f for f in ParticipantParams.__dataclass_fields__ if f not in LEARNED}
    a = ParticipantParams.sample(np.random.default_rng(4))
    b = ParticipantParams.sample(np.random.default_rng(4))
    assert a == b
    assert all(getattr(a, k) == 1.0 for k in LEARNED)


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        (lambda p: p.pop("tension_n"), "no distribution for tension_n"),
        (
            lambda p: p.update(wingspan={"dist": "uniform", "lo": 1, "hi": 2}),
            "'wingspan' is not a drawn participant field",
        ),
        (lambda p: p["hesitancy"].update(dist="cauchy"), "hesitancy.dist must be one of"),
        (lambda p: p["hesitancy"].pop("median"), "hesitancy.median"),
        (lambda p: p["max_hand_force_n"].update(lo=30.0, hi=10.0), "max_hand_force_n.lo"),
        (lambda p: p["reaction_delay_s"].update(lo="fast"), "reaction_delay_s.lo must be a number"),
        (lambda p: p["reaction_delay_s"].update(lo=-3.0, hi=-2.0), "reaction_delay_s"),
    ],
)
def test_a_population_that_does_not_validate_names_the_field(change, fragment):
    pop = load_population()
    change(pop)
    with pytest.raises(ConfigError, match=fragment):
        validate_population(pop)


def test_a_population_file_that_is_not_toml_is_named(tmp_path):
    bad = tmp_path / "p.toml"
    bad.write_text("[x\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        read_population(bad)


def test_an_unknown_participant_field_is_named():
    with pytest.raises(ConfigError, match=r"unknown participant field.*trigger_tz_nm"):
        ParticipantParams.from_dict({"trigger_tz_nm": 3.0})


def test_hand_noise_has_its_stated_level_and_a_tremor_peak_near_10_hz():
    dt = 0.01
    noise = HandNoise(np.random.default_rng(1), 0.1, 0.0, dt, (1,))
    x = np.array([float(noise.step()[0]) for _ in range(60_000)])
    assert np.std(x) == pytest.approx(0.1, rel=0.1)
    spectrum = np.abs(np.fft.rfft(x - x.mean())) ** 2
    freqs = np.fft.rfftfreq(x.size, dt)
    assert 8.0 < freqs[np.argmax(spectrum)] < 12.0


def test_slow_noise_has_a_bounded_rate_where_a_single_ou_stage_does_not():
    """The derivative of one OU stage grows as the sampling gets finer; two stages do not: the
    torque rate (and so the MTM) must come from the person, not from the analysis' low-pass."""

    def rate_std(make, dt):
        n = make(dt)
        x = np.array([float(n.step()[0]) for _ in range(int(200 / dt))])
        return float(np.std(np.diff(x) / dt))

    ou = [rate_std(lambda dt: OUNoise(np.random.default_rng(2), 1.0, 0.4, dt, (1,)), dt) for dt in (0.01, 0.0025)]
    smooth = [
        rate_std(lambda dt: SmoothNoise(np.random.default_rng(2), 1.0, 0.4, dt, (1,)), dt) for dt in (0.01, 0.0025)
    ]
    assert ou[1] > 1.7 * ou[0]
    assert smooth[1] == pytest.approx(smooth[0], rel=0.15)
    s = SmoothNoise(np.random.default_rng(3), 2.0, 0.4, 0.01, (1,))
    assert np.std([float(s.step()[0]) for _ in range(100_000)]) == pytest.approx(2.0, rel=0.15)


def test_a_long_plan_cruises_at_the_steady_speed_and_a_short_one_is_minimum_jerk():
    long = PlanProfile(3.0, 0.35, 2.0)
    assert long.cruise
    mid = [long.rate(s) * long.extent / long.duration_s for s in np.linspace(0.45, 0.55, 5)]
    assert mid == pytest.approx([0.35] * 5, rel=1e-6)
    assert long.position(1.0) == pytest.approx(1.0)
    assert long.position(0.5) == pytest.approx(0.5)
    short = PlanProfile(1.0, 0.35, 2.0)
    assert not short.cruise
    assert short.duration_s == pytest.approx(MJ_PEAK_RATE * 1.0 / (0.35 * math.sqrt(0.5)))
    for frac in (0.05, 0.5, 0.9):
        assert short.position(short.phase_of(frac)) == pytest.approx(frac, abs=1e-6)


def _leader(kind: str = "translation", direction: str = "left", **params: Any) -> Any:
    from control.config import BoardConfig
    from control.humans.body import BoardHistory, BoardState
    from control.humans.leader import HumanLeader
    from control.tasks import make_task

    task = make_task(kind, direction)
    leader = HumanLeader(task, ParticipantParams(**params), BoardConfig(), 0.8, np.random.default_rng(5), 0.002)
    board, history = BoardState(), BoardHistory(0.002)
    return leader, board, history


def _hold(leader, board, history, pose, t0: float, seconds: float) -> float:
    """The board held still at ``pose`` (x, y, yaw) while the leader thinks, from ``t0``."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    board.set(t0, (pose[0], pose[1], 0.8), (c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    t = t0
    while t < t0 + seconds and not leader.done:
        board.t = t
        for _ in range(5):
            history.push(board)
        leader.think(t, board, history)
        t += leader.think_dt
    return t


def test_a_board_settled_at_the_goal_is_done_though_the_plan_is_not_over():
    """A plan that stalled (a partner's end it waits for) does not keep a board that rests at
    the goal from being done."""
    leader, board, history = _leader(aim_error_translation=0.0)
    t = _hold(leader, board, history, (0.0, 0.0, 0.0), 0.0, leader.t_plan + 0.2)
    assert not leader.done
    goal = leader.task.goal
    _hold(leader, board, history, goal, t, 1.0)
    assert leader.done
    assert leader.s < 1.0


def test_a_board_off_the_goal_is_done_only_within_the_widened_tolerance_or_nearly_there_after_the_last_adjustment():
    """Each fine adjustment widens what the leader accepts (tolerance_scale); after the last one
    (MAX_ADJUSTMENTS) it settles for a board that is nearly there (within a tenth of the move),
    never for one far off: a turn left a third short is not done, whoever the partner."""
    from control.humans.leader import (
        GOAL_ANGLE_TOL_RAD,
        GOAL_POSITION_TOL_M,
        MAX_ADJUSTMENTS,
        settle_bounds,
        settles_for,
        tolerance_scale,
    )
    from control.tasks import make_task

    assert [tolerance_scale(n) for n in range(6)] == [1.0, 1.5, 2.0, 2.5, 3.0, 3.0]
    leader0 = _leader(aim_error_translation=0.0)[0]
    goal = np.array(leader0.task.goal)
    move = float(np.hypot(*leader0.task.delta[:2]))
    # Nearly there (0.13 m short, within a tenth of the 1.35 m move) but turned 0.2 rad: beyond
    # every widened tolerance, within the slack of one who settles.
    off = goal - np.array([0.0, 0.13, 0.2])
    far = goal - np.array([0.0, 0.3 * move, 0.0])  # a third of the move short
    assert tolerance_scale(MAX_ADJUSTMENTS) * GOAL_ANGLE_TOL_RAD < 0.2
    assert 0.1 * move > 0.13

    def done_at_rest(adjustments: int, pose: np.ndarray) -> bool:
        """Whether a leader whose last plan is over says done with the board at rest at ``pose`` for 3 s."""
        leader, _, _ = _leader(aim_error_translation=0.0)
        leader.adjustments, leader.s = adjustments, 1.0
        for k in range(300):
            leader._update_done(leader.t_plan + 0.01 * k, pose[0], pose[1], pose[2], 0.0, 0.0, 0.0)
        return bool(leader.done)

    for adjustments, done in ((MAX_ADJUSTMENTS - 1, False), (MAX_ADJUSTMENTS, True)):
        assert done_at_rest(adjustments, off) is done, adjustments
        assert not done_at_rest(adjustments, far), adjustments
        near = goal - np.array([0.0, 0.9 * tolerance_scale(adjustments) * GOAL_POSITION_TOL_M, 0.0])
        assert done_at_rest(adjustments, near), adjustments
    # A turn: nearly there is a tenth of the turn, and the centre near its cross.
    turn = make_task("rotation", "ccw")
    gx, gy, gyaw = turn.goal
    assert settles_for(turn, gx + 0.1, gy, gyaw - 0.15)
    assert not settles_for(turn, gx, gy, gyaw - 0.5)
    assert not settles_for(turn, gx + 0.8, gy, gyaw)  # turned, but about the far end: 0.8 m off
    pos_max, ang_max = settle_bounds(turn)
    assert settles_for(turn, gx + 0.99 * pos_max, gy, gyaw - 0.99 * ang_max)
    assert not settles_for(turn, gx, gy, gyaw - 1.01 * ang_max)


def test_a_fine_adjustment_that_does_not_move_the_board_is_given_up():
    """Stuck is judged by how far the board moved, not by a share of the plan: the jitter of a
    still board is a large share of a 5 cm adjustment, and must not keep it alive."""
    from control.humans.leader import STUCK_S

    leader, _, _ = _leader(aim_error_translation=0.0)
    goal = np.array(leader.task.goal)
    leader.adjustments = 1
    leader._new_plan(goal - np.array([0.0, 0.05, 0.0]), 0.0)
    t, k = 0.0, 0
    aim = np.zeros(3)
    while t < STUCK_S + 1.0 and leader.s < 1.0:
        jitter = 0.05 * (-1) ** k  # +-2.5 mm of a 5 cm plan
        aim = leader.reference()[0] + leader.blend_offset()
        leader._maybe_restart(t, jitter, 0.0, 0.0, 0.0)
        t += 0.01
        k += 1
    assert leader.s == 1.0
    # Given up, the hands stay where they aimed (not at the adjustment's end: a step in force).
    np.testing.assert_allclose(leader.reference()[0] + leader.blend_offset(), aim, atol=1e-9)


def test_the_first_move_aims_off_the_goal_by_the_persons_share_and_a_zero_share_aims_at_it():
    exact, _, _ = _leader("rotation", "ccw", aim_error_rotation=0.0)
    assert exact.aim == 1.0
    goal_turn = float(exact.delta[2])
    aims = []
    for seed in range(200):
        from control.config import BoardConfig
        from control.humans.leader import HumanLeader
        from control.tasks import make_task

        leader = HumanLeader(
            make_task("rotation", "ccw"),
            ParticipantParams(aim_error_rotation=0.1),
            BoardConfig(),
            0.8,
            np.random.default_rng(seed),
            0.002,
        )
        aims.append(float(leader.delta[2]) / goal_turn)
    assert np.std(aims) == pytest.approx(0.1, rel=0.2)
    assert np.mean(aims) == pytest.approx(1.0, abs=0.03)


def test_a_new_start_moves_the_hands_there_without_a_step_in_force():
    """A leader whose partner does not move starts over from where the board is (STUCK_S); its
    hands go from the stalled plan's aim to the new start over a moment (a step there was a
    20-30 N step in force, and dominated a trial's MTM)."""
    leader, board, history = _leader(aim_error_translation=0.0)
    t, step = 0.0, 0.0
    last: np.ndarray | None = None
    board.set(t, (0.0, 0.0, 0.8), board.m, board.v, board.w)
    while t < 8.0 and leader.restarts == 0:
        board.t = t
        for _ in range(5):
            history.push(board)
        leader.think(t, board, history)
        if last is not None:
            step = max(step, float(np.abs(leader.targets - last).max()))
        last = leader.targets.copy()
        t += leader.think_dt
    assert leader.restarts == 1
    assert last is not None
    gap = float(np.abs(last[:, :2].mean(axis=0) - board.position[:2]).max())
    assert gap > 0.05  # the stalled plan's aim was well away from the board
    for _ in range(100):
        board.t = t
        for _ in range(5):
            history.push(board)
        leader.think(t, board, history)
        step = max(step, float(np.abs(leader.targets - last).max()))
        last = leader.targets.copy()
        t += leader.think_dt
    assert step < 0.01  # m per 10 ms think


def test_a_follower_lets_its_pull_go_while_the_board_comes_towards_it():
    """The leader's rule for its anterior pull, and the follower's too: a board that comes
    towards the person makes it let go of its pull, so a partner who pulls less is yielded to
    (a follower that kept pulling 30 N a hand against a leader's 10 N walked backwards with the
    board for 2 m in a lateral task)."""
    from control.config import BoardConfig
    from control.humans.body import BoardHistory, BoardState
    from control.humans.follower import HumanFollower

    def pull_after(speed: float) -> float:
        person = ParticipantParams(tension_n=30.0, tension_variability=0.0, tremor_n=0.0, drift_n=0.0)
        follower = HumanFollower(person, BoardConfig(), 0.8, np.random.default_rng(3), 0.002, sighted=False)
        board, history = BoardState(), BoardHistory(0.002)
        t = 0.0
        while t < 3.0:
            board.set(t, (speed * t, 0.0, 0.8), board.m, (speed, 0.0, 0.0), board.w)
            for _ in range(5):
                history.push(board)
            follower.think(t, board, history)
            t += follower.think_dt
        return float(follower.feedforward[:, 0].sum())

    still, coming = pull_after(0.0), pull_after(0.1)
    assert still == pytest.approx(60.0, rel=0.02)
    assert coming < 0.1 * still


QUIET = {
    "tremor_n": 0.0,
    "drift_n": 0.0,
    "tension_variability": 0.0,
    "aim_error_translation": 0.0,
    "aim_error_rotation": 0.0,
}


def _leader_with(kind: str, direction: str, reading: dict[str, Any] | None = None, **params: Any) -> Any:
    from control.config import BoardConfig
    from control.humans.body import BoardHistory, BoardState
    from control.humans.instructions import Reading
    from control.humans.leader import HumanLeader
    from control.tasks import make_task

    leader = HumanLeader(
        make_task(kind, direction),
        ParticipantParams(**{**QUIET, **params}),
        BoardConfig(),
        0.8,
        np.random.default_rng(5),
        0.002,
        instructions=Reading.from_dict(reading),
    )
    return leader, BoardState(), BoardHistory(0.002)


def _move(leader, board, history, pose_of, seconds: float, record=None) -> None:
    """The board moved as ``pose_of(t) -> (x, y, yaw, vx, vy, wz)`` says (a partner that carries it
    so, whatever the leader does) while the leader's hands act every physics step."""
    t = 0.0
    while t < seconds and not leader.done:
        x, y, yaw, vx, vy, wz = pose_of(t)
        c, s = math.cos(yaw), math.sin(yaw)
        board.set(t, (x, y, 0.8), (c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0), (vx, vy, 0.0), (0.0, 0.0, wz))
        history.push(board)
        forces, points = leader.step(t, board, history)
        if record is not None:
            record(t, forces, points)
        t += leader.dt


def _turning(rate: float, begin: float, end_angle: float):
    def pose(t: float) -> tuple[float, ...]:
        angle = min(max(0.0, t - begin) * abs(rate), end_angle) * math.copysign(1.0, rate)
        moving = begin < t and abs(angle) < end_angle
        return (0.0, 0.0, angle, 0.0, 0.0, rate if moving else 0.0)

    return pose


def _tau_z(forces, points, centre=(0.0, 0.0)) -> float:
    return float(
        sum((p[0] - centre[0]) * f[1] - (p[1] - centre[1]) * f[0] for f, p in zip(forces, points, strict=True))
    )


def test_a_leader_goes_along_with_a_partner_who_turns_the_board_towards_the_goal():
    """A partner that turns the board the intended way at once, at its own 0.4 rad/s, while the
    leader would still be waiting before its turn (as EVIC does): the leader stops waiting, goes
    along (its plan re-anchored to the board), and does not resist the turn, judged from what it
    feels; turned the other way, the same leader resists and corrects."""
    from control.humans.leader import ROTATION_HOLD_S

    leader, board, history = _leader_with("rotation", "ccw", start_delay_s=0.5)
    torques: list[float] = []
    _move(
        leader,
        board,
        history,
        _turning(0.4, 0.7, 1.9),
        5.0,
        lambda t, f, p: torques.append(_tau_z(f, p)) if 1.5 < t < 5.0 else None,
    )
    assert leader.t_plan < 0.5 + ROTATION_HOLD_S
    assert leader.driven_time_s > 2.0
    assert leader.corrections == 0
    # The leader's own torque about the centre while the board turns: no holding back.
    assert min(torques) > -2.0

    wrong, board, history = _leader_with("rotation", "ccw", start_delay_s=0.5)
    against: list[float] = []
    _move(
        wrong,
        board,
        history,
        _turning(-0.4, 0.7, 1.9),
        5.0,
        lambda t, f, p: against.append(_tau_z(f, p)) if 1.5 < t < 5.0 else None,
    )
    assert wrong.driven_time_s == 0.0
    assert wrong.corrections >= 1
    assert max(against) > 5.0  # it pushes the turn back the way it wants


def _roll_effort_log(reading: dict[str, Any] | None) -> tuple[Any, list[tuple[float, float]]]:
    """A left translation carried at 0.3 m/s from 1 s to the goal; the leader's roll effort over time."""
    leader, board, history = _leader_with("translation", "left", reading, start_delay_s=0.5)
    goal = leader.task.goal[1]
    log: list[tuple[float, float]] = []

    def pose(t: float) -> tuple[float, ...]:
        y = min(max(0.0, t - 1.0) * 0.3, goal)
        return (0.0, y, 0.0, 0.0, 0.3 if 0.0 < y < goal else 0.0, 0.0)

    _move(leader, board, history, pose, 8.0, lambda t, f, p: log.append((t, leader.roll_effort)))
    return leader, log


def test_a_held_roll_lasts_until_the_board_is_nearly_there_and_is_let_go_gradually():
    """Told to keep the tilt (a held roll), the leader keeps it while the move is unfinished and
    lets it go once the board would arrive within its reaction time and STOP_MARGIN_S, over
    ROLL_RELEASE_S (no snap); a pulsed roll (as with a person) is over long before."""
    from control.humans.leader import CUE_RAMP_S, ROLL_RELEASE_S, STOP_MARGIN_S

    held_leader, held = _roll_effort_log({"translation": {"roll": "held", "push": "held"}})
    arrive = 1.0 + held_leader.task.goal[1] / 0.3
    let_go = arrive - (held_leader.params.reaction_delay_s + STOP_MARGIN_S)
    assert all(abs(e) == pytest.approx(1.0) for t, e in held if 1.5 < t < let_go - 0.3)
    assert all(e == 0.0 for t, e in held if t > let_go + ROLL_RELEASE_S + 0.2)
    steps = [abs(b[1] - a[1]) for a, b in itertools.pairwise(held)]
    assert max(steps) <= held_leader.think_dt / min(CUE_RAMP_S, ROLL_RELEASE_S) + 1e-9
    _, pulsed = _roll_effort_log(None)
    assert all(e == 0.0 for t, e in pulsed if 3.5 < t < let_go)


def test_the_same_reading_gives_the_same_person_whoever_the_partner_is():
    """The reading of the instructions is the only partner-specific input: the leader built from
    the same parameters, reading and seed behaves identically against the same board (there is no
    other way in), and a different reading changes what it does."""
    runs = [_roll_effort_log({"translation": {"roll": "held", "push": "held"}})[1] for _ in range(2)]
    assert runs[0] == runs[1]
    assert runs[0] != _roll_effort_log({"translation": {"roll": "none", "push": "held"}})[1]


def test_a_leader_told_the_partner_carries_on_keeps_its_pace_while_the_board_lags():
    """A partner who carries the board slowly (0.04 m/s from 0.5 s): lag "wait" (as with a
    person) slows the plan down to the board's pace; lag "go_on" (told that the partner picks the
    motion up) keeps the plan's own pace, and the hands drag the board."""

    def run(lag: str) -> Any:
        leader, board, history = _leader_with(
            "translation", "left", {"translation": {"roll": "none", "push": "held", "lag": lag}}, start_delay_s=0.3
        )
        _move(
            leader,
            board,
            history,
            lambda t: (0.0, 0.04 * max(0.0, t - 0.5), 0.0, 0.0, 0.04 if t > 0.5 else 0.0, 0.0),
            5.0,
        )
        assert leader.restarts == 0
        return leader

    waits, goes_on = run("wait"), run("go_on")
    own_pace = (5.0 - goes_on.t_plan) / goes_on.profile.duration_s
    assert goes_on.s == pytest.approx(own_pace, abs=0.01)
    assert waits.s < own_pace - 0.1
    with pytest.raises(ConfigError, match="lag"):
        Reading.from_dict({"translation": {"lag": "sometimes"}})


def test_a_competency_task_is_a_turn_onto_the_lines_heading_then_a_move_onto_them():
    """From a translated and rotated start (the paper's competency task) the leader turns the
    board to the tape's heading first, then moves it sideways onto the lines, and says done there
    (a partner that carries the board just as the leader plans it)."""
    leader, board, history = _leader_with("competency", "left")
    stages: list[bool] = []

    def follow(t: float) -> tuple[float, ...]:
        (x, y, yaw), (vx, vy, wz) = leader.reference()
        if not stages or stages[-1] != leader.rotation_plan:
            stages.append(leader.rotation_plan)
        return (x, y, yaw, vx, vy, wz)

    _move(leader, board, history, follow, 20.0)
    assert leader.done
    assert stages[:2] == [True, False]
    assert leader._at_goal(*board.p[:2], board.yaw)
