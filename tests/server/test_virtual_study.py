"""The virtual study: simulated participants through the REST API, and their survey model."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

from server.analysis.study import references
from server.cli import main
from server.protocol.studies import HHIStudy, HRIStudy, parse_study
from server.virtual_study import SURVEY_WEIGHTS, VirtualParticipant, study_toml


def _attempts(tc: float, force: float, corrections: float, failed: int) -> list[dict]:
    done = [{"state": "completed", "metrics": {"completion_time_s": tc, "avg_force": force, "leader_corrections": corrections, "mje_mean": 0.05}} for _ in range(6)]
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


@pytest.mark.slow
def test_a_virtual_human_human_study_writes_its_reference_and_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["virtual-study", "--study", "hhi", "--participants", "2", "--workers", "2", "--seed", "3", "--out", str(tmp_path), "--json"]) == 0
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
def test_a_virtual_human_robot_study_runs_every_session_through_the_api(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["virtual-study", "--participants", "1", "--workers", "1", "--seed", "5", "--out", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["per_controller"]) == {"evic", "nnpc"}
    evic = out["per_controller"]["evic"]
    assert evic["translation"]["completed"] + evic["rotation"]["completed"] >= 10  # EVIC completes nearly every trial
    assert evic["translation"]["analysed_trials"] + evic["rotation"]["analysed_trials"] >= 3
    assert evic["translation"]["mje"] is not None
    assert evic["translation"]["mtm"] is not None
    assert set(out["survey_means"]) == {"evic", "nnpc"}
    page = Path(out["report"]).read_text()
    assert "Controllers and human-human dyads" in page
    assert out["trials_run"] >= 2 + 24
