"""Exports with explicit schemas: the same columns in CSV, Parquet and JSON whatever the
rows, units in the names, each metric once, times with their offset, trial files relative."""

from __future__ import annotations

import csv
import json
import re
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq

from server.crud.export import METRIC_COLUMNS, SCHEMAS, TABLES
from tests.server.conftest import Lab
from tests.server.test_api import enrolled_in_block_1

UNIT_SUFFIX = re.compile(r"_(s|m|rad|mps|radps|n|nm|m_samples|nm2_per_s2)$")


def test_every_metric_is_given_once_with_its_unit() -> None:
    names = [c.name for c, _ in METRIC_COLUMNS]
    keys = [k for _, k in METRIC_COLUMNS]
    assert len(set(names)) == len(names)
    assert len(set(keys)) == len(keys)
    for col, _ in METRIC_COLUMNS:
        if col.type == "float" and col.unit != "1":
            assert UNIT_SUFFIX.search(col.name), f"{col.name} has no unit in its name ({col.unit})"
            assert col.unit
    for name in TABLES:
        cols = [c.name for c in SCHEMAS[name]]
        assert len(set(cols)) == len(cols), name


def _export(url: str, data_dir: Path, out: Path, fmt: str) -> dict[str, object]:
    env = {"COMANIP_DATABASE_URL": url, "COMANIP_DATA_DIR": str(data_dir), "PATH": "/usr/bin:/bin"}
    done = subprocess.run(
        [sys.executable, "-m", "server.cli", "export", "hri", "--format", fmt, "--out", str(out), "--json"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return dict(json.loads(done.stdout))


def test_csv_and_parquet_have_the_schemas_columns_whatever_the_first_row(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'db.sqlite3'}"
    lab = Lab(tmp_path, url)
    assert lab.control is not None
    p = enrolled_in_block_1(lab)
    # The first trial crashed (a bare outcome: no metrics but its samples), the second has them,
    # reported twice by the control process and the file's analysis under two names.
    lab.api.start_trial(p["session_id"])
    lab.control.finish("aborted", "the control process crashed", result={"controller": "evic"})
    lab.api.start_trial(p["session_id"])
    trial_file = lab.settings.data_dir / "trials" / "T2.arrows"
    lab.control.finish(
        result={
            "completion_time_s": 6.25,
            "avg_lateral_velocity_mps": 0.2,
            "leader_corrections": 2,
            "follower_mode_changes": [{"t": 0.0, "mode": "idle"}],
        },
        path=str(trial_file),
    )
    lab.close()
    csv_report = _export(url, lab.settings.data_dir, tmp_path / "csv", "csv")
    _export(url, lab.settings.data_dir, tmp_path / "parquet", "parquet")
    schema = json.loads(Path(str(csv_report["schema"])).read_text())
    for name in TABLES:
        expected = [c.name for c in SCHEMAS[name]]
        assert [c["name"] for c in schema[name]] == expected
        with (tmp_path / "csv" / f"hri_{name}.csv").open() as f:
            header = next(csv.reader(f))  # an empty table (no surveys yet) still has its header
        assert header == expected, name
        assert pq.read_table(tmp_path / "parquet" / f"hri_{name}.parquet").column_names == expected, name
    metrics = pq.read_table(tmp_path / "parquet" / "hri_metrics.parquet").to_pylist()
    assert len(metrics) == 2
    crashed, done = metrics
    assert crashed["completion_time_s"] is None
    assert json.loads(crashed["samples"]) == {"ft_left": 100}
    assert done["completion_time_s"] == 6.25
    assert done["avg_lateral_velocity_mps"] == 0.2  # once, under its unit
    assert done["leader_corrections"] == 2
    assert "avg_lateral_velocity" not in done
    field = pq.read_schema(tmp_path / "parquet" / "hri_metrics.parquet").field("avg_lateral_velocity_mps")
    assert field.metadata[b"unit"] == b"m/s"
    with (tmp_path / "csv" / "hri_trials.csv").open() as f:
        trials = list(csv.DictReader(f))
    assert trials[1]["trial_file"] == "trials/T2.arrows"  # relative to the data directory
    for row in trials:
        assert row["started_at"].endswith("+00:00"), row["started_at"]  # SQLite keeps no zone: UTC said
    with (tmp_path / "csv" / "hri_audit.csv").open() as f:
        audit_rows = list(csv.DictReader(f))
    assert all(r["at"].endswith("+00:00") and len(r["hash"]) == 64 for r in audit_rows)


def test_the_api_export_answers_the_schema_too(lab: Lab) -> None:
    lab.api.enrol("hri")
    rows = lab.api.export("hri", "trials")
    assert rows == []
    text = lab.http.get(
        "/api/studies/hri/export/surveys",
        params={"format": "csv"},
        headers={"Authorization": f"Bearer {lab.api.token}"},
    ).text
    assert text.strip().split(",") == [c.name for c in SCHEMAS["surveys"]]
    (participant,) = lab.api.export("hri", "participants")
    assert list(participant) == [c.name for c in SCHEMAS["participants"]]
