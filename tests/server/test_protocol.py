"""Study definitions, counterbalanced schedules and the session state machine."""

from collections import Counter

import pytest

from control.errors import ConfigError
from server.protocol.schedule import hhi_schedule, hri_combinations, hri_schedule
from server.protocol.session import SESSION_STATES, IllegalTransition, check_session_transition, check_trial_transition
from server.protocol.studies import HHIStudy, HRIStudy, bundled_study, parse_study


def hri_study() -> HRIStudy:
    study = bundled_study("hri")
    assert isinstance(study, HRIStudy)
    return study


def hhi_study() -> HHIStudy:
    study = bundled_study("hhi")
    assert isinstance(study, HHIStudy)
    return study


def hri_dict(**changes):
    data = {
        "kind": "hri",
        "name": "t",
        "seed": 1,
        "controllers": {"A": "nnpc", "B": "evic"},
        "task_types": [
            {"name": "translation", "first_direction": "left"},
            {"name": "rotation", "first_direction": "cw"},
        ],
        "survey": {"instrument": "comanip-partner-12"},
    }
    data.update(changes)
    return data


def test_the_papers_studies_load_and_match_the_paper():
    hri = hri_study()
    assert hri.controllers == {"A": "nnpc", "B": "evic"}
    assert [t.trials_per_direction for t in hri.task_types] == [3, 3]
    assert hri.analysed_last_trials_per_task_type == 2
    hhi = hhi_study()
    assert len(hhi.tasks) == 6
    assert hhi.runs_per_task == 6
    assert hhi.blind_fraction == 0.5


@pytest.mark.parametrize(
    ("changes", "fragment"),
    [
        ({"controllers": {"A": "nnpc", "B": "pid"}}, "controllers: B: unknown controller 'pid'"),
        ({"controllers": {"A": "nnpc"}}, "exactly two controllers"),
        ({"task_types": [{"name": "translation", "first_direction": "cw"}]}, "first_direction 'cw'"),
        (
            {"task_types": [{"name": "translation", "first_direction": "left", "trials_per_direction": 0}]},
            "task_types.0.trials_per_direction",
        ),
        ({"surprise": 1}, "surprise"),
        ({"analysed_last_trials_per_task_type": 9}, "exceeds"),
        ({"instructions": {"C": {"translate": "push", "rotate": "tilt"}}}, "instructions: C is not a blinded label"),
        ({"instructions": {"A": {"translate": "push"}}}, "instructions.A.rotate"),
        (
            {
                "instructions": {
                    "A": {"translate": "push", "rotate": "tilt", "simulated": {"rotation": {"roll": "firmly"}}}
                }
            },
            "unknown roll 'firmly'",
        ),
        (
            {"instructions": {"A": {"translate": "push", "rotate": "tilt", "simulated": {"twirl": {}}}}},
            "unknown task kind",
        ),
        (
            {
                "instructions": {
                    "A": {"translate": "push", "rotate": "tilt", "simulated": {"rotation": {"strength": 9}}}
                }
            },
            "strength",
        ),
        ({"parameters": {"C": {"tau_z_threshold_nm": 2.5}}}, "parameters: C is not a blinded label"),
        (
            {"parameters": {"B": {"tau_z": 2.5}}},
            "parameters.B: evic: unknown parameter 'tau_z'; expected one of: .*tau_z_threshold_nm",
        ),
        (
            {"parameters": {"B": {"tau_z_threshold_nm": "high"}}},
            "parameters.B: evic.tau_z_threshold_nm: 'high' is not a float",
        ),
        ({"parameters": {"B": {"tau_z_threshold_nm": -1.0}}}, "parameters.B: evic: tau_z_threshold_nm must be >= 0"),
        ({"parameters": {"A": {"horizon_steps": 2.5}}}, "parameters.A: nnpc.horizon_steps: 2.5 is not a int"),
    ],
)
def test_bad_study_definitions_name_the_field(changes, fragment):
    with pytest.raises(ConfigError, match=fragment):
        parse_study(hri_dict(**changes), "t")


def test_the_bundled_study_gives_operating_instructions_for_both_controllers_and_their_readings():
    """The paper's participants were told how to translate and rotate with each controller; the
    bundled study says it in words for each blinded label, with how a simulated participant reads
    it (a choice of its own cues) and a second reading for the sensitivity run."""
    hri = hri_study()
    assert set(hri.instructions) == set(hri.controllers)
    for given in hri.instructions.values():
        assert given.translate
        assert given.rotate
        assert given.simulated is not None
        assert given.simulated_alternative is not None
        assert given.reading() != given.reading("simulated_alternative")
    # EVIC (B) reads torques (Algorithm 1): its reading keeps the tilt until nearly there.
    assert hri.instructions["B"].reading().rotation.roll == "held"


def test_unknown_bundled_study_is_named():
    with pytest.raises(ConfigError, match="unknown study 'xyz'"):
        bundled_study("xyz")


def test_hri_schedule_has_6_trials_per_task_type_per_controller_and_flags_the_last_2():
    study = hri_study()
    schedule = hri_schedule(study, 0)
    trials = schedule["trials"]
    assert len(trials) == 24
    for label in ("A", "B"):
        for task in ("translation", "rotation"):
            runs = [t for t in trials if t["label"] == label and t["task"] == task]
            assert len(runs) == 6
            first, other = runs[0]["direction"], runs[1]["direction"]
            assert first != other
            assert [t["direction"] for t in runs] == [first, other] * 3  # alternating pairs
            assert [t["analysed"] for t in runs] == [False] * 4 + [True] * 2
            assert {t["direction"] for t in runs if t["analysed"]} == {
                first,
                other,
            }  # both directions reach the metrics
    assert {t["controller"] for t in trials} == {"nnpc", "evic"}


def test_counterbalancing_is_deterministic_and_balanced_after_every_complete_block():
    study = hri_study()
    assert hri_schedule(study, 5) == hri_schedule(study, 5)
    n_combos = len(hri_combinations(study))
    for blocks in (1, 2, 5):
        schedules = [hri_schedule(study, i) for i in range(blocks * n_combos)]
        controller_orders = Counter(tuple(s["controller_order"]) for s in schedules)
        task_orders = Counter(tuple(s["task_order"]) for s in schedules)
        assert set(controller_orders.values()) == {2 * blocks}
        assert set(task_orders.values()) == {2 * blocks}


def test_hhi_schedule_splits_blind_and_sighted_evenly_and_randomises_per_dyad():
    study = hhi_study()
    a, b = hhi_schedule(study, 0), hhi_schedule(study, 1)
    assert len(a["trials"]) == 36
    for task in range(1, 7):
        runs = [t for t in a["trials"] if t["task_number"] == task]
        assert sum(t["blind"] for t in runs) == 3
    assert [t["task_number"] for t in a["trials"]] != [t["task_number"] for t in b["trials"]]
    leaders = Counter(hhi_schedule(study, i)["leader"] for i in range(40))
    assert min(leaders.values()) > 10
    assert all(t["direction"] in ("left", "right", "cw", "ccw") for t in a["trials"] if t["simulated_as"])


def test_session_states_follow_the_protocol_and_every_illegal_transition_says_what_is_allowed():
    for i, state in enumerate(SESSION_STATES[:-1]):
        check_session_transition(state, SESSION_STATES[i + 1])
        for other in SESSION_STATES:
            if other != SESSION_STATES[i + 1]:
                with pytest.raises(IllegalTransition, match=f"allowed next: {SESSION_STATES[i + 1]}"):
                    check_session_transition(state, other)
    with pytest.raises(IllegalTransition, match="allowed next: none"):
        check_session_transition("complete", "consent")
    with pytest.raises(IllegalTransition, match="block_1 still has trials"):
        check_session_transition("block_1", "survey_1", block_done=False)


def test_trial_states():
    check_trial_transition("pending", "running")
    check_trial_transition("running", "aborted")
    check_trial_transition("completed", "invalid")
    with pytest.raises(IllegalTransition, match="allowed next: running"):
        check_trial_transition("pending", "completed")
    with pytest.raises(IllegalTransition, match="allowed next: none"):
        check_trial_transition("aborted", "running")


def test_bundled_instruments_hold_the_papers_statements():
    from server.protocol.instruments import bundled_instrument

    partner = bundled_instrument("comanip-partner-12")
    leader = bundled_instrument("comanip-leader-11")
    assert len(partner.items) == 12
    assert partner.points == 5
    assert [i.id for i in leader.items] == [i.id for i in partner.items if i.id != "correct_direction"]
    assert {i.id for i in partner.items if i.reverse} == {"too_slow", "confusing"}


def test_a_semantic_differential_instrument_scores_subscales_from_config_alone():
    from server.protocol.instruments import bundled_instrument, parse_instrument

    godspeed = bundled_instrument("godspeed-likeability")
    answers = {"like": 5, "friendly": 4, "kind": 3, "pleasant": 4, "nice": 4}
    assert godspeed.score(godspeed.validate_answers(answers))["subscales"] == {"likeability": 4.0}
    with pytest.raises(ConfigError, match="semantic-differential item needs left and right"):
        parse_instrument(
            {
                "key": "x",
                "title": "x",
                "kind": "semantic_differential",
                "points": 7,
                "items": [{"id": "a", "text": "no anchors"}],
            }
        )
    with pytest.raises(ConfigError, match="anchors: 2 anchors for a 5-point scale"):
        parse_instrument(
            {
                "key": "x",
                "title": "x",
                "kind": "likert",
                "points": 5,
                "anchors": ["a", "b"],
                "items": [{"id": "a", "text": "t"}],
            }
        )


def test_a_study_naming_an_unknown_instrument_is_refused_with_the_field():
    with pytest.raises(ConfigError, match=r"survey\.instrument: .*unknown survey instrument 'mystery-survey'"):
        parse_study(hri_dict(survey={"instrument": "mystery-survey"}), "hri")


def test_the_dyad_session_runs_its_own_sequence():
    from server.protocol.session import HHI_SESSION_STATES

    for i, state in enumerate(HHI_SESSION_STATES[:-1]):
        check_session_transition(state, HHI_SESSION_STATES[i + 1], states=HHI_SESSION_STATES)
    with pytest.raises(IllegalTransition, match="allowed next: block_1"):
        check_session_transition("demographics", "competency_1", states=HHI_SESSION_STATES)


def test_blocked_direction_order_runs_three_one_way_then_three_the_other():
    raw = hri_dict()
    for t in raw["task_types"]:
        t["direction_order"] = "blocked"
    study = parse_study(raw, "t")
    assert isinstance(study, HRIStudy)
    schedule = hri_schedule(study, 0)
    runs = [t for t in schedule["trials"] if t["label"] == "A" and t["task"] == "translation"]
    assert [t["direction"] for t in runs][:3] == [runs[0]["direction"]] * 3
    assert len({t["direction"] for t in runs if t["analysed"]}) == 1


def test_a_study_sets_its_controllers_parameters_by_blinded_label_over_the_papers():
    """A lab's own object may need its own thresholds (the paper: "different torque thresholds
    may need to be set"): the study file sets them per label, checked against the controller."""
    from control.controllers import make_controller

    study = parse_study(hri_dict(parameters={"B": {"tau_z_threshold_nm": 2, "tau_x_threshold_nm": 1.2}}), "t")
    assert isinstance(study, HRIStudy)
    assert study.parameters == {"B": {"tau_z_threshold_nm": 2, "tau_x_threshold_nm": 1.2}}
    evic = make_controller("evic", params=study.parameters["B"])
    assert (evic.config.tau_z_threshold_nm, evic.config.tau_x_threshold_nm) == (2.0, 1.2)  # type: ignore[attr-defined]
    assert make_controller("evic").config.tau_z_threshold_nm == 3.0  # type: ignore[attr-defined]
    assert parse_study(hri_dict(), "t").parameters == {}  # type: ignore[union-attr]
