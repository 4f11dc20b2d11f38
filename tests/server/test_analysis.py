"""The paper's metrics on trajectories with closed-form answers, the statistics against scipy,
the torque-trigger analysis, and a report for a small study."""

from __future__ import annotations

import csv
import json
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy import stats as sps

from control.config import BoardConfig
from control.controllers.evic import EVICConfig
from server.analysis import stats, triggers
from server.analysis.metrics import S05, S90, S95, mj_inverse, mj_shape, trial_metrics
from server.analysis.series import CSV_COLUMNS, AnalysisError, TrialSeries, from_csv, from_trial_file
from server.analysis.synthetic import mj_trial, write_trial_file
from server.cli import main
from tests.server.conftest import Lab
from tests.server.test_api import ANSWERS, enrolled_in_block_1

MASS = BoardConfig().mass_kg


def test_mj_inverse_recovers_the_fractions_of_eq_calc_min_jerk() -> None:
    for fraction, s in ((0.05, S05), (0.90, S90), (0.95, S95)):
        assert mj_shape(s) == pytest.approx(fraction, abs=1e-12)
    assert mj_inverse(0.5) == pytest.approx(0.5, abs=1e-12)  # the MJ profile is symmetric


@pytest.mark.parametrize("task", ["translation", "rotation"])
def test_an_exact_minimum_jerk_movement_has_the_mj_error_of_the_window_and_its_completion_time_in_closed_form(
    task: str,
) -> None:
    duration, distance = 6.0, 1.5
    m = trial_metrics(mj_trial(task, distance=distance, t0=1.0, duration=duration))
    # a turn about the centre does not accelerate the board: no F_e to compare F_i with
    assert m["not_computable"] == (
        {} if task == "translation" else {"interaction_ratio": "no external force (the board did not accelerate)"}
    )
    # t_c = (s95 - s05) T + 0.5 s, and the window starts at t0 + s05 T
    assert m["completion_time_s"] == pytest.approx((S95 - S05) * duration + 0.5, abs=1e-4)
    assert m["t_start_s"] == pytest.approx(1.0 + S05 * duration, abs=1e-4)
    # The reference runs from 0 % to 100 % over the window in which the movement goes from 5 % to
    # 95 % (Eq. calc_min_jerk with t0, tf the task's start and end): its mean residual is a fixed
    # share of the distance for every MJ movement, here integrated independently of the module.
    u = np.linspace(0.0, 1.0, 200_001)
    share = float(np.mean(np.abs(mj_shape(u) - mj_shape(S05 + u * (S95 - S05)))))
    assert share == pytest.approx(0.0870, abs=5e-4)
    assert m["mje_mean"] == pytest.approx(share * distance, rel=2e-3)
    samples = (S95 - S05) * duration * 200.0  # the trial's 200 Hz motion capture
    assert m["mje"] == pytest.approx(share * distance * samples, rel=5e-3)
    assert m["t90_mj_s"] == pytest.approx(S90 * (S95 - S05) * duration, abs=1e-4)
    assert m["t90_s"] == pytest.approx((S90 - S05) * duration, abs=1e-4)
    # the mean speed over the window is the distance covered over the window's length
    expected = distance * (0.95 - 0.05) / ((S95 - S05) * duration)
    speed = m["avg_lateral_velocity"] if task == "translation" else m["avg_angular_velocity"]
    assert speed == pytest.approx(expected, rel=0.01)


def test_a_late_movement_is_penalised_by_the_mj_error() -> None:
    """A trajectory that lags its MJ reference (a slow start, then a catch-up) has MJE > 0."""
    t = np.arange(0.0, 10.0, 0.005)
    s = np.clip((t - 1.0) / 6.0, 0.0, 1.0)
    y = 1.5 * s**3  # not minimum jerk
    pose = np.column_stack([np.zeros_like(t), y, np.zeros_like(t)])
    m = trial_metrics(TrialSeries("translation", t, pose, None))
    assert m["mje_mean"] > 0.02
    assert m["t90_s"] != pytest.approx(m["t90_mj_s"], abs=0.05)


def test_torque_metrics_of_a_linear_torque_ramp() -> None:
    slope = 0.8
    series = mj_trial("translation", t0=1.0, duration=6.0, tau_z=(2.0, slope))
    m = trial_metrics(series)
    window = (series.t >= m["t_start_s"]) & (series.t <= m["t_end_s"])
    n = int(np.count_nonzero(window))
    # tau' = slope: MTM = sum (tau'_k^2 + tau'_{k+1}^2) = 2 slope^2 (n - 1)
    assert m["mtm"] == pytest.approx(2 * slope**2 * (n - 1), rel=1e-3)
    assert "torque_change" not in m  # the table's torque change *is* the MTM (one quantity)
    tau = 2.0 + slope * series.t[window]
    assert m["avg_torque"] == pytest.approx(float(np.mean(np.abs(tau))), rel=1e-3)
    assert m["max_torque"] == pytest.approx(float(np.max(tau)), rel=1e-3)


def test_interaction_force_is_what_does_not_accelerate_the_board() -> None:
    series = mj_trial("translation", distance=1.5, t0=1.0, duration=6.0, interaction_x_n=5.0)
    m = trial_metrics(series)
    assert m["avg_interaction_force_x"] == pytest.approx(5.0, abs=0.02)
    window = (series.t >= m["t_start_s"]) & (series.t <= m["t_end_s"])
    s = (series.t[window] - 1.0) / 6.0
    accel = 1.5 * (60 * s - 180 * s**2 + 120 * s**3) / 36.0
    # F_t = (5, m a): F_e = (0, m a), F_i = (5, 0)
    assert m["interaction_ratio"] == pytest.approx(5.0 / (MASS * float(np.mean(np.abs(accel)))), rel=0.03)


def test_bad_trials_are_named_not_computable_never_zero() -> None:
    t = np.arange(0.0, 5.0, 0.005)
    still = TrialSeries("translation", t, np.zeros((t.size, 3)), np.zeros((t.size, 6)))
    m = trial_metrics(still)
    assert m["completion_time_s"] is None
    assert m["mje"] is None
    assert "ends where it starts" in m["not_computable"]["completion_time_s"]
    moving = mj_trial("translation", t0=1.0, duration=6.0, tail_s=0.0)
    cut = TrialSeries("translation", moving.t[moving.t < 6.0], moving.pose[moving.t < 6.0], None)
    m = trial_metrics(cut)
    assert m["completion_time_s"] is None
    assert "not settled" in m["not_computable"]["completion_time_s"]  # cut mid-movement
    no_force = trial_metrics(TrialSeries("rotation", moving.t, moving.pose[:, [0, 2, 1]], None))
    assert no_force["completion_time_s"] is not None
    assert no_force["mtm"] is None
    assert no_force["not_computable"]["mtm"] == "the trial has no force data"
    with pytest.raises(AnalysisError, match="too short"):
        TrialSeries("translation", t[:5], np.zeros((5, 3)), None)
    pose = np.zeros((t.size, 3))
    pose[10, 1] = math.nan
    with pytest.raises(AnalysisError, match="non-finite"):
        TrialSeries("translation", t, pose, None)


def _write_csv(path: Path, series: TrialSeries, columns: tuple[str, ...] = CSV_COLUMNS) -> None:
    assert series.wrench is not None
    data = np.column_stack([series.t, series.pose, series.wrench])
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        for row in data:
            writer.writerow([f"{v:.9g}" for v in row[: len(columns)]])


def test_metrics_cli_on_a_csv_and_on_a_trial_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    series = mj_trial("translation", t0=1.0, duration=6.0, interaction_x_n=2.0, tau_z=(0.0, 0.5))
    _write_csv(tmp_path / "trial.csv", series)
    assert main(["metrics", "--csv", str(tmp_path / "trial.csv"), "--task", "translation", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("completion_time_s", "mje", "mtm", "t90_s", "t90_mj_s", "avg_velocity", "avg_angular_velocity"):
        assert key in out
    assert out["completion_time_s"] == pytest.approx((S95 - S05) * 6.0 + 0.5, abs=1e-3)
    write_trial_file(tmp_path / "trial.arrows", series, {"trial_id": "t1", "direction": "left"})
    assert main(["metrics", str(tmp_path / "trial.arrows"), "--json"]) == 0
    from_file = json.loads(capsys.readouterr().out)
    assert from_file["completion_time_s"] == pytest.approx(out["completion_time_s"], abs=1e-6)
    assert from_file["avg_interaction_force_x"] == pytest.approx(2.0, abs=0.05)
    _write_csv(tmp_path / "short.csv", series, CSV_COLUMNS[:-2])
    assert main(["metrics", "--csv", str(tmp_path / "short.csv"), "--task", "translation"]) == 2
    assert "missing column(s) ty, tz" in capsys.readouterr().err
    assert main(["metrics", "--csv", str(tmp_path / "trial.csv")]) == 2
    with pytest.raises(AnalysisError, match="missing column"):
        from_csv(tmp_path / "short.csv", "translation")
    with pytest.raises(AnalysisError, match="no trial file"):
        from_trial_file(tmp_path / "absent.arrows")


# -- statistics --------------------------------------------------------------------------------
A = [7.1, 6.4, 8.2, 7.7, 6.9, 7.3, 8.8, 6.1]
B = [8.0, 9.1, 7.9, 9.6, 8.4, 10.2, 8.8]


def test_the_t_test_and_rank_sum_equal_scipy_and_d_is_the_pooled_cohens_d() -> None:
    got = stats.ttest(A, B)
    ref = sps.ttest_ind(A, B, equal_var=True, alternative="two-sided")
    assert got["t"] == pytest.approx(ref.statistic)
    assert got["p"] == pytest.approx(ref.pvalue)
    pooled = math.sqrt(((len(A) - 1) * np.var(A, ddof=1) + (len(B) - 1) * np.var(B, ddof=1)) / (len(A) + len(B) - 2))
    assert got["d"] == pytest.approx((np.mean(A) - np.mean(B)) / pooled)
    assert got["effect"] == stats.sawilowsky(got["d"])
    from_summary = stats.ttest_from_stats(stats.describe(A), stats.describe(B))
    assert from_summary["p"] == pytest.approx(ref.pvalue)
    assert from_summary["d"] == pytest.approx(got["d"])
    rank = stats.ranksum(A, B)
    assert rank["p"] == pytest.approx(sps.ranksums(A, B, alternative="two-sided").pvalue)
    assert stats.ttest([1.0], B)["p"] is None  # not computable, not zero


@pytest.mark.parametrize(
    ("d", "label"),
    [
        (0.0, "negligible"),
        (0.0099, "negligible"),
        (0.01, "very small"),
        (0.1999, "very small"),
        (0.2, "small"),
        (0.5, "medium"),
        (0.8, "large"),
        (1.2, "very large"),
        (1.9999, "very large"),
        (2.0, "huge"),
        (-0.85, "large"),
    ],
)
def test_sawilowsky_labels_at_their_boundaries(d: float, label: str) -> None:
    assert stats.sawilowsky(d) == label


def test_correlation_matrix_equals_pearson() -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(size=30)
    rows = [{"a": float(v), "b": float(2 * v + rng.normal(scale=0.5)), "c": float(rng.normal())} for v in x]
    found = stats.correlation_matrix(rows, ["a", "b", "c"])
    a, b = [r["a"] for r in rows], [r["b"] for r in rows]
    assert found["r"]["a|b"] == pytest.approx(np.corrcoef(a, b)[0, 1])
    assert found["p"]["a|b"] == pytest.approx(sps.pearsonr(a, b).pvalue)
    assert found["n"]["a|c"] == 30


def test_survey_statistics_per_statement() -> None:
    rows = [{"item": "helpful", "label": "A", "answer": v} for v in (4, 5, 4, 3)] + [
        {"item": "helpful", "label": "B", "answer": v} for v in (2, 3, 2, 3)
    ]
    (entry,) = stats.survey_statistics(rows, ["A", "B"])
    assert entry["A"]["mean"] == 4.0
    assert entry["B"]["mean"] == 2.5
    assert entry["ttest"]["p"] == pytest.approx(sps.ttest_ind([4, 5, 4, 3], [2, 3, 2, 3]).pvalue)


# -- torque triggers ---------------------------------------------------------------------------
def _traces(rng: np.random.Generator) -> list[triggers.TorqueTrace]:
    grid = np.arange(0.0, 4.0 + 1e-9, 0.01)
    cue = np.clip((grid - 0.5) / 0.3, 0.0, 1.0)
    levels = {
        "left_translation": (-4.0, 3.0),
        "right_translation": (4.0, -3.0),
        "left_rotation": (0.5, -2.0),
        "right_rotation": (-0.5, 2.0),
    }
    out = []
    for group, (z, x) in levels.items():
        for _ in range(6):
            out.append(
                triggers.TorqueTrace(
                    group, z * cue + rng.normal(0, 0.3, grid.size), x * cue + rng.normal(0, 0.3, grid.size)
                )
            )
    return out


def test_torque_triggers_give_group_means_window_tests_and_evic_thresholds(tmp_path: Path) -> None:
    traces = _traces(np.random.default_rng(1))
    found = triggers.analyse(traces)
    th = found["thresholds"]
    assert th["tau_z_threshold_nm"] == pytest.approx((0.5 + 4.0) / 2, abs=0.1)
    assert th["tau_z_separates"] is True
    assert th["tau_x_threshold_nm"] == pytest.approx(2.0 / 2, abs=0.05)
    late = [
        w for w in found["windows"] if w["a"] == "left_rotation" and w["b"] == "right_rotation" and w["t0_s"] >= 1.0
    ]
    early = [
        w for w in found["windows"] if w["a"] == "left_rotation" and w["b"] == "right_rotation" and w["t1_s"] <= 0.5
    ]
    assert all(w["p"] < 1e-6 for w in late)
    assert all(w["p"] > 1e-3 for w in early)  # before the cue the groups do not differ
    config = tomllib.loads(triggers.evic_config_toml(found, "synthetic"))
    evic = EVICConfig(**config["evic"])
    assert evic.tau_z_threshold_nm == pytest.approx(th["tau_z_threshold_nm"], abs=1e-4)
    triggers.plot(found, traces, tmp_path / "triggers.png")
    assert (tmp_path / "triggers.png").stat().st_size > 10_000


@pytest.mark.slow
def test_triggers_cli_on_simulated_blind_dyads(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["triggers", "--simulate", "2", "--json"]) == 0  # as the issue writes it: --out has a default
    out = json.loads(capsys.readouterr().out)
    assert set(out["groups"]) == set(triggers.GROUPS)
    assert all(g["n"] == 2 for g in out["groups"].values())
    written = tmp_path / "artifacts" / "triggers"
    EVICConfig(**tomllib.loads((written / "evic_thresholds.toml").read_text())["evic"])
    assert (written / "triggers.png").exists()
    assert main(["triggers", "--simulate", "1", "--out", str(tmp_path)]) == 2


def test_triggers_needs_no_out_directory(capsys: pytest.CaptureFixture[str]) -> None:
    # `comanip triggers --simulate N` runs as written (its files go to artifacts/triggers); what
    # is refused here is one dyad, not a missing --out.
    assert main(["triggers", "--simulate", "1"]) == 2
    err = capsys.readouterr().err
    assert "--simulate needs at least 2 dyads" in err
    assert "--out" not in err


def test_bench_analysis_reports_its_time(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "analysis", "--trials", "8", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["trials"] == 8
    assert out["analysis_s"] > 0
    assert out["significance_rows"] > 0


# -- a small study, end to end -----------------------------------------------------------------
def _run_block_with_files(lab: Lab, session_id: int, tmp_path: Path, rng: np.random.Generator) -> None:
    assert lab.control is not None
    while not lab.api.session(session_id)["can_advance"]:
        t = lab.api.start_trial(session_id)
        spec = t["spec"]
        distance = 1.5 if spec["task"] == "translation" else 1.9
        series = mj_trial(
            spec["task"],
            distance=distance,
            t0=rng.uniform(0.5, 1.5),
            duration=rng.uniform(5, 8),
            tau_z=(rng.normal(0, 2), rng.normal(0, 0.3)),
            noise=0.0005,
            rng=rng,
        )
        path = tmp_path / f"{t['trial_key']}.arrows"
        write_trial_file(path, series, {"trial_id": t["trial_key"], "direction": spec["direction"]})
        lab.control.finish(path=str(path))


def test_a_report_for_a_small_study_traces_every_number_to_its_trials(lab: Lab, tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    for _ in range(2):
        p = enrolled_in_block_1(lab)
        sid = p["session_id"]
        _run_block_with_files(lab, sid, tmp_path, rng)
        lab.api.advance(sid, "survey_1")
        lab.api.participant_submit(lab.api.link(p["id"]), 1, ANSWERS)
        _run_block_with_files(lab, sid, tmp_path, rng)
    analysis = lab.api.request("GET", "/api/studies/hri/statistics")
    rows: list[dict[str, Any]] = analysis["trials"]
    assert len(rows) == 16  # 2 participants x 2 controllers x 2 task types x the last 2 trials
    assert all(
        r["mje"] is not None and r["mtm"] is not None for r in rows
    )  # computed from the files at the trials' end
    assert set(analysis["conditions"]) == {"evic", "nnpc"}
    versus = {(r["task"], r["metric"]): r for r in analysis["versus_humans"]}
    assert versus[("translation", "completion_time_s")]["hhi_blind"] == {"n": 21, "mean": 7.18, "std": 1.62}
    sig = [
        s
        for s in analysis["significance"]
        if s["a"] == "evic" and s["b"] == "nnpc" and s["task"] == "rotation" and s["metric"] == "mje"
    ]
    (test,) = sig
    evic = [r["mje"] for r in rows if r["condition"] == "evic" and r["task"] == "rotation"]
    nnpc = [r["mje"] for r in rows if r["condition"] == "nnpc" and r["task"] == "rotation"]
    assert test["p"] == pytest.approx(sps.ttest_ind(evic, nnpc).pvalue)
    # Beside the paper's test, the within-subject one: a paired t-test on participants' means.
    means = {
        (who, c): np.mean(
            [r["mje"] for r in rows if r["participant"] == who and r["condition"] == c and r["task"] == "rotation"]
        )
        for who in {r["participant"] for r in rows}
        for c in ("evic", "nnpc")
    }
    people = sorted({who for who, _ in means})
    assert test["paired"]["n_pairs"] == 2
    assert test["paired"]["p"] == pytest.approx(
        sps.ttest_rel([means[(w, "evic")] for w in people], [means[(w, "nnpc")] for w in people]).pvalue
    )
    built = lab.api.request("POST", "/api/studies/hri/report")
    assert built["trials"] == 16
    assert built["trials_with_data"] == 16
    assert set(built["plots"]) == {"trajectories.png", "distributions.png", "torques.png", "survey.png"}
    auth = {"Authorization": f"Bearer {lab.api.token}"}
    page = lab.http.get("/api/studies/hri/report/index.html", headers=auth)
    assert page.status_code == 200
    assert "Table avg_std" in page.text
    assert "huge" in page.text or "large" in page.text or "medium" in page.text or "small" in page.text  # effect labels
    listed = list(csv.DictReader(lab.http.get("/api/studies/hri/report/trials.csv", headers=auth).text.splitlines()))
    assert sorted(r["trial_key"] for r in listed) == sorted(r["trial_key"] for r in rows)
    assert all(r["checksum"] for r in listed)
    for name in built["plots"]:
        assert lab.http.get(f"/api/studies/hri/report/{name}", headers=auth).headers["content-type"] == "image/png"
    assert TestClient(lab.app).get("/api/studies/hri/report/index.html").status_code == 401
    assert lab.http.get("/api/studies/hri/report/..%2Fsecret.html", headers=auth).status_code in (404, 422)
