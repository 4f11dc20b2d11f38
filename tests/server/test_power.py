"""``comanip power``: the share of simulated studies in which the study's test finds a difference."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from control.errors import ComanipError
from experiments.power import apply_test, parse_comparison, power, wilson


def _pool(root: Path, people: int, evic: float, nnpc: float, *, seed: int = 0) -> Path:
    """A virtual study's directory whose participants each have 4 analysed translations per
    controller with MTM ~ N(mean, 1) (and rotations, which the comparison must ignore)."""
    rng = np.random.default_rng(seed)
    folder = root / "participants"
    folder.mkdir(parents=True)
    for i in range(people):
        rows = [
            {"condition": c, "task": "translation", "mtm": float(rng.normal(mean, 1.0))}
            for c, mean in (("evic", evic), ("nnpc", nnpc))
            for _ in range(4)
        ]
        rows += [{"condition": "evic", "task": "rotation", "mtm": 100.0}] * 4
        (folder / f"{i:05d}.json").write_text(json.dumps({"index": i, "rows": rows}))
    return root


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("evic:mtm:translation", "expected A-vs-B:METRIC:TASK"),
        ("evic-vs-nnpc:jerk:translation", "unknown metric 'jerk'"),
        ("evic-vs-nnpc:mtm:sideways", "unknown task 'sideways'"),
        ("evic-vs-evic:mtm:translation", "two different conditions"),
        ("hhi_blind-vs-evic:mtm:translation", "only be the second side"),
    ],
)
def test_a_bad_comparison_is_refused_naming_the_part(text: str, fragment: str) -> None:
    with pytest.raises(ComanipError, match=fragment):
        parse_comparison(text)


def test_power_grows_with_participants_for_a_real_difference_and_stays_at_alpha_without_one(tmp_path: Path) -> None:
    real = power(
        "evic-vs-nnpc:mtm:translation",
        (2, 4, 16),
        200,
        pool=_pool(tmp_path / "a", 60, 5.0, 4.4),
        out=tmp_path / "out-a",
        test="paper",
    )
    by = {r["participants"]: r for r in real["by_participants"]}
    assert by[2]["power"] < by[4]["power"] < by[16]["power"]
    assert by[16]["power"] > 0.9  # d ~ 0.6 with 64 trials a side
    assert by[2]["power"] < 0.5
    assert 0.3 < by[16]["effect_size_d"]["median"] < 0.9  # A minus B: EVIC's MTM is higher
    assert by[16]["trials_per_side_median"] == [64.0, 64.0]  # the rotations are not in it
    lo, hi = by[16]["power_ci95"]
    assert lo <= by[16]["power"] <= hi
    assert real["source"] == {
        "kind": "pool",
        "pool": str(tmp_path / "a"),
        "pool_participants": 60,
        "drawn": "with replacement",
    }
    assert real["test"].startswith("the paper's unpaired")
    null = power(
        "evic-vs-nnpc:mtm:translation",
        (8,),
        300,
        pool=_pool(tmp_path / "b", 60, 5.0, 5.0, seed=1),
        out=tmp_path / "out-b",
        test="paper",
    )
    assert null["by_participants"][0]["power"] < 0.12  # alpha 0.05, give or take the pool's own difference
    for name in ("power.png", "power.html", "power.json"):
        assert (tmp_path / "out-a" / name).stat().st_size > 500
    # The default, the within-subject test: one pair of means a participant.
    paired = power("evic-vs-nnpc:mtm:translation", (16,), 200, pool=tmp_path / "a", out=tmp_path / "out-c")
    assert paired["test"] == "the within-subject paired two-sided t-test on participants' means"
    row = paired["by_participants"][0]
    assert row["trials_per_side_median"] == [16.0, 16.0]
    assert row["power"] > 0.9
    assert 0.5 < row["effect_size_d"]["median"] < 1.3  # d_z: 0.6 over the sd of a participant's difference, 0.71


def _study(rng: np.random.Generator, participants: int) -> list[dict[str, object]]:
    """One synthetic within-subject study with no true difference: each participant has its own
    level (sd 0.5) and its own response to the controllers (sd 2: EVIC above NNPC by as much for
    one as NNPC above EVIC for another), two analysed trials a side with noise sd 1."""
    rows: list[dict[str, object]] = []
    for i in range(participants):
        level, response = rng.normal(0.0, 0.5), rng.normal(0.0, 2.0)
        for condition, sign in (("evic", 0.5), ("nnpc", -0.5)):
            rows += [
                {
                    "participant": f"p{i}",
                    "condition": condition,
                    "task": "translation",
                    "mtm": 5 + level + sign * response + rng.normal(),
                }
                for _ in range(2)
            ]
    return rows


def test_the_within_subject_test_holds_its_alpha_where_the_papers_does_not() -> None:
    """The known answer: no difference between the controllers, participants who differ in how
    they respond to one. 2,000 synthetic studies of 16 participants (seeded: 100 and 378 of them found one)."""
    rng = np.random.default_rng(8)
    comparison = parse_comparison("evic-vs-nnpc:mtm:translation")
    found = {"paired": 0, "paper": 0}
    studies = 2000
    for _ in range(studies):
        rows = _study(rng, 16)
        for test in found:
            found[test] += apply_test(comparison, rows, {}, test)["p"] < 0.05
    lo, hi = wilson(found["paired"], studies)
    assert lo is not None
    assert hi is not None
    assert lo <= 0.05 <= hi, found  # within its Monte-Carlo interval
    low, _ = wilson(found["paper"], studies)
    assert low is not None
    assert low > 0.1, found  # a participant's trials taken as independent: "differences" 3-4x as often


def test_null_gives_the_false_positive_rate_and_a_small_pool_is_warned_of(tmp_path: Path) -> None:
    pool = _pool(tmp_path / "p", 60, 5.0, 4.4)  # a real difference, which --null takes away
    null = power("evic-vs-nnpc:mtm:translation", (8, 16), 400, pool=pool, out=tmp_path / "o", null=True)
    assert null["null"] is True
    assert null["warnings"] == []
    for row in null["by_participants"]:
        assert row["power"] < 0.1, row  # near alpha (0.05), not the power to find 0.6
    small = power(
        "evic-vs-nnpc:mtm:translation", (16,), 20, pool=_pool(tmp_path / "s", 12, 5.0, 4.4), out=tmp_path / "o2"
    )
    assert any("drawn from a pool of 12" in w for w in small["warnings"])
    with pytest.raises(ComanipError, match="needs two conditions"):
        power("evic-vs-hhi_blind:mtm:translation", (4,), 5, pool=pool, null=True)


def test_a_comparison_with_the_human_reference_uses_its_summary(tmp_path: Path) -> None:
    # the bundled reference: the paper's blind dyads, translation MTM 387 937 +- 281 393
    result = power(
        "evic-vs-hhi_blind:mtm:translation", (4,), 20, pool=_pool(tmp_path / "p", 10, 387937.0, 0.0), out=tmp_path / "o"
    )
    row = result["by_participants"][0]
    assert row["computable"] == 20
    assert row["power"] < 0.3  # the same mean: rarely "found"
    assert abs(row["effect_size_d"]["median"]) < 0.1


def test_power_refuses_what_it_cannot_do(tmp_path: Path) -> None:
    with pytest.raises(ComanipError, match="at least 2"):
        power("evic-vs-nnpc:mtm:translation", (1, 8), 5, pool=tmp_path)
    with pytest.raises(ComanipError, match="not both"):
        power("evic-vs-nnpc:mtm:translation", (8,), 5, pool=tmp_path, fresh=True)
    with pytest.raises(ComanipError, match="no participants"):
        power("evic-vs-nnpc:mtm:translation", (8,), 5, pool=tmp_path, out=tmp_path / "o")
    assert wilson(0, 0) == (None, None)
    assert wilson(10, 10)[1] == pytest.approx(1.0)


def test_the_power_command_prints_json(tmp_path: Path) -> None:
    pool = _pool(tmp_path / "pool", 12, 5.0, 3.0)
    args = [
        "power",
        "--comparison",
        "evic-vs-nnpc:mtm:translation",
        "--participants",
        "3,6",
        "--replicates",
        "10",
        "--pool",
        str(pool),
        "--out",
        str(tmp_path / "o"),
        "--json",
    ]
    proc = subprocess.run(
        [sys.executable, "-m", "server.cli", *args], capture_output=True, text=True, timeout=120, check=False
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert [r["participants"] for r in data["by_participants"]] == [3, 6]
    assert data["by_participants"][1]["power"] == 1.0  # d ~ 2
    bad = subprocess.run(
        [sys.executable, "-m", "server.cli", *args[:2], "nnpc:mtm", *args[3:]],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert bad.returncode != 0
    assert "A-vs-B:METRIC:TASK" in bad.stderr


@pytest.mark.slow
def test_power_from_a_real_virtual_study_pool(tmp_path: Path) -> None:
    """The whole path: a pilot virtual study of two participants as the pool."""
    result = power(
        "evic-vs-nnpc:completion_time_s:translation",
        (2,),
        5,
        pool_participants=2,
        trials=1,
        max_attempts=1,
        out=tmp_path,
    )
    assert result["source"]["pool_participants"] == 2
    assert result["by_participants"][0]["replicates"] == 5
    assert (tmp_path / "pool" / "manifest.json").exists()


def _person(rng: np.random.Generator, i: int, effect: float, response_sd: float) -> list[dict[str, object]]:
    """A synthetic participant: its own level (sd 0.5) and response to the controllers (sd
    ``response_sd``) around a true difference ``effect``, two trials a side with noise sd 1: its
    difference of means is normal with sd sqrt(response_sd^2 + 1)."""
    level, response = rng.normal(0.0, 0.5), rng.normal(0.0, response_sd)
    return [
        {
            "participant": f"p{i}",
            "condition": condition,
            "task": "translation",
            "mtm": 5 + level + sign * (effect + response) + rng.normal(),
        }
        for condition, sign in (("evic", 0.5), ("nnpc", -0.5))
        for _ in range(2)
    ]


@pytest.mark.parametrize(("effect", "response_sd"), [(0.0, 2.0), (1.2, 1.0)])
def test_the_pool_model_carries_the_pools_uncertainty_and_covers_the_true_power(
    effect: float, response_sd: float
) -> None:
    """The known answer: the paired test's true power at N = 16 for these participants (noncentral
    t). Over 300 synthetic pools of 16 the pool model's 95 % interval holds it about 95 % of the
    time (seeded: 287 and 285 of 300); the bootstrap's interval, which only counts its replicates,
    holds it far less often (seeded: 14 and 7 of 30 pools)."""
    from experiments.power import _drawn, paired_power, pool_model

    comparison = parse_comparison("evic-vs-nnpc:mtm:translation")
    truth = paired_power(16, effect / np.sqrt(response_sd**2 + 1.0), 0.05)
    rng = np.random.default_rng(3)
    pools = [[_person(rng, i, effect, response_sd) for i in range(16)] for _ in range(300)]
    covered = 0
    for people in pools:
        lo, hi = pool_model(comparison, people, (16,), 0.05)["by_participants"][0]["power_ci95"]
        covered += lo <= truth <= hi
    low, high = wilson(covered, len(pools))
    assert low is not None
    assert high is not None
    assert low <= 0.95 <= high, covered
    by_bootstrap = 0
    for people in pools[:30]:
        found = sum(
            apply_test(comparison, _drawn(people, rng.integers(0, 16, 16)), {}, "paired")["p"] < 0.05 for _ in range(50)
        )
        b_lo, b_hi = wilson(found, 50)
        assert b_lo is not None
        assert b_hi is not None
        by_bootstrap += b_lo <= truth <= b_hi
    assert by_bootstrap / 30 < 0.6, by_bootstrap


def test_power_reports_the_pool_model_and_warns_when_the_pool_cannot_tell(tmp_path: Path) -> None:
    small = power("evic-vs-nnpc:mtm:translation", (8,), 50, pool=_pool(tmp_path / "s", 3, 5.0, 4.4), out=tmp_path / "o")
    model = small["pool_model"]
    assert model["pairs"] == 3
    lo, hi = model["by_participants"][0]["power_ci95"]
    assert lo == pytest.approx(0.05, abs=1e-6)  # three participants cannot exclude no difference
    assert hi > 0.9
    assert any("a pool of 3 cannot tell the power at N = 8" in w for w in small["warnings"])
    page = (tmp_path / "o" / "power.html").read_text()
    assert "pool model: power (95 % interval)" in page
    assert "cannot tell the power at N = 8" in page
    big = power(
        "evic-vs-nnpc:mtm:translation", (16,), 50, pool=_pool(tmp_path / "b", 200, 5.0, 4.4), out=tmp_path / "o2"
    )
    row = big["pool_model"]["by_participants"][0]
    assert row["power_ci95"][1] - row["power_ci95"][0] < 0.3
    assert row["power_ci95"][0] <= row["power"] <= row["power_ci95"][1]
    assert not any("cannot tell" in w for w in big["warnings"])
    paper = power("evic-vs-nnpc:mtm:translation", (8,), 5, pool=tmp_path / "b", out=tmp_path / "o3", test="paper")
    assert "paired test only" in paper["pool_model"]["not_computable"]
