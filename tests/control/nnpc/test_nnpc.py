"""NNPC's predictor: data, model file, training curriculum, runtime predictor, evaluation."""

import json
import zipfile

import numpy as np
import pytest
import torch

from control.controllers import make_controller
from control.controllers.nnpc import NNPCController
from control.nnpc.dataset import load_sequences
from control.nnpc.evaluate import bench_nnpc, evaluate
from control.nnpc.model import ModelFileError, Standardisation, load_model, save_model, shipped_model_path
from control.nnpc.predictor import ConstantVelocityPredictor, LSTMPredictor, make_predictor
from control.nnpc.torch_model import TwistLSTM, rollout, sliding_window_rollout, to_weights
from control.nnpc.train import TrainConfig, train
from tests.control.nnpc.conftest import TINY_TRIALS


def _random_model(tmp_path, seed=0):
    torch.manual_seed(seed)
    model = TwistLSTM()
    std = Standardisation(mean=np.linspace(-0.1, 0.1, 6), std=np.linspace(0.05, 0.3, 6))
    path = tmp_path / "m.npz"
    save_model(path, to_weights(model, std, {"note": "test"}))
    return model, std, path


def test_dataset_is_split_by_dyad_with_a_manifest(tiny_dataset):
    manifest = json.loads((tiny_dataset / "manifest.json").read_text())
    splits = {r["dyad"]: r["split"] for r in manifest["dyads"]}
    assert set(splits.values()) == {"train", "validation"}
    assert manifest["rate_hz"] == 200.0
    for record in manifest["dyads"]:
        assert {"leader", "follower", "sequences", "file"} <= record.keys()
        assert [(s["task"], s["direction"], s["follower"] == "sighted") for s in record["sequences"]] == TINY_TRIALS
    train_seqs, val_seqs = load_sequences(tiny_dataset, "train"), load_sequences(tiny_dataset, "validation")
    assert all(s.shape[1] == 6 and s.dtype == np.float32 for s in train_seqs + val_seqs)
    assert len(val_seqs) == len(TINY_TRIALS) * sum(1 for v in splits.values() if v == "validation")
    with np.load(tiny_dataset / manifest["dyads"][0]["file"]) as data:
        assert np.allclose(np.diff(data["t_0"]), 0.005)
        assert data["wrench_0"].shape[1] == 12


def test_model_file_round_trips_and_bad_files_fail_at_load(tmp_path):
    _, std, path = _random_model(tmp_path)
    weights = load_model(path)
    np.testing.assert_allclose(weights.standardisation.mean, std.mean)
    with pytest.raises(ModelFileError, match="not found"):
        load_model(tmp_path / "missing.npz")
    data = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFileError, match="truncated or corrupt"):
        load_model(tmp_path / "cut.npz")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(bytes(arrays["header"]).decode())
    for change, fragment in (({"version": 99}, "version 99"), ({"format": "other"}, "not an NNPC model")):
        bad = dict(header, **change)
        np.savez(tmp_path / "bad.npz", **{**arrays, "header": np.frombuffer(json.dumps(bad).encode(), dtype=np.uint8)})
        with pytest.raises(ModelFileError, match=fragment):
            load_model(tmp_path / "bad.npz")
    np.savez(tmp_path / "std.npz", **{**arrays, "std": arrays["std"] * 2})
    with pytest.raises(ModelFileError, match="standardisation does not match"):
        load_model(tmp_path / "std.npz")
    np.savez(tmp_path / "zero.npz", **{**arrays, "std": np.zeros(6)})
    with pytest.raises(ModelFileError, match="finite and positive"):
        load_model(tmp_path / "zero.npz")
    assert zipfile.is_zipfile(path)


def test_nnpc_with_a_bad_model_file_fails_when_built_not_at_the_first_tick(tmp_path):
    with pytest.raises(ModelFileError):
        make_predictor("lstm", str(tmp_path / "none.npz"))
    assert isinstance(make_predictor("constant-velocity"), ConstantVelocityPredictor)


def test_streaming_numpy_predictor_equals_the_torch_network_with_carried_state(tmp_path):
    model, std, path = _random_model(tmp_path, seed=3)
    rng = np.random.default_rng(0)
    seq = (rng.normal(0, 0.1, (200, 6))).astype(np.float32)
    pred = LSTMPredictor.from_file(path)
    for x in seq:
        pred.push(x)
    fast = pred.predict_all(50)
    context = torch.from_numpy(((seq - std.mean) / std.std).astype(np.float32))[None]
    with torch.no_grad():
        ref = rollout(model, context, 50)[0].numpy() * std.std + std.mean
    np.testing.assert_allclose(fast, ref, rtol=1e-4, atol=1e-5)


def test_exact_sliding_window_scheme_drops_the_oldest_step_each_time(tmp_path):
    model, _, _ = _random_model(tmp_path, seed=1)
    window = torch.randn(2, 150, 6)
    with torch.no_grad():
        out = sliding_window_rollout(model, window, 3)
        first, _ = model(window)
        second, _ = model(torch.cat([window[:, 1:], first[:, -1:]], dim=1))
    torch.testing.assert_close(out[:, 0], first[:, -1])
    torch.testing.assert_close(out[:, 1], second[:, -1])


def test_training_curriculum_logs_checkpoints_resumes_and_exports(tiny_dataset, tmp_path):
    cfg = TrainConfig(
        data_dir=str(tiny_dataset),
        out_dir=str(tmp_path / "run"),
        export=str(tmp_path / "model.npz"),
        stages=(1, 2),
        iterations_per_stage=(4, 4),
        eval_every=2,
        val_windows=8,
        threads=1,
    )
    summary = train(cfg, progress_bar=False)
    log = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [(e["stage"], e["iteration"]) for e in log] == [(1, 2), (1, 4), (2, 2), (2, 4)]
    assert summary["windows"] == 8 * 32
    assert load_model(tmp_path / "model.npz").header["stages"] == [1, 2]
    longer = TrainConfig(**{**cfg.__dict__, "iterations_per_stage": (4, 8)})
    train(longer, resume=True, progress_bar=False)
    log = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [(e["stage"], e["iteration"]) for e in log][-2:] == [(2, 6), (2, 8)]


def test_eval_reports_rmse_per_horizon_and_dof_with_both_baselines_and_a_plot(tiny_dataset, tmp_path):
    _, _, path = _random_model(tmp_path)
    out = evaluate(path, tiny_dataset, windows=16, plot=tmp_path / "pred.png", streaming_windows=4)
    for scheme in ("model_fast", "exact_sliding_window", "constant_velocity"):
        assert set(out["rmse"][scheme]) == {"h1", "h10", "h25", "h50"}
        assert set(out["rmse"][scheme]["h50"]) == {"vx", "vy", "vz", "wx", "wy", "wz"}
    assert (tmp_path / "pred.png").stat().st_size > 10_000


def test_bench_nnpc_compares_the_two_schemes(tmp_path):
    _, _, path = _random_model(tmp_path)
    out = bench_nnpc(path, ticks=20)
    assert out["speedup_median"] > 1.0
    assert out["lstm_steps_per_tick"] == {"exact": 7500, "streaming": 50}  # a push and 49 predicted steps, counted


@pytest.mark.skipif(not shipped_model_path().exists(), reason="the shipped model is not in this checkout")
def test_the_shipped_model_loads_and_nnpc_uses_it():
    weights = load_model(shipped_model_path())
    assert weights.header["stages"][-1] == 50
    nnpc = make_controller("nnpc")
    assert isinstance(nnpc, NNPCController)
    assert nnpc.predictor.name == "lstm"


@pytest.mark.slow
@pytest.mark.skipif(not shipped_model_path().exists(), reason="the shipped model is not in this checkout")
def test_nnpc_with_the_shipped_model_in_closed_loop_never_says_done_off_target():
    """16 fixed participants (4 per task direction), naive (no practice), lead NNPC. How many
    complete is the people model's prediction, reported and not asserted (control/humans has no
    knob for NNPC); what must hold is that a completed trial ends where the leader accepted it."""
    from control.humans.leader import (
        GOAL_ANGLE_TOL_RAD,
        GOAL_POSITION_TOL_M,
        MAX_ADJUSTMENTS,
        settle_bounds,
        tolerance_scale,
    )
    from control.trial import run_sim_trial

    outcomes = []
    for task, direction in (("translation", "left"), ("translation", "right"), ("rotation", "cw"), ("rotation", "ccw")):
        for seed in range(4):
            result = run_sim_trial(task, direction, seed=seed, follower="robot", controller="nnpc", timeout_s=25.0)
            assert "leader_strategy" not in result.extra
            outcomes.append(result.status)
            if result.status == "completed":
                adjustments = result.extra["leader_experience"]["adjustments"]
                if adjustments < MAX_ADJUSTMENTS:
                    widen = tolerance_scale(adjustments)
                    assert result.final_position_error_m < GOAL_POSITION_TOL_M * widen + 0.01
                    assert result.final_angle_error_rad < GOAL_ANGLE_TOL_RAD * widen + 0.01
                else:  # after its last one the leader settles for a board that is nearly there
                    pos_max, ang_max = settle_bounds(result.task)
                    assert result.final_position_error_m < pos_max + 0.01
                    assert result.final_angle_error_rad < ang_max + 0.01
    print("NNPC outcomes:", {s: outcomes.count(s) for s in set(outcomes)})


def test_the_symmetric_predictor_is_exactly_mirror_symmetric_where_the_network_is_not(tmp_path):
    """The lab's mirror image (vy, wx, wz negated) maps the symmetric predictor's prediction for
    a history onto its prediction for the mirrored history, and a history without sideways motion
    or turn gets none predicted; the bare network does neither (a random one here)."""
    from control.nnpc.predictor import MIRROR, MirrorSymmetric

    _, _, path = _random_model(tmp_path, seed=4)
    seq = np.random.default_rng(1).normal(0, 0.1, (200, 6)).astype(np.float32)
    direct, mirrored = MirrorSymmetric(LSTMPredictor.from_file(path)), MirrorSymmetric(LSTMPredictor.from_file(path))
    for x in seq:
        direct.push(x)
        mirrored.push(x * MIRROR)
    np.testing.assert_allclose(mirrored.predict_all(50), direct.predict_all(50) * MIRROR, atol=1e-6)
    plain = seq * np.array([1, 0, 1, 0, 1, 0], dtype=np.float32)  # forwards, up and down, pitch only
    symmetric, bare = MirrorSymmetric(LSTMPredictor.from_file(path)), LSTMPredictor.from_file(path)
    for x in plain:
        symmetric.push(x)
        bare.push(x)
    assert np.all(symmetric.predict_all(50)[:, [1, 3, 5]] == 0.0)
    assert np.abs(bare.predict_all(50)[:, [1, 3, 5]]).max() > 1e-3
    assert symmetric.mirrored.w[0] is symmetric.direct.w[0]  # one network, two states


@pytest.mark.skipif(not shipped_model_path().exists(), reason="the shipped model is not in this checkout")
@pytest.mark.parametrize("symmetric", [True, False])
def test_nnpc_does_not_turn_a_board_that_its_partner_pulls_straight(symmetric):
    """A partner who only pulls the board towards itself, evenly with both hands, in a lab
    without sensor noise: the board must not turn. The shipped network alone turned it
    (0.013 rad in 2 s, always the same way, which cost every counter-clockwise rotation of the
    16-participant virtual study); made symmetric it does not."""
    import dataclasses
    import math

    from control.backends.sim.backend import SimBackend
    from control.config import LabConfig
    from control.controllers.base import ControllerContext
    from control.controllers.nnpc import NNPCConfig
    from control.pipeline import FollowerPipeline
    from control.runtime.loop import TrialLoop
    from control.safety import SafetyLayer

    cfg = LabConfig()
    quiet = {
        f.name: 0.0
        for f in dataclasses.fields(cfg.sensors)
        if f.name.endswith(("noise_n", "noise_nm", "bias_n", "bias_nm", "noise_m", "noise_rad"))
    }
    cfg = dataclasses.replace(cfg, sensors=dataclasses.replace(cfg.sensors, **quiet))
    points = cfg.board.handle_points_b(-1)
    weight = cfg.board.mass_kg * 9.81 / 4

    class Puller:
        role = "leader"
        every = 5
        done = False

        def __init__(self) -> None:
            self.p0: np.ndarray | None = None

        def step(self, t, board, history):
            rot = np.array(board.m).reshape(3, 3)
            where = np.array(board.p) + (rot @ points.T).T
            if self.p0 is None:
                self.p0 = where.copy()
            v = np.array(board.v) + np.cross(np.array(board.w), (rot @ points.T).T)
            forces = np.zeros((2, 3))
            forces[:, 2] = 300.0 * (self.p0[:, 2] - where[:, 2]) - 40.0 * v[:, 2] + weight
            forces[:, :2] = -20.0 * v[:, :2]
            forces[:, 0] -= 6.0  # 12 N towards the partner, shared evenly
            return forces, where

    context = ControllerContext(board=cfg.board, sensors=cfg.sensors, mecanum=cfg.mecanum)
    pipeline = FollowerPipeline(NNPCController(context, NNPCConfig(symmetric=symmetric)), SafetyLayer())
    pipeline.reset()
    backend = SimBackend(cfg, seed=0, start_pose=(0.0, 0.0, 0.0))
    backend.connect()
    backend.leader = Puller()  # type: ignore[assignment]
    try:
        TrialLoop(backend=backend, pipeline=pipeline, t_end=2.0).run()
        b = backend.lab.board_state
        yaw = math.atan2(b.m[3], b.m[0])
    finally:
        backend.disconnect()
    if symmetric:
        assert abs(yaw) < 1e-3
    else:
        assert abs(yaw) > 5e-3  # what the symmetric predictor removes (the test's own check)
