"""Trial recording: incremental, checksummed, readable after a crash."""

import hashlib

import numpy as np
import pytest

from control.runtime.recorder import TrialRecorder, load_trial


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
    """A worker killed in its first half second left a 0-byte trial file (issue 15)."""
    path = tmp_path / "first.arrows"
    rec = TrialRecorder(path, {"trial_id": "first"})
    trial = load_trial(path)  # nothing recorded, nothing closed
    assert trial.metadata == {"trial_id": "first"}
    assert trial.counts() == {}
    rec.close()


def test_faster_than_real_time_a_crash_loses_at_most_the_flush_interval_of_trial_time(tmp_path):
    """In fast mode the wall-time flush left up to ~1.2 s of the trial unwritten at a SIGKILL
    (real time: 0.06-0.31 s); trial time now flushes as well (issue 15)."""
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
