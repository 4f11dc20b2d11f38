"""Restart recovery, migrations from an empty database, the export command."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
from alembic import command
from alembic.script import ScriptDirectory
from sqlalchemy import inspect, text

from server.core.db import Database, alembic_config, make_engine, migrate
from server.models import Base
from tests.server.conftest import Lab
from tests.server.test_api import DEMOGRAPHICS, enrolled_in_block_1


def test_migrations_build_the_whole_schema_from_an_empty_database_and_back(db_url: str):
    migrate(db_url)
    engine = make_engine(db_url)
    tables = set(inspect(engine).get_table_names())
    assert set(Base.metadata.tables) <= tables
    head = ScriptDirectory.from_config(alembic_config(db_url)).get_current_head()
    with engine.connect() as conn:
        assert conn.execute(text("select version_num from alembic_version")).scalar() == head
    command.downgrade(alembic_config(db_url), "base")
    assert set(inspect(engine).get_table_names()) <= {"alembic_version"}
    migrate(db_url)
    assert set(Base.metadata.tables) <= set(inspect(engine).get_table_names())
    engine.dispose()


def test_the_migrations_describe_exactly_the_models(db_url: str):
    migrate(db_url)
    command.check(alembic_config(db_url))  # raises when autogenerate would find a difference


def test_after_a_restart_sessions_resume_and_a_running_trial_is_marked_aborted(tmp_path: Path, db_url: str):
    first = Lab(tmp_path, db_url)
    p = enrolled_in_block_1(first)
    sid = p["session_id"]
    running = first.api.start_trial(sid)
    assert running["state"] == "running"
    first.close()  # the server goes away with the trial running

    second = Lab(tmp_path, db_url)
    try:
        session = second.api.session(sid)
        assert session["state"] == "block_1"
        trial = second.api.trial(running["id"])
        assert trial["state"] == "aborted"
        assert "server stopped" in (trial["reason"] or "")
        again = second.api.start_trial(sid)
        assert (again["schedule_index"], again["attempt"]) == (running["schedule_index"], 2)
        actions = [e["action"] for e in second.api.request("GET", "/api/audit", params={"entity": "trial"})]
        assert "trial.recover" in actions
    finally:
        second.close()


def test_export_command_writes_every_table_as_csv_or_parquet(tmp_path: Path):
    url = f"sqlite:///{tmp_path / 'db.sqlite3'}"
    lab = Lab(tmp_path, url)
    assert lab.control is not None
    p = enrolled_in_block_1(lab)
    lab.api.start_trial(p["session_id"])
    lab.control.finish(result={"completion_time_s": 6.25, "avg_lateral_velocity_mps": 0.2})
    lab.close()
    env = {"COMANIP_DATABASE_URL": url, "COMANIP_DATA_DIR": str(tmp_path / "data"), "PATH": "/usr/bin:/bin"}
    for fmt in ("csv", "parquet"):
        out = tmp_path / fmt
        done = subprocess.run(
            [sys.executable, "-m", "server.cli", "export", "hri", "--format", fmt, "--out", str(out), "--json"],
            env=env,
            capture_output=True,
            text=True,
            check=True,
        )
        report = json.loads(done.stdout)
        assert set(report["tables"]) == {"participants", "trials", "metrics", "surveys", "audit"}
        assert report["tables"]["trials"]["rows"] == 1
        assert report["tables"]["metrics"]["rows"] == 1
    with (tmp_path / "csv" / "hri_participants.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert rows[0]["participant"] == p["code"]
    assert "age" not in rows[0]
    metrics = pq.read_table(tmp_path / "parquet" / "hri_metrics.parquet").to_pylist()
    assert metrics[0]["completion_time_s"] == 6.25
    personal = subprocess.run(
        [sys.executable, "-m", "server.cli", "export", "hri", "--out", str(tmp_path / "p"), "--personal"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    assert personal.returncode == 0
    with (tmp_path / "p" / "hri_participants.csv").open() as f:
        assert next(csv.DictReader(f))["age"] == str(DEMOGRAPHICS["age"])
    missing = subprocess.run(
        [sys.executable, "-m", "server.cli", "export", "nope", "--out", str(tmp_path / "x")],
        env=env,
        capture_output=True,
        text=True,
    )
    assert missing.returncode == 2
    assert "no study 'nope'" in missing.stderr


def test_the_database_object_migrates_on_open(tmp_path: Path):
    db = Database(f"sqlite:///{tmp_path / 'fresh.sqlite3'}")
    assert "trial_attempts" in inspect(db.engine).get_table_names()


def test_a_trial_left_running_by_a_stopped_server_gets_its_checksum_at_recovery(tmp_path: Path, db_url: str):
    """Its checksum was null after crash recovery."""
    import hashlib

    from server.models import TrialAttempt

    first = Lab(tmp_path, db_url)
    p = enrolled_in_block_1(first)
    running = first.api.start_trial(p["session_id"])
    partial = tmp_path / "partial.arrows"
    partial.write_bytes(b"the first half second of a trial")
    with first.app.state.database.session() as db:
        db.get(TrialAttempt, running["id"]).trial_file = str(partial)
    first.close()

    second = Lab(tmp_path, db_url)
    try:
        trial = second.api.trial(running["id"])
        assert trial["state"] == "aborted"
        assert trial["checksum"] == hashlib.sha256(partial.read_bytes()).hexdigest()
        assert (tmp_path / "partial.arrows.sha256").read_text().startswith(trial["checksum"])
        # Its metrics were computed from what the file holds (here: nothing readable, said so).
        assert trial["metrics"] is not None
        assert "all" in trial["metrics"]["not_computable"]
    finally:
        second.close()


def test_a_recovered_trial_gets_the_metrics_of_its_partial_recording(tmp_path: Path, db_url: str):
    """A trial left running by a killed server had a checksum but no metrics after recovery."""
    from server.analysis.synthetic import mj_trial, write_trial_file
    from server.models import TrialAttempt

    first = Lab(tmp_path, db_url)
    p = enrolled_in_block_1(first)
    running = first.api.start_trial(p["session_id"])
    partial = tmp_path / "partial.arrows"
    write_trial_file(
        partial,
        mj_trial("translation", t0=1.0, duration=6.0, interaction_x_n=2.0, tau_z=(0.0, 0.5)),
        {"trial_id": running["trial_key"], "direction": "left"},
    )
    with first.app.state.database.session() as db:
        db.get(TrialAttempt, running["id"]).trial_file = str(partial)
    first.close()

    second = Lab(tmp_path, db_url)
    try:
        metrics = second.api.trial(running["id"])["metrics"]
        assert metrics is not None
        assert metrics["mje"] is not None or metrics["mtm"] is not None
        assert metrics["completion_time_s"] is None  # aborted: no completion time
        assert "did not complete (aborted)" in metrics["not_computable"]["completion_time_s"]
    finally:
        second.close()
