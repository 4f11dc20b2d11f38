"""Trial recording: incremental, checksummed, readable after a crash."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from control.runtime.recorder import CHANNELS, TrialRecorder, load_trial


def _fill(rec: TrialRecorder, seconds: float, t0: float = 0.0) -> None:
    for k in range(int(seconds * 500)):
        t = t0 + k / 500
        if k % 5 == 0:
            rec.record("ft_left", t, np.arange(6.0) + t, seq=k // 5)
        if k % 25 == 0:
            rec.record("mode", t, (), text=f"mode{k}")
        rec.record("base_cmd", t, (0.1, 0.2, t))


def test_recorder_writes_every_channel_and_a_matching_checksum(tmp_path):
    rec = TrialRecorder(tmp_path / "t.arrows", {"trial_id": "t", "seed": 3})
    _fill(rec, 2.0)
    digest = rec.close()
    assert digest == hashlib.sha256((tmp_path / "t.arrows").read_bytes()).hexdigest()
    assert (tmp_path / "t.arrows.sha256").read_text().split()[0] == digest
    trial = load_trial(tmp_path / "t.arrows")
    assert trial.complete
    assert trial.metadata == {"trial_id": "t", "seed": 3}
    assert trial.counts() == {"ft_left": 200, "mode": 40, "base_cmd": 1000}
    np.testing.assert_allclose(trial.channels["ft_left"]["tz"], np.arange(0, 1000, 5) / 500 + 5.0)
    assert trial.texts["mode"][1] == (0.05, "mode25")


def test_a_file_cut_mid_batch_is_readable_up_to_its_last_whole_batch(tmp_path):
    path = tmp_path / "crash.arrows"
    rec = TrialRecorder(path, {"trial_id": "crash"})
    _fill(rec, 1.0)
    rec.flush()
    rec.wait()
    size_after_first = path.stat().st_size
    _fill(rec, 1.0, t0=1.0)
    rec.flush()
    rec.wait()
    full = path.read_bytes()
    path.write_bytes(full[: size_after_first + (len(full) - size_after_first) // 2])  # cut in the second batch
    trial = load_trial(path)
    assert not trial.complete
    assert trial.counts() == {"ft_left": 100, "mode": 20, "base_cmd": 500}


def test_flush_interval_is_at_most_one_second(tmp_path):
    with pytest.raises(ValueError, match="flush_interval_s"):
        TrialRecorder(tmp_path / "x.arrows", {}, flush_interval_s=2.0)


def test_a_file_is_valid_before_its_first_sample(tmp_path):
    """A worker killed in its first half second left a 0-byte trial file."""
    path = tmp_path / "first.arrows"
    rec = TrialRecorder(path, {"trial_id": "first"})
    trial = load_trial(path)  # nothing recorded, nothing closed
    assert trial.metadata == {"trial_id": "first"}
    assert trial.counts() == {}
    rec.close()


def test_faster_than_real_time_a_crash_loses_at_most_the_flush_interval_of_trial_time(tmp_path):
    """In fast mode the wall-time flush left up to ~1.2 s of the trial unwritten at a SIGKILL
    (real time: 0.06-0.31 s); trial time now flushes as well."""
    path = tmp_path / "fast.arrows"
    rec = TrialRecorder(path, {"trial_id": "fast"}, flush_interval_s=0.25)
    last = 0.0
    for k in range(2000):  # 4 s of trial time in a few milliseconds of wall time
        last = k / 500
        rec.record("base_cmd", last, (0.1, 0.2, last))
        rec.maybe_flush(last)
    rec.wait()  # what the writer had been handed is on disk; the rest dies with the process
    on_disk = load_trial(path).channels["base_cmd"]["t"]
    assert last - on_disk[-1] <= 0.25
    assert rec.flush_interval_s == 0.25
    rec.close()


def test_the_file_is_columnar_float32_with_units_and_reads_in_one_call(tmp_path):
    path = tmp_path / "cols.arrows"
    rec = TrialRecorder(path, {"trial_id": "cols"})
    _fill(rec, 1.0)
    rec.record("ft_right", 0.5, np.arange(6.0) * 10.0, seq=7)
    rec.close()
    df = pa.ipc.open_stream(path).read_pandas()  # one call, no comanip needed
    schema = pa.ipc.open_stream(path).schema
    assert schema.field("t").type == pa.float64()
    assert schema.field("fx_n").type == pa.float32()
    assert schema.field("fx_n").metadata == {b"unit": b"N"}
    assert schema.field("tz_nm").metadata == {b"unit": "N·m".encode()}
    assert schema.field("q_left_s0_rad").metadata == {b"unit": b"rad"}
    assert schema.field("qw").metadata == {b"unit": b""}
    assert schema.metadata[b"comanip.format"] == b"2"
    # ft_left and ft_right share their columns; a row leaves other channels' columns null
    right = df[df.channel == "ft_right"]
    assert right["fy_n"].tolist() == [10.0]
    assert right["vx_mps"].isna().all()
    base = df[df.channel == "base_cmd"]
    assert len(base) == 500
    assert base["fx_n"].isna().all()
    np.testing.assert_allclose(base["wz_radps"], np.arange(500) / 500, rtol=1e-7)  # float32: 7 digits


def test_a_sample_of_the_wrong_width_or_channel_is_refused_when_recorded(tmp_path):
    rec = TrialRecorder(tmp_path / "w.arrows", {})
    with pytest.raises(ValueError, match="'ft_left' takes 6 values, got 5"):
        rec.record("ft_left", 0.0, np.zeros(5))
    with pytest.raises(ValueError, match="unknown channel 'sonar'"):
        rec.record("sonar", 0.0, (1.0,))
    rec.close()


def test_a_format_1_file_still_loads(tmp_path):
    """Rows of (channel, t, seq, values list<float64>, text), as written before 2026-12-20."""
    schema = pa.schema(
        [
            ("channel", pa.string()),
            ("t", pa.float64()),
            ("seq", pa.int64()),
            ("values", pa.list_(pa.float64())),
            ("text", pa.string()),
        ]
    )
    meta = {"comanip.trial": json.dumps({"trial_id": "old"}), "comanip.channels": json.dumps(CHANNELS)}
    path = tmp_path / "old.arrows"
    rows = [
        ("ft_left", 0.0, 0, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0], None),
        ("base_cmd", 0.002, 1, [0.1, 0.2, 0.3], None),
        ("mode", 0.004, 0, [], "translate"),
        ("ft_left", 0.01, 1, [7.0, 8.0, 9.0, 10.0, 11.0, 12.125], None),
    ]
    with (
        open(path, "wb") as handle,
        pa.ipc.new_stream(
            handle, schema.with_metadata(meta), options=pa.ipc.IpcWriteOptions(compression="zstd")
        ) as writer,
    ):
        writer.write_batch(
            pa.record_batch(
                [pa.array([r[i] for r in rows], type=schema.field(i).type) for i in range(5)], schema=schema
            )
        )
    trial = load_trial(path)
    assert trial.metadata == {"trial_id": "old"}
    assert trial.counts() == {"ft_left": 2, "base_cmd": 1, "mode": 1}
    assert trial.channels["ft_left"]["tz"].tolist() == [6.0, 12.125]
    assert trial.channels["base_cmd"]["vy"].tolist() == [0.2]
    assert trial.texts["mode"] == [(0.004, "translate")]


def test_a_simulated_trial_in_format_2_is_smaller_than_in_format_1_and_gives_back_the_same_samples():
    """bench runtime's file figures: one fast-mode trial recorded in both layouts at once."""
    from control.bench import _file_sizes

    files = _file_sizes(1.0, "evic", 0)
    assert files["samples"] > 2000  # 1 s: 500 Hz commands and joints, 200 Hz motion capture, ...
    assert files["size_vs_format1"] < 0.8
    assert files["kb_per_trial_s"] == pytest.approx(files["size_vs_format1"] * files["format1_kb_per_trial_s"])
    assert 0.0 < files["largest_relative_difference"] < 1e-6  # float32: 7 significant digits


def test_baxters_command_mode_is_its_own_column_and_older_files_get_it_from_their_seq(tmp_path):
    """``joint_cmd`` records Baxter's mode in ``baxter_mode`` and the trial's count of commands in
    ``seq``; a file written before that (its mode in ``seq``, 14 values) loads with the column."""
    from control.runtime.channels import JOINT_NAMES
    from control.types import JointCommandSent

    rec = TrialRecorder(tmp_path / "new.arrows", {"trial_id": "new"})
    for k, mode in enumerate((3, 3, 1), start=1):
        rec.take(JointCommandSent(0.002 * k, mode, np.full(14, float(k)), k))
    rec.close()
    cmd = load_trial(tmp_path / "new.arrows").channels["joint_cmd"]
    assert cmd["baxter_mode"].tolist() == [3.0, 3.0, 1.0]
    assert cmd["seq"].tolist() == [1, 2, 3]
    assert cmd["cmd_right_w2"].tolist() == [1.0, 2.0, 3.0]

    schema = pa.schema([("channel", pa.string()), ("t", pa.float64()), ("seq", pa.int64())])
    schema = schema.append(pa.field("values", pa.list_(pa.float64()))).append(pa.field("text", pa.string()))
    layout = {**CHANNELS, "joint_cmd": tuple(f"cmd_{n}" for n in JOINT_NAMES)}  # the layout before
    meta = {"comanip.trial": json.dumps({"trial_id": "old"}), "comanip.channels": json.dumps(layout)}
    rows = [("joint_cmd", 0.002, 3, [0.5] * 14, None), ("joint_cmd", 0.004, 1, [0.1] * 14, None)]
    with open(tmp_path / "old.arrows", "wb") as handle, pa.ipc.new_stream(handle, schema.with_metadata(meta)) as w:
        columns = [pa.array([r[i] for r in rows], type=schema.field(i).type) for i in range(5)]
        w.write_batch(pa.record_batch(columns, schema=schema))
    old = load_trial(tmp_path / "old.arrows").channels["joint_cmd"]
    assert old["baxter_mode"].tolist() == [3.0, 1.0]
    assert old["cmd_left_s0"].tolist() == [0.5, 0.1]


def test_each_sample_type_declares_its_channel_and_fields_and_the_recorder_takes_it(tmp_path: Path) -> None:
    """The message set: the file's layout is the sample types' own (control/types.py), and a
    motion-capture sample's arrival is kept apart from when it was measured (``latency_s``)."""
    from control.runtime.channels import CHANNELS, FIELDS
    from control.types import JointSample, PoseSample, WrenchSample

    assert CHANNELS[PoseSample.CHANNEL] == PoseSample.FIELDS
    assert CHANNELS[JointSample.CHANNEL] == JointSample.FIELDS
    assert CHANNELS[WrenchSample.channel_of("left")] == CHANNELS["ft_right"] == WrenchSample.FIELDS
    assert FIELDS["mocap"][-1] == "latency_s"
    rec = TrialRecorder(tmp_path / "set.arrows", {"trial_id": "set"})
    quat = np.array([0.0, 0.0, 0.0, 1.0])
    rec.take(PoseSample(1.000, np.array([0.1, 0.2, 0.85]), quat, 1, received_t=1.004))
    rec.take(PoseSample(1.005, np.array([0.1, 0.2, 0.85]), quat, 2))  # its arrival not known apart
    rec.take(WrenchSample(1.002, np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.2, 0.3]), 9), "ft_left")
    rec.close()
    trial = load_trial(tmp_path / "set.arrows")
    mocap = trial.channels["mocap"]
    np.testing.assert_allclose(mocap["t"], [1.000, 1.005])
    assert mocap["latency"][0] == pytest.approx(0.004, abs=1e-6)
    assert np.isnan(mocap["latency"][1])
    np.testing.assert_allclose(trial.channels["ft_left"]["tz"], [0.3], rtol=1e-6)
    assert trial.channels["ft_left"]["seq"].tolist() == [9]
