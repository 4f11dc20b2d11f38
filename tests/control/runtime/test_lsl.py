"""The Lab Streaming Layer's outlets (control/runtime/lsl.py), read back by inlets on loopback as
LabRecorder would read them: the streams, their channels and units, the samples and their
device timestamps, the markers. Each wait is bounded and generous: nothing depends on speed."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest

pylsl = pytest.importorskip("pylsl")

from control.controllers import make_controller  # noqa: E402
from control.pipeline import FollowerPipeline  # noqa: E402
from control.runtime.loop import TrialLoop  # noqa: E402
from control.runtime.lsl import LslStreams  # noqa: E402
from control.runtime.recorder import TrialRecorder  # noqa: E402
from control.safety import SafetyLayer  # noqa: E402
from tests.control.runtime.fakes import FakeBackend  # noqa: E402


def _inlet(name: str, source: str) -> object:
    found = list(pylsl.resolve_byprop("source_id", f"{source}-{name}", timeout=20.0))
    assert found, f"no LSL stream {name}"
    inlet = pylsl.StreamInlet(found[0], max_buflen=60)
    inlet.open_stream(timeout=20.0)
    return inlet


def _pull(inlet: object, n: int) -> list[tuple[list, float]]:
    got: list[tuple[list, float]] = []
    for _ in range(n):
        sample, stamp = inlet.pull_sample(timeout=20.0)  # type: ignore[attr-defined]
        assert sample is not None, f"only {len(got)} of {n} samples came"
        got.append((sample, stamp))
    return got


def test_the_outlets_carry_the_samples_with_their_device_times_and_units(tmp_path: Path) -> None:
    source = f"comanip-test-{tmp_path.name}"
    streams = LslStreams(source)
    try:
        pose, mode, left = (_inlet(n, source) for n in ("comanip_board_pose", "comanip_mode", "comanip_wrench_left"))
        info = pose.info()  # type: ignore[attr-defined]
        assert (info.type(), info.channel_count(), info.nominal_srate()) == ("Mocap", 7, 200.0)
        channel = info.desc().child("channels").child("channel")
        labels = []
        while not channel.empty():
            labels.append((channel.child_value("label"), channel.child_value("unit")))
            channel = channel.next_sibling()
        assert labels[0] == ("x_m", "m")
        assert [label for label, _ in labels] == ["x_m", "y_m", "z_m", "qx", "qy", "qz", "qw"]
        streams.anchor(10.0)  # the trial's clock reads 10 s now
        streams.sample("mocap", 10.25, [0.1, 0.2, 0.85, 0.0, 0.0, 0.0, 1.0, 0.004])  # its latency is not sent
        streams.sample("ft_left", 10.30, [1.0, 2.0, 3.0, 0.1, 0.2, 0.3])
        streams.sample("joints", 10.30, [0.0] * 42)  # not an LSL stream: ignored
        streams.marker("mode", 10.5, "left_translation")
        ((p, t_pose),) = _pull(pose, 1)
        ((f, t_ft),) = _pull(left, 1)
        ((text, t_mode),) = _pull(mode, 1)
        assert p == pytest.approx([0.1, 0.2, 0.85, 0.0, 0.0, 0.0, 1.0], abs=1e-6)
        assert f == pytest.approx([1.0, 2.0, 3.0, 0.1, 0.2, 0.3], abs=1e-6)
        assert text == ["left_translation"]
        # Stamped by when each was measured, on one clock: 0.05 s and 0.25 s after the pose.
        assert t_ft - t_pose == pytest.approx(0.05, abs=1e-6)
        assert t_mode - t_pose == pytest.approx(0.25, abs=1e-6)
    finally:
        streams.close()


def test_a_trial_loop_streams_its_devices_and_modes(tmp_path: Path) -> None:
    source = f"comanip-loop-{tmp_path.name}"
    streams = LslStreams(source)
    try:
        pose, mode = _inlet("comanip_board_pose", source), _inlet("comanip_mode", source)
        backend = FakeBackend()
        pipeline = FollowerPipeline(make_controller("passive"), SafetyLayer())
        pipeline.reset()
        recorder = TrialRecorder(tmp_path / "t.arrows", {"trial_id": "t"})
        loop = TrialLoop(backend=backend, pipeline=pipeline, t_end=0.1, recorder=recorder, streams=streams)
        loop.run()
        recorder.close()
        got = _pull(pose, loop.ticks)  # the fake backend's mocap: a sample a tick
        stamps = [t for _, t in got]
        assert [round(b - a, 6) for a, b in itertools.pairwise(stamps)] == [backend.dt] * (len(stamps) - 1)
        ((first_mode, _),) = _pull(mode, 1)
        assert first_mode == ["passive"]
    finally:
        streams.close()


def test_a_worker_configured_for_lsl_marks_each_trials_start_and_end(tmp_path: Path) -> None:
    import socket

    from control.runtime import messages as m
    from control.runtime.worker import ControlWorker, LineChannel
    from control.tasks import make_task

    server_end, worker_end = socket.socketpair()
    worker = ControlWorker(LineChannel(worker_end))
    source = f"comanip-worker-{tmp_path.name}"
    worker.streams = LslStreams(source)  # (Configure opens "comanip"'s own when there is none)
    try:
        trial = _inlet("comanip_trial", source)
        worker._configure(m.Configure(controller="passive", out_dir=str(tmp_path), lsl=True))
        spec = m.StartTrial(trial_id="LSL1", task="translation", direction="left", seed=1, timeout_s=0.02)
        worker._open_run(spec, make_task("translation", "left", timeout_s=0.02), FakeBackend(), "passive", None, {})
        worker.serve_until_idle()
        (start, _), (end, _) = _pull(trial, 2)
        assert start == ["start LSL1"]
        assert end[0].startswith("end LSL1 ")
    finally:
        worker.streams.close()
        server_end.close()
        worker_end.close()
