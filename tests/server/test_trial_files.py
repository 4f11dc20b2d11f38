"""A recorded trial after the trial: its card's series and its file downloaded with units."""

from __future__ import annotations

import io
import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from server.analysis.synthetic import mj_trial, write_trial_file
from server.analysis.trialfile import unit_name
from server.cli import main
from server.client import Attempt
from tests.server.conftest import Lab
from tests.server.test_api import enrolled_in_block_1

SERIES = mj_trial("translation", t0=1.0, duration=6.0, interaction_x_n=2.0, tau_z=(0.0, 0.5))


def _recorded(lab: Lab, tmp_path: Path) -> tuple[Attempt, Path]:
    """A completed block trial whose file is a real recording of a minimum-jerk translation."""
    assert lab.control is not None
    p = enrolled_in_block_1(lab)
    t = lab.api.start_trial(p["session_id"])
    path = tmp_path / f"{t['trial_key']}.arrows"
    write_trial_file(path, SERIES, {"trial_id": t["trial_key"], "direction": "left"})
    lab.control.finish(path=str(path))
    return lab.api.trial(t["id"]), path


def test_a_trials_series_draws_its_path_against_the_minimum_jerk_reference(lab: Lab, tmp_path: Path) -> None:
    trial, _ = _recorded(lab, tmp_path)
    view = lab.api.request("GET", f"/api/trials/{trial['id']}/series", params={"points": 200})
    assert view["task"] == "translation"
    assert view["main_unit"] == "m"
    assert 150 <= len(view["t_s"]) <= 200
    n = len(view["t_s"])
    for key in (
        "x_m",
        "y_m",
        "yaw_rad",
        "main",
        "mj_reference",
        "tau_z_nm",
        "tau_x_nm",
        "vx_mps",
        "vy_mps",
        "wz_radps",
    ):
        assert len(view[key]) == n, key
    # The reference runs over the task's window from the start value to the end value (Eq.
    # calc_min_jerk with t0, tf the task's start and end): it starts where the movement has
    # moved 5 % and ends short of where it has moved 95 %, and crosses the movement half-way.
    t0, t1 = view["window_s"]
    inside = [
        (t, m, r) for t, m, r in zip(view["t_s"], view["main"], view["mj_reference"], strict=True) if r is not None
    ]
    assert len(inside) > n / 4
    assert all(t0 - 1e-9 <= t <= t1 + 1e-9 for t, _, _ in inside)
    start, end = view["main"][0], view["main"][-1]
    first, last = inside[0], inside[-1]
    assert abs(first[2] - start) < 0.01 * abs(end - start)
    assert abs(first[1] - start) == pytest.approx(0.05 * abs(end - start), rel=0.2)
    assert abs(last[2] - end) < 0.01 * abs(end - start)
    assert abs(last[1] - start) == pytest.approx(0.95 * abs(end - start), rel=0.02)
    mid = min(inside, key=lambda row: abs(row[0] - (t0 + t1) / 2))
    assert abs(mid[1] - mid[2]) < 0.01 * abs(end - start)
    metrics = trial["metrics"]
    assert metrics is not None
    assert t1 - t0 == pytest.approx(metrics["t_end_s"] - metrics["t_start_s"], abs=1e-6)


@pytest.mark.parametrize("fmt", ["csv", "parquet", "arrow"])
def test_a_trial_file_downloads_with_units_in_its_columns_and_loads_in_pandas(
    lab: Lab, tmp_path: Path, fmt: str
) -> None:
    trial, _path = _recorded(lab, tmp_path)
    r = lab.http.get(
        f"/api/trials/{trial['id']}/file", params={"format": fmt}, headers={"Authorization": f"Bearer {lab.api.token}"}
    )
    assert r.status_code == 200, r.text
    assert r.headers["content-disposition"] == f'attachment; filename="{trial["trial_key"]}.{fmt}"'
    raw = io.BytesIO(r.content)
    df = (
        pd.read_csv(raw)
        if fmt == "csv"
        else pd.read_parquet(raw)
        if fmt == "parquet"
        else pa.ipc.open_file(raw).read_pandas()
    )
    for column in ("channel", "t_s", "x_m", "y_m", "qz", "fx_n", "fy_n", "tz_nm"):
        assert column in df.columns, column
    mocap = df[df.channel == "mocap"]
    ft = df[df.channel == "ft_left"]
    assert len(mocap) == 1800
    assert len(ft) == 900
    assert ft["fx_n"].notna().all()
    assert mocap["fx_n"].isna().all()
    assert mocap["t_s"].is_monotonic_increasing
    assert mocap["y_m"].to_numpy() == pytest.approx(SERIES.pose[:, 1])
    assert ft["fx_n"].mean() == pytest.approx(2.0, abs=0.05)  # the synthetic trial's interaction force
    if fmt == "arrow":  # compressed: it was 17 MB for a 1.9 MB trial file
        table = pa.ipc.open_file(io.BytesIO(r.content)).read_all()
        uncompressed = io.BytesIO()
        with pa.ipc.new_file(uncompressed, table.schema) as writer:
            writer.write_table(table)
        assert len(r.content) < uncompressed.tell() / 3
        assert len(pd.read_feather(io.BytesIO(r.content))) == len(df)
    if fmt == "csv":  # text, compressed on the wire when the client takes gzip (httpx does)
        assert r.headers["content-encoding"] == "gzip"


def _mcap(data: bytes) -> tuple[dict[str, tuple[str, str, int]], dict[str, list[tuple[int, Any]]], dict[str, str]]:
    """An MCAP file read back as Foxglove reads it: each topic's (encoding, schema, count), each
    topic's (log time, decoded message), and the trial's metadata record."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    reader = make_reader(io.BytesIO(data), decoder_factories=[DecoderFactory()])
    summary = reader.get_summary()
    assert summary is not None
    assert summary.statistics is not None
    topics = {
        c.topic: (c.message_encoding, summary.schemas[c.schema_id].name, summary.statistics.channel_message_counts[i])
        for i, c in summary.channels.items()
    }
    messages: dict[str, list[tuple[int, Any]]] = {}
    for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
        value = json.loads(message.data) if channel.message_encoding == "json" else decoded
        messages.setdefault(channel.topic, []).append((message.log_time, value))
    (meta,) = [m.metadata for m in reader.iter_metadata() if m.name == "comanip.trial"]
    return topics, messages, meta


def test_a_trial_downloads_as_mcap_with_foxglove_schemas_and_the_attempts_clock(lab: Lab, tmp_path: Path) -> None:
    trial, _path = _recorded(lab, tmp_path)
    r = lab.http.get(
        f"/api/trials/{trial['id']}/file",
        params={"format": "mcap"},
        headers={"Authorization": f"Bearer {lab.api.token}"},
    )
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/x-mcap"
    assert r.headers["content-disposition"] == f'attachment; filename="{trial["trial_key"]}.mcap"'
    topics, messages, meta = _mcap(r.content)
    assert topics["/tf"] == ("protobuf", "foxglove.FrameTransform", 1800)  # one board frame a pose sample
    assert topics["/board/pose"] == ("protobuf", "foxglove.PoseInFrame", 1800)
    assert topics["/ft/left/force"] == ("protobuf", "foxglove.Vector3", 900)
    assert topics["/ft/left/torque"] == ("protobuf", "foxglove.Vector3", 900)
    tf = [m for _, m in messages["/tf"]]
    assert {(m.parent_frame_id, m.child_frame_id) for m in tf} == {("world", "board")}
    assert [m.translation.y for m in tf] == pytest.approx(SERIES.pose[:, 1])
    forces = [m.x for _, m in messages["/ft/left/force"]]
    assert np.mean(forces) == pytest.approx(2.0, abs=0.05)  # the synthetic trial's interaction force
    # Log times: the attempt's start (UTC) plus each sample's time in the trial.
    started = datetime.fromisoformat(str(lab.api.trial(trial["id"])["started_at"]))
    started = started.replace(tzinfo=UTC) if started.tzinfo is None else started
    first_ns = messages["/board/pose"][0][0]
    assert first_ns == pytest.approx(started.timestamp() * 1e9 + SERIES.t[0] * 1e9, abs=1e6)
    stamp = messages["/board/pose"][0][1].timestamp
    assert stamp.seconds * 1_000_000_000 + stamp.nanos == first_ns
    assert json.loads(meta["trial_id"]) == trial["trial_key"]


def test_export_trial_writes_mcap_or_a_table_from_a_trial_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "t.arrows"
    write_trial_file(path, SERIES, {"trial_id": "T1", "direction": "left"})
    assert main(["export-trial", str(path), "--json"]) == 0
    written = json.loads(capsys.readouterr().out)
    assert written["path"] == str(tmp_path / "t.mcap")
    topics, messages, meta = _mcap((tmp_path / "t.mcap").read_bytes())
    assert topics["/board/pose"][2] == 1800
    assert messages["/board/pose"][0][0] == round(SERIES.t[0] * 1e9)  # the trial's own clock
    assert json.loads(meta["trial_id"]) == "T1"
    assert main(["export-trial", str(path), "--format", "parquet", "--out", str(tmp_path / "t.parquet")]) == 0
    assert len(pd.read_parquet(tmp_path / "t.parquet").query("channel == 'mocap'")) == 1800
    assert main(["export-trial", str(tmp_path / "absent.arrows")]) == 2
    assert "no trial file" in capsys.readouterr().err


def test_a_missing_or_corrupt_trial_file_answers_what_is_wrong(lab: Lab, tmp_path: Path) -> None:
    trial, path = _recorded(lab, tmp_path)
    auth = {"Authorization": f"Bearer {lab.api.token}"}
    path.write_bytes(b"not an arrow stream")
    for url in (f"/api/trials/{trial['id']}/series", f"/api/trials/{trial['id']}/file?format=csv"):
        r = lab.http.get(url, headers=auth)
        assert r.status_code == 422, r.text
        assert "cannot read trial file" in r.json()["detail"]
    path.unlink()
    for url in (f"/api/trials/{trial['id']}/series", f"/api/trials/{trial['id']}/file?format=csv"):
        r = lab.http.get(url, headers=auth)
        assert r.status_code == 404, r.text
        assert "is missing" in r.json()["detail"]
    assert lab.http.get(f"/api/trials/{trial['id']}/file?format=xlsx", headers=auth).status_code == 422


def test_recorded_column_names_carry_their_units() -> None:
    assert [
        unit_name(c)
        for c in (
            "fx",
            "tz",
            "x",
            "yaw",
            "vx",
            "wz",
            "qw",
            "q_left_s0",
            "qd_left_s0",
            "tau_right_w2",
            "cmd_left_e1",
            "phase",
        )
    ] == [
        "fx_n",
        "tz_nm",
        "x_m",
        "yaw_rad",
        "vx_mps",
        "wz_radps",
        "qw",
        "q_left_s0_rad",
        "qd_left_s0_radps",
        "tau_right_w2_nm",
        "cmd_left_e1_nm_or_rad",
        "phase",
    ]


def test_the_3d_view_is_put_where_a_recorded_trial_was_between_trials(lab: Lab, tmp_path: Path) -> None:
    assert lab.control is not None
    trial, path = _recorded(lab, tmp_path)
    shown = lab.api.request("POST", f"/api/trials/{trial['id']}/view", json={"t_s": 4.0})
    assert shown["shown"] is True
    key, t, board, base = lab.control.shown[-1]
    assert key == trial["trial_key"]
    assert t == pytest.approx(4.0)
    i = round(4.0 * 200)  # the synthetic trial's motion capture: 200 Hz from t = 0
    assert board[1] == pytest.approx(SERIES.pose[i, 1], abs=1e-6)
    assert sum(v * v for v in board[3:]) == pytest.approx(1.0)
    assert base is None  # the synthetic recording has no base poses
    late = lab.api.request("POST", f"/api/trials/{trial['id']}/view", json={"t_s": 999.0})
    assert late["t_s"] == pytest.approx(SERIES.t[-1])  # held at the end
    r = lab.http.post(
        f"/api/trials/{trial['id']}/view", json={"t_s": -1}, headers={"Authorization": f"Bearer {lab.api.token}"}
    )
    assert r.status_code == 422
    # While a trial runs, the view is that trial's.
    running = lab.api.start_trial(lab.api.trial(trial["id"])["session_id"])
    assert lab.api.request("POST", f"/api/trials/{trial['id']}/view", json={"t_s": 1.0})["shown"] is False
    lab.control.finish()
    path.unlink()
    r = lab.http.post(
        f"/api/trials/{trial['id']}/view", json={"t_s": 1.0}, headers={"Authorization": f"Bearer {lab.api.token}"}
    )
    assert r.status_code == 404
    assert running["state"] == "running"


def test_a_participant_gets_the_same_trial_request_on_a_server_that_ran_others_first(tmp_path: Path) -> None:
    """What the control process is told (and writes into the trial file's metadata) follows from
    the participant's code, index and the study's seed, not from the server's database ids, so a
    virtual study's trial files have the same checksums whichever worker ran the participant."""
    from tests.server.test_api import DEMOGRAPHICS

    def first_request(lab: Lab, others: int) -> Any:
        assert lab.control is not None
        for i in range(others):
            o = lab.api.enrol("hri", enrolment_index=10 + i)
            lab.api.consent(o["id"], "2024-01")
            lab.api.demographics(o["id"], **DEMOGRAPHICS)
            lab.api.start_trial(o["session_id"])
            lab.control.finish()
        p = lab.api.enrol("hri", enrolment_index=3, code="V-SAMEAB")
        lab.api.consent(p["id"], "2024-01")
        lab.api.demographics(p["id"], **DEMOGRAPHICS)
        lab.api.start_trial(p["session_id"])
        return lab.control.requests[-1]

    labs = [Lab(tmp_path / name, f"sqlite:///{tmp_path / name}.sqlite3") for name in ("fresh", "used")]
    try:
        fresh, used = first_request(labs[0], 0), first_request(labs[1], 2)
    finally:
        for lab in labs:
            lab.close()
    assert fresh.trial_key == used.trial_key
    assert fresh.seed == used.seed
    assert fresh.metadata == used.metadata
