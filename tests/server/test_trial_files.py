"""A recorded trial after the trial: its card's series and its file downloaded with units."""

from __future__ import annotations

import io
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pytest

from server.analysis.synthetic import mj_trial, write_trial_file
from server.analysis.trialfile import unit_name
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
