"""`comanip calibrate`: the simulated people against the paper's blind human-human data."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from control.errors import ConfigError
from experiments.analysis import calibrate_hhi as cal
from server.cli import main


def test_the_targets_are_every_cell_of_table_avg_std_and_the_papers_behaviours():
    t = cal.load_targets()
    assert t["table_avg_std"]["translation"]["mtm"] == [387937.6, 281393.2]  # the table's Delta tau_z'
    assert t["table_avg_std"]["rotation"]["completion_time_s"] == [7.08, 2.9]
    assert t["behaviour"]["steady_lateral_speed_mps"] == 0.35


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("source = 'x'\n", "missing table_avg_std.translation"),
        (
            "[table_avg_std.translation]\nmje=[1,1]\ncompletion_time_s=[1,1]\navg_lateral_velocity=[1,1]\navg_angular_velocity=[1,1]\n"
            "[table_avg_std.rotation]\nmje=[1,1]\ncompletion_time_s=[1,1]\navg_lateral_velocity=[1,1]\navg_angular_velocity=[1,1]\nmtm=[1,1]\n",
            "table_avg_std.translation.mtm",
        ),
        ("[table_avg_std.translation]\nmje = [1]\n", "table_avg_std.translation.mje must be"),
        ("[x", "not valid TOML"),
    ],
)
def test_calibration_targets_with_a_missing_or_bad_cell_name_it(tmp_path: Path, text: str, fragment: str):
    path = tmp_path / "t.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=fragment):
        cal.load_targets(path)


def _result(task: str, status: str, **metrics: float) -> dict:
    return {"task": task, "direction": "left" if task == "translation" else "cw", "status": status, "metrics": metrics}


def test_every_cell_is_compared_with_its_ratio_and_failures_are_counted_not_averaged():
    targets = cal.load_targets()
    base = {
        "mje": 150.0,
        "completion_time_s": 7.0,
        "avg_lateral_velocity": 0.18,
        "avg_angular_velocity": 0.004,
        "mtm": 4e5,
        "interaction_ratio": 20.0,
    }
    results = [_result("translation", "completed", **{k: v * f for k, v in base.items()}) for f in (0.9, 1.1)]
    results += [_result("translation", "timeout", **{k: 1e9 for k in base})]  # never enters a mean
    results += [_result("rotation", "completed", **{k: v * f for k, v in base.items()}) for f in (0.5, 1.5)]
    out = cal.compare(results, targets)
    cells = {c["cell"]: c for c in out["table_avg_std"]}
    assert len(cells) == 10
    mje = cells["translation.mje"]
    assert mje["sim_mean"] == pytest.approx(150.0)
    assert mje["ratio_mean"] == pytest.approx(150.0 / 149.91)
    assert mje["sim_std"] == pytest.approx(float(np.std([135.0, 165.0], ddof=1)))
    assert mje["ratio_mean_se"] == pytest.approx(mje["sim_std"] / np.sqrt(2) / 149.91)
    assert mje["mean_within"] is True
    assert cells["rotation.mje"]["mean_within"] is False  # 150 against the paper's 392.71
    assert out["failures"]["translation"] == {"trials": 3, "completed": 2, "timeout": 1, "aborted": 0}
    assert out["all_means_within"] is False
    assert out["objective"] > 0


@pytest.mark.slow
def test_comanip_calibrate_prints_every_cell_the_paper_the_simulation_and_the_ratio(capsys: pytest.CaptureFixture[str]):
    """The cheap twin of `comanip calibrate` (32 dyads per direction; here 2)."""
    assert main(["calibrate", "--dyads", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {c["cell"] for c in out["table_avg_std"]} == {
        f"{t}.{m}" for t in ("translation", "rotation") for m in cal.TABLE_CELLS
    }
    for c in out["table_avg_std"]:
        assert {"paper_mean", "sim_mean", "ratio_mean", "ratio_mean_se", "paper_std", "sim_std", "ratio_std"} <= set(c)
    assert {b["cell"] for b in out["behaviour"]} == set(cal.BEHAVIOUR)
    assert out["failures"]["translation"]["trials"] == 4


def test_calibrate_refuses_a_single_dyad(capsys: pytest.CaptureFixture[str]):
    assert main(["calibrate", "--dyads", "1"]) == 2
    assert "--dyads must be at least 2" in capsys.readouterr().err
