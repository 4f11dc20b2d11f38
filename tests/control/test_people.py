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
                assert node.value.lower() not in ("evic", "nnpc", "bmvic", "trigger", "firm"), f"{path.name} names {node.value!r}"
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
    history = _practise(lambda habits: {"response_latency_s": 0.3, "corrections": 0, "speed_ratio": own / habits["pace"]})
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
        (lambda p: p.update(wingspan={"dist": "uniform", "lo": 1, "hi": 2}), "'wingspan' is not a drawn participant field"),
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
    smooth = [rate_std(lambda dt: SmoothNoise(np.random.default_rng(2), 1.0, 0.4, dt, (1,)), dt) for dt in (0.01, 0.0025)]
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


def test_a_board_off_the_goal_is_done_only_within_the_widened_tolerance_or_after_the_last_adjustment():
    """Each fine adjustment widens what the leader accepts (tolerance_scale); after the last one
    (MAX_ADJUSTMENTS) it takes the board where it rests, however far off (the final error says
    how far)."""
    from control.humans.leader import GOAL_POSITION_TOL_M, MAX_ADJUSTMENTS, tolerance_scale

    assert [tolerance_scale(n) for n in range(6)] == [1.0, 1.5, 2.0, 2.5, 3.0, 3.0]
    goal = np.array(_leader(aim_error_translation=0.0)[0].task.goal)
    off = goal - np.array([0.0, 0.2, 0.0])  # 4x the goal tolerance
    assert tolerance_scale(MAX_ADJUSTMENTS) * GOAL_POSITION_TOL_M < 0.2

    def done_at_rest(adjustments: int, pose: np.ndarray) -> bool:
        """Whether a leader whose last plan is over says done with the board at rest at ``pose`` for 3 s."""
        leader, _, _ = _leader(aim_error_translation=0.0)
        leader.adjustments, leader.s = adjustments, 1.0
        for k in range(300):
            leader._update_done(leader.t_plan + 0.01 * k, pose[0], pose[1], pose[2], 0.0, 0.0, 0.0)
        return bool(leader.done)

    for adjustments, done in ((MAX_ADJUSTMENTS - 1, False), (MAX_ADJUSTMENTS, True)):
        assert done_at_rest(adjustments, off) is done, adjustments
        near = goal - np.array([0.0, 0.9 * tolerance_scale(adjustments) * GOAL_POSITION_TOL_M, 0.0])
        assert done_at_rest(adjustments, near), adjustments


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

        leader = HumanLeader(make_task("rotation", "ccw"), ParticipantParams(aim_error_rotation=0.1), BoardConfig(), 0.8, np.random.default_rng(seed), 0.002)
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
