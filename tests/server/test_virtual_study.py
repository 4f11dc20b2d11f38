"""The virtual study: simulated participants through the REST API, and their survey model."""

from __future__ import annotations

import json
import sys
import tempfile
import tomllib
from pathlib import Path
from typing import Any

import pytest

from control.errors import ComanipError
from control.humans.adaptation import BOUNDS
from experiments.virtual_study import (
    SURVEY_WEIGHTS,
    VirtualParticipant,
    dispatch,
    findings,
    outcome_summary,
    participant_code,
    partner_of,
    run_virtual_study,
    study_toml,
)
from server.analysis.study import reference_toml, references
from server.cli import main
from server.protocol.studies import HHIStudy, HRIStudy, bundled_study, parse_study


def _bundled_hri() -> HRIStudy:
    study = bundled_study("hri")
    assert isinstance(study, HRIStudy)
    return study


HRI = _bundled_hri()


def _attempts(tc: float, force: float, corrections: float, failed: int) -> list[dict]:
    done = [
        {
            "state": "completed",
            "metrics": {
                "completion_time_s": tc,
                "avg_force": force,
                "leader_corrections": corrections,
                "mje_mean": 0.05,
            },
        }
        for _ in range(6)
    ]
    return done + [{"state": "aborted", "metrics": None} for _ in range(failed)]


def test_the_survey_model_rates_a_worse_experience_lower() -> None:
    items = list(SURVEY_WEIGHTS)
    good, bad = [], []
    for seed in range(40):  # the same people (leniency, noise streams) under both experiences
        good.append(VirtualParticipant(seed, 0).answers(items, _attempts(7.0, 10.0, 0.5, 0)))
        bad.append(VirtualParticipant(seed, 0).answers(items, _attempts(14.0, 25.0, 3.0, 4)))

    def mean(rows: list[dict[str, int]], item: str) -> float:
        return sum(r[item] for r in rows) / len(rows)

    for item in ("helpful", "fast_enough", "correct_task", "good_force_amount", "predictable", "safe"):
        assert mean(bad, item) < mean(good, item), item
    for item in ("too_slow", "confusing"):
        assert mean(bad, item) > mean(good, item), item
    assert all(1 <= v <= 5 for r in good + bad for v in r.values())


def test_the_virtual_studies_are_the_papers_with_a_timeout_and_a_repeat_cap() -> None:
    hri = parse_study(tomllib.loads(study_toml("hri")), "virtual")
    assert isinstance(hri, HRIStudy)
    assert hri.max_attempts_per_trial == 2
    assert {t.timeout_s for t in hri.task_types} == {25.0}
    assert hri.controllers == {"A": "nnpc", "B": "evic"}
    hhi = parse_study(tomllib.loads(study_toml("hhi")), "virtual")
    assert isinstance(hhi, HHIStudy)
    assert [t.simulated_as for t in hhi.tasks] == ["translation", "rotation"]  # the planar tasks the lab simulates


def test_the_sensitivity_run_gives_the_participants_the_study_s_second_reading_of_the_instructions(
    tmp_path: Path,
) -> None:
    """--reading alternative: the same study and words, each controller's second plausible reading
    in place of the first (what the participants are told does not change); a run cannot be
    resumed under the other reading."""
    primary = parse_study(tomllib.loads(study_toml("hri")), "virtual")
    other = parse_study(tomllib.loads(study_toml("hri", reading="alternative")), "virtual")
    assert isinstance(primary, HRIStudy)
    assert isinstance(other, HRIStudy)
    for label in ("A", "B"):
        assert primary.instructions[label].simulated == HRI.instructions[label].simulated
        assert other.instructions[label].simulated == HRI.instructions[label].simulated_alternative
        assert other.instructions[label].translate == primary.instructions[label].translate
    with pytest.raises(ComanipError, match="unknown reading"):
        study_toml("hri", reading="literal")
    (tmp_path / "manifest.json").write_text(
        json.dumps({"study": "hri", "seed": 1, "trials": 1, "max_attempts": 1, "participants": 1, "version": 1})
    )
    with pytest.raises(ComanipError, match="that run's reading was 'primary'"):
        run_virtual_study(1, 1, 1, trials=1, max_attempts=1, resume=tmp_path, reading="alternative")


@pytest.mark.slow
def test_a_virtual_human_human_study_writes_its_reference_and_report(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert (
        main(
            [
                "virtual-study",
                "--study",
                "hhi",
                "--participants",
                "2",
                "--workers",
                "2",
                "--seed",
                "3",
                "--out",
                str(tmp_path),
                "--json",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert set(out["per_controller"]) == {"blind", "sighted"}
    for condition in ("blind", "sighted"):
        for task in ("translation", "rotation"):
            cell = out["per_controller"][condition][task]
            assert cell["completed"] == 6  # 2 dyads x 3 runs of each task in each condition
            assert cell["completion_time_s"] > 0
    assert out["survey_means"]["HHI"]["helpful"] >= 1
    refs = references(out["reference"])
    assert refs["blind"]["translation"]["completion_time_s"]["n"] == 6
    assert refs["sighted"]["rotation"]["mje"]["mean"] > 0
    assert Path(out["report"]).exists()


@pytest.mark.slow
def test_a_virtual_human_robot_study_runs_every_session_through_the_api(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert (
        main(
            ["virtual-study", "--participants", "1", "--workers", "1", "--seed", "5", "--out", str(tmp_path), "--json"]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert set(out["per_controller"]) == {"evic", "nnpc"}
    for controller in ("evic", "nnpc"):
        for task in ("translation", "rotation"):
            cell = out["per_controller"][controller][task]
            # Every attempt is counted, whatever became of it; the 6 scheduled trials are all there.
            assert cell["attempts"] == cell["completed"] + cell["timed_out"] + cell["aborted"] + cell["invalid"]
            assert cell["excluded"] == cell["never_completed"]  # the study's attempt limit left them out
            assert cell["scheduled_trials"] == 6
            assert cell["never_completed"] <= cell["scheduled_trials"]
            assert cell["practice_attempts"] == 0  # practice is the competency task (below)
    _competency_trained(out)
    # What the participant learned, per partner as it knows them (A and B), within the rule's bounds.
    learned = next(iter(out["learned"].values()))
    assert set(learned) == {"A", "B"}
    for habits in learned.values():
        for name, (lo, hi) in BOUNDS.items():
            assert lo <= habits[name] <= hi
    assert {f["finding"] for f in out["findings"]} >= {
        "NNPC outperformed EVIC in all metrics considered (lower completion time, MJE and MTM)"
    }
    assert all(f["reproduced"] in (True, False, None) for f in out["findings"])
    assert out["survey_model"]["what"].startswith("a model output")
    assert set(out["survey_means"]) == {"evic", "nnpc"}
    page = Path(out["report"]).read_text()
    assert "Controllers and human-human dyads" in page
    assert out["trials_run"] >= 2 + 24


def _competency_trained(out: dict) -> None:
    """Each participant practised the competency task with each controller until it was done, or
    up to the cap; the attempts show in the competency summary."""
    from experiments.virtual_study import COMPETENCY_ATTEMPTS

    assert set(out["competency"]) == {"evic", "nnpc"}
    for cell in out["competency"].values():
        assert cell["participants"] == out["participants"]
        assert 1 <= cell["attempts_mean"] <= COMPETENCY_ATTEMPTS
        assert 0 <= cell["competent"] <= cell["participants"]
        assert cell["competent"] == cell["participants"] or cell["attempts_mean"] > 1


def test_a_pilot_virtual_study_runs_every_session_through_the_api_is_benched_and_reports_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The cheaper twin of the two ``slow`` studies above: one participant, one trial of each
    task type each way (``--trials 1``), each attempted once (``--max-attempts 1``), through the
    same API, analysis and report; run once, timed by ``bench study`` (its CPU split and anchor),
    and read back through ``virtual-study --resume`` (nothing runs again)."""
    pilot = ["--participants", "1", "--workers", "1", "--seed", "5", "--trials", "1", "--max-attempts", "1"]
    assert main(["bench", "study", *pilot, "--anchor-seconds", "1", "--out", str(tmp_path), "--json"]) == 0
    bench = json.loads(capsys.readouterr().out)
    cells = [cell for per_task in bench["per_controller"].values() for cell in per_task.values()]
    assert bench["trials"] >= sum(cell["attempts"] for cell in cells) + 2  # every attempt, and the competency practice
    split = bench["cpu_split_s"]
    for part in (
        "physics",
        "people",
        "controllers",
        "recorder",
        "metrics",
        "http_and_server",
        "participants_and_report",
    ):
        assert split[part] > 0.0, part
    # The parts add up to the processes' CPU: nothing clipped, so the control processes' own
    # CPU is within their servers' (getrusage of the finished children reaches them).
    assert sum(split.values()) == pytest.approx(bench["cpu_s"], rel=0.01)
    assert bench["sim_seconds"] > 10.0
    assert bench["anchor"]["cpu_s"] > 0.0
    assert bench["cpu_vs_anchor"] > 1.0  # the study costs more than its bare physics

    # The same run through the study's own command: resumed, the finished participant is kept
    # (nothing runs again) and the results are the study's.
    assert main(["virtual-study", *pilot, "--resume", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["resumed"] == [0]
    assert out["per_controller"] == bench["per_controller"]
    assert sorted(p.name for p in tmp_path.glob("worker-*")) == ["worker-0"]  # no server was started
    assert out["trials"] == 1
    assert out["max_attempts"] == 1
    assert set(out["per_controller"]) == {"evic", "nnpc"}
    for controller in ("evic", "nnpc"):
        for task in ("translation", "rotation"):
            cell = out["per_controller"][controller][task]
            assert cell["scheduled_trials"] == 2
            assert cell["attempts"] == cell["completed"] + cell["timed_out"] + cell["aborted"] + cell["invalid"]
            assert cell["excluded"] == cell["never_completed"]
            assert cell["attempts"] == 2  # each scheduled trial once, whatever its outcome
            assert cell["never_completed"] == 2 - cell["completed"]
            reads = cell["follower_reads"]
            if controller == "nnpc":
                assert reads is None  # NNPC has no Algorithm 1 modes to read with
            else:  # EVIC's reading of both attempts, failed ones too
                assert reads["attempts"] == 2
                assert sum(reads["share_of_time"].values()) == pytest.approx(1.0)
    # The participant's code follows from the seed (so do its trial files' names).
    assert list(out["learned"]) == [participant_code(5, 0)]
    (learned,) = out["learned"].values()
    assert set(learned) == {"A", "B"}
    _competency_trained(out)
    assert out["reading"] == "primary"
    assert {label: given["reading"] for label, given in out["instructions"].items()} == {
        label: HRI.instructions[label].simulated for label in ("A", "B")
    }
    assert set(out["survey_means"]) == {"evic", "nnpc"}
    page = Path(out["report"]).read_text()
    assert "Controllers and human-human dyads" in page
    assert "How the follower read the leader" in page  # EVIC's reading, in the report too
    assert (tmp_path / "participants" / "00000.json").exists()
    again = run_virtual_study(1, 5, 1, trials=1, max_attempts=1, resume=tmp_path)
    assert again["trials_run"] == out["trials_run"]
    assert again["findings"] == out["findings"]
    with pytest.raises(ComanipError, match="that run's seed was 5"):
        run_virtual_study(1, 6, 1, trials=1, max_attempts=1, resume=tmp_path)
    with pytest.raises(ComanipError, match="holds a virtual study already"):
        run_virtual_study(1, 5, 1, trials=1, max_attempts=1, out=tmp_path)


def test_a_pilot_study_cannot_have_no_trials(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["virtual-study", "--participants", "1", "--trials", "0"]) == 2
    assert "--trials must be at least 1" in capsys.readouterr().err
    assert main(["virtual-study", "--participants", "1", "--max-attempts", "0"]) == 2
    assert "--max-attempts must be at least 1" in capsys.readouterr().err


def _attempt(condition: str, task: str, index: int, state: str, outcome: str, participant: str = "P1") -> dict:
    return {
        "condition": condition,
        "task": task,
        "simulated_as": None,
        "schedule_index": index,
        "practice": index < 0,
        "state": state,
        "outcome": outcome,
        "participant": participant,
    }


def test_failures_are_counted_beside_the_means_and_none_is_hidden() -> None:
    attempts = [
        _attempt("evic", "translation", 0, "completed", "completed"),
        _attempt("evic", "translation", 1, "aborted", "timeout"),
        _attempt("evic", "translation", 1, "aborted", "timeout"),  # the cap: trial 1 never completed
        _attempt("evic", "translation", 2, "aborted", "aborted"),
        _attempt("evic", "translation", 2, "completed", "completed"),
        _attempt("evic", "translation", 3, "invalid", "completed"),
        _attempt("evic", "translation", -1, "completed", "completed"),
    ]
    base = {
        "condition": "evic",
        "task": "translation",
        "mje": 1.0,
        "mtm": 2.0,
        "t_start_s": 1.0,
        "t_end_s": 7.0,
        "t90_s": 4.0,
    }
    rows = [{**base, "direction": d, "completion_time_s": tc} for d, tc in (("left", 6.0), ("right", 8.0))]
    excluded = [
        {"participant": "P1", "schedule_index": 1, "condition": "evic", "task": "translation"},
        {"participant": "P1", "schedule_index": 4, "condition": "evic", "task": "translation"},
    ]
    cell = outcome_summary(attempts, rows, excluded)["evic"]["translation"]
    assert (cell["attempts"], cell["completed"], cell["timed_out"], cell["aborted"], cell["invalid"]) == (6, 2, 2, 1, 1)
    assert cell["excluded"] == 2  # trial 1 after its attempts, trial 4 before any (an operator's)
    assert cell["failed_share"] == pytest.approx(4 / 6)
    assert (cell["scheduled_trials"], cell["never_completed"]) == (4, 2)
    assert (cell["practice_attempts"], cell["practice_completed"]) == (1, 1)
    assert cell["completion_time_s"] == 7.0
    assert cell["analysed_directions"] == ["left", "right"]
    assert cell["after_90_s"] == pytest.approx(2.0)  # 6 s from 5 % to 95 %, 4 s of it to 90 %


def _sig(task: str, metric: str, a: str, b: str, p: float) -> dict:
    return {"task": task, "metric": metric, "a": a, "b": b, "p": p}


def test_findings_say_reproduced_only_when_every_check_holds_and_refuted_by_any_that_fails() -> None:
    cell: dict[str, float | None] = {"completion_time_s": 7.0, "mje": 100.0, "mtm": 1e5, "after_90_s": 1.0}
    summary: dict[str, dict[str, dict[str, float | None]]] = {
        "evic": {t: dict(cell) for t in ("translation", "rotation")},
        "nnpc": {t: {**cell, "completion_time_s": 6.0, "mje": 90.0, "mtm": 5e4} for t in ("translation", "rotation")},
    }
    significance = [
        _sig(t, m, "evic", "nnpc", 0.01 if m == "mtm" else 0.4)
        for t in ("translation", "rotation")
        for m in ("completion_time_s", "mje", "mtm")
    ]
    significance += [
        _sig(t, m, c, "hhi_blind", 0.3 if m == "completion_time_s" else 0.001)
        for c in ("evic", "nnpc")
        for t in ("translation", "rotation")
        for m in ("completion_time_s", "mje", "mtm")
    ]
    found = {
        f["finding"]: f
        for f in findings({"significance": significance, "surveys": []}, summary, {"A": "nnpc", "B": "evic"})
    }
    assert (
        found["NNPC outperformed EVIC in all metrics considered (lower completion time, MJE and MTM)"]["reproduced"]
        is True
    )
    assert (
        found["EVIC and NNPC were statistically different only in MTM (not in MJE or completion time)"]["reproduced"]
        is True
    )
    assert (
        found[
            "Both controllers were not statistically distinguishable from blind human-human dyads in completion time"
        ]["reproduced"]
        is True
    )
    assert (
        found["Both controllers differed statistically from blind human-human dyads in MJE and MTM"]["reproduced"]
        is True
    )
    # No sighted reference and no human 90 % measure in this run: said, not guessed.
    sighted = found["Both controllers differed statistically from sighted human-human dyads in MJE and MTM"]
    fine = found["The controllers are not suited to fine adjustments: the last 10 % takes them longer than blind dyads"]
    assert sighted["reproduced"] is None
    assert "no sighted human-human reference" in sighted["why"]
    assert fine["reproduced"] is None
    assert "no blind human-human 90 % measure" in fine["why"]
    assert {c["after_90_s"] for c in fine["checks"]} == {1.0}  # the controllers' own measure, still reported
    # The 90 % measure of simulated blind dyads, from the reference a `--study hhi` run writes.
    dyad = {
        "condition": "blind",
        "mje": 1.0,
        "mtm": 2.0,
        "completion_time_s": 6.0,
        "avg_lateral_velocity": 0.1,
        "avg_angular_velocity": 0.1,
        "t_start_s": 1.0,
        "t_end_s": 7.0,
    }
    dyads = [{**dyad, "task": t, "t90_s": 5.0 + 0.2 * k} for t in ("translation", "rotation") for k in range(3)]
    with tempfile.TemporaryDirectory() as where:
        path = Path(where) / "reference.toml"
        path.write_text(reference_toml(dyads, "test dyads"))
        refs = references(path)
    assert refs["blind"]["rotation"]["after_90_s"]["mean"] == pytest.approx(0.8)  # 6 s in all, 5.0-5.4 s to 90 %
    fine = {
        f["finding"]: f
        for f in findings({"significance": significance, "surveys": []}, summary, {"A": "nnpc", "B": "evic"}, refs)
    }[fine["finding"]]
    assert fine["reproduced"] is True  # the controllers' 1.0 s against the dyads' 0.8 s
    assert [(c["hhi_blind_after_90_s"], c["hhi_blind_from"]) for c in fine["checks"]] == [
        (pytest.approx(0.8), "reference")
    ] * 4
    summary["evic"]["translation"]["after_90_s"] = 0.5  # one controller quicker in its last 10 %
    fine = {
        f["finding"]: f
        for f in findings({"significance": significance, "surveys": []}, summary, {"A": "nnpc", "B": "evic"}, refs)
    }[fine["finding"]]
    assert fine["reproduced"] is False
    summary["evic"]["translation"]["after_90_s"] = 1.0
    # Every finding says how many of its checks could be judged, and held.
    assert all({"checks_judged", "checks_held", "checks_total"} <= set(f) for f in found.values())
    summary["nnpc"]["rotation"]["mje"] = 200.0  # NNPC worse in one cell: not "all metrics"
    found = {
        f["finding"]: f
        for f in findings({"significance": significance, "surveys": []}, summary, {"A": "nnpc", "B": "evic"})
    }
    assert (
        found["NNPC outperformed EVIC in all metrics considered (lower completion time, MJE and MTM)"]["reproduced"]
        is False
    )
    # A group without completed rotations: its cells cannot be judged. What can be judged and
    # holds leaves the finding undecided (with its count); one that fails refutes it.
    for metric in ("completion_time_s", "mje", "mtm"):
        summary["evic"]["rotation"][metric] = None
    found = {
        f["finding"]: f
        for f in findings({"significance": significance, "surveys": []}, summary, {"A": "nnpc", "B": "evic"})
    }
    outperformed = found["NNPC outperformed EVIC in all metrics considered (lower completion time, MJE and MTM)"]
    assert outperformed["reproduced"] is None
    assert (outperformed["checks_judged"], outperformed["checks_held"], outperformed["checks_total"]) == (3, 3, 6)
    assert "3 of 6 checks cannot be judged" in outperformed["why"]
    summary["nnpc"]["translation"]["mje"] = 200.0
    found = {
        f["finding"]: f
        for f in findings({"significance": significance, "surveys": []}, summary, {"A": "nnpc", "B": "evic"})
    }
    outperformed = found["NNPC outperformed EVIC in all metrics considered (lower completion time, MJE and MTM)"]
    assert outperformed["reproduced"] is False
    assert (outperformed["checks_judged"], outperformed["checks_held"]) == (3, 2)


def test_the_participant_learns_per_partner_and_the_model_it_sends_carries_the_habits() -> None:
    vp = VirtualParticipant(1, 0)
    slow = {"response_latency_s": 3.0, "lag_time_s": 2.0, "ahead_time_s": 0.0, "corrections": 0}
    vp.learn({"spec": {"label": "A", "task": "translation"}, "metrics": {"leader_experience": slow}}, practice=True)
    assert float(vp.model("A")["cue_gain"]) > 1.0
    assert vp.model("B")["cue_gain"] == 1.0  # the other partner is learned separately
    assert partner_of({"blind": True}) == "human-blind"


class _FakeWorker:
    def __init__(self, name: str) -> None:
        self.name, self.servers, self.number = name, 1, ord(name[0])
        self.ran: list[int] = []

    def discard(self) -> None:
        self.servers += 1


def test_participants_go_to_whichever_worker_is_free_and_a_failed_one_is_run_again_on_a_fresh_server() -> None:
    import threading
    import time

    workers = [_FakeWorker("a"), _FakeWorker("b")]
    saved: list[dict] = []
    tried: dict[int, int] = {}
    lock = threading.Lock()

    def run(worker: _FakeWorker, index: int) -> dict:
        with lock:
            tried[index] = tried.get(index, 0) + 1
            first = tried[index] == 1
        worker.ran.append(index)
        time.sleep(0.05 if index == 0 else 0.005)  # participant 0 is slow: its worker takes no more for a while
        if index == 3 and first:
            raise RuntimeError("the server went away")
        return {"index": index, "server": (worker.name, worker.servers)}

    failed = dispatch(range(8), workers, run, saved.append)
    assert failed == {}
    assert sorted(r["index"] for r in saved) == list(range(8))
    assert tried[3] == 2
    assert sum(w.servers - 1 for w in workers) == 1  # the worker that failed got a fresh server
    retried = next(r for r in saved if r["index"] == 3)
    failed_on = next(w for w in workers if w.servers == 2)
    assert retried["server"] != (failed_on.name, 1)  # not the server it failed on
    slow = next(w for w in workers if 0 in w.ran)
    assert len(slow.ran) < len(next(w for w in workers if w is not slow).ran)  # not split up front


def test_a_participant_that_fails_every_try_is_reported_and_the_others_are_kept() -> None:
    saved: list[dict] = []

    def run(worker: _FakeWorker, index: int) -> dict:
        if index == 1:
            raise RuntimeError(f"session {index} is stuck")
        return {"index": index}

    failed = dispatch(range(3), [_FakeWorker("a")], run, saved.append, tries=2)
    assert failed == {1: "RuntimeError: session 1 is stuck"}
    assert sorted(r["index"] for r in saved) == [0, 2]


@pytest.mark.slow
def test_the_same_seed_gives_the_same_results_with_one_worker_or_two(tmp_path: Path) -> None:
    """Each participant is enrolled at its own index, so its schedule, trial seeds and person follow
    from (seed, index), not from which server ran it (round-robin shares gave each server its own
    indices 0, 1, ...: the results depended on --workers)."""
    one = run_virtual_study(2, 7, 1, trials=1, max_attempts=1, out=tmp_path / "one")
    two = run_virtual_study(2, 7, 2, trials=1, max_attempts=1, out=tmp_path / "two")
    assert one["per_controller"] == two["per_controller"]
    assert one["findings"] == two["findings"]
    assert one["survey_means"] == two["survey_means"]
    assert one["learned"] == two["learned"]  # the same participants' codes, and what they learned
    for index in (0, 1):  # participant 1 ran second on one server, first on the other: the same bytes
        files = [
            json.loads((tmp_path / r / "participants" / f"{index:05d}.json").read_text())["files"]
            for r in ("one", "two")
        ]
        assert sorted(files[0].values()) == sorted(files[1].values())


def test_ray_without_ray_installed_says_what_to_install(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    with pytest.raises(ComanipError, match=r"comanip\[ray\]"):
        run_virtual_study(1, 1, 1, trials=1, max_attempts=1, out=tmp_path / "x", ray="local")


@pytest.mark.slow
def test_a_local_ray_gives_the_same_results_as_the_one_machine_path(tmp_path: Path) -> None:
    """Two participants on a local Ray with 2 CPUs (each worker's server and lab in an actor)
    against the same seed without Ray."""
    plain = run_virtual_study(2, 7, 2, trials=1, max_attempts=1, out=tmp_path / "plain")
    on_ray = run_virtual_study(2, 7, 2, trials=1, max_attempts=1, out=tmp_path / "ray", ray="local")
    assert on_ray["ray"] == "local"
    assert on_ray["per_controller"] == plain["per_controller"]
    assert on_ray["findings"] == plain["findings"]
    assert on_ray["survey_means"] == plain["survey_means"]
    assert list(on_ray["learned"].values()) == list(plain["learned"].values())
    assert sorted(p.name for p in (tmp_path / "ray" / "participants").glob("*.json")) == ["00000.json", "00001.json"]


def test_follower_reads_say_how_long_evic_was_in_the_tasks_mode_in_every_attempt() -> None:
    from server.analysis.study import follower_reads

    rotation = {"task": "rotation", "direction": "ccw", "sim_time_s": "10.0"}  # as the export gives it
    attempts: list[dict[str, Any]] = [
        # Stopped 1 s, the right rotation 1 s, misread as a translation 6 s, the rotation again 2 s.
        {
            **rotation,
            "follower_mode_changes": json.dumps(
                [
                    {"t": 0.0, "mode": "waiting"},
                    {"t": 0.0, "mode": "stop"},
                    {"t": 1.0, "mode": "right_rotation"},
                    {"t": 2.0, "mode": "left_translation"},
                    {"t": 8.0, "mode": "right_rotation"},
                ]
            ),
        },
        # First moved the wrong way, then the safety layer stopped it.
        {
            **rotation,
            "follower_mode_changes": [
                {"t": 0.0, "mode": "left_rotation"},
                {"t": 5.0, "mode": "safety_stop:wrench_limit"},
            ],
        },
        {**rotation, "follower_mode_changes": [{"t": 0.0, "mode": "nnpc:lstm"}]},  # not Algorithm 1's: left out
        {**rotation, "follower_mode_changes": [{"t": 0.0, "mode": "hold"}]},  # a person's: left out
        {**rotation, "follower_mode_changes": None},
    ]
    reads = follower_reads(attempts)
    assert reads is not None
    assert reads["attempts"] == 2
    assert reads["share_of_time"] == pytest.approx(
        {"task_mode": 3.0 / 20.0, "other_motion": 11.0 / 20.0, "stopped": 6.0 / 20.0}
    )
    assert reads["switches_per_attempt"] == pytest.approx((3 + 1) / 2)
    assert reads["first_motion_right"] == 1
    assert follower_reads(attempts[2:]) is None


def test_a_relative_out_names_the_folder_where_the_run_was_started(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from experiments.localserver import LocalServer

    # The server runs with its working directory at the repository: the folders it is given must
    # not be relative to it.
    monkeypatch.chdir(tmp_path)
    server = LocalServer(Path("vs") / "server", password="relative-pw", realtime=False, viser=False)
    assert server.root == tmp_path / "vs" / "server"
    for name in ("COMANIP_DATA_DIR", "COMANIP_STUDIES_DIR"):
        assert Path(server.env[name]).is_absolute(), server.env[name]
        assert Path(server.env[name]).parent == tmp_path / "vs" / "server"
    assert (tmp_path / "vs" / "server" / "studies").is_dir()
