"""Held-out evaluation of the NNPC network, and the predictor benchmark.

comanip nnpc eval --model experiments/nnpc/nnpc_model.npz --json
comanip bench nnpc --json
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from control.nnpc.dataset import load_sequences
from control.nnpc.model import HORIZON, WINDOW, load_model
from control.nnpc.predictor import LSTMPredictor, MirrorSymmetric
from control.nnpc.torch_model import from_weights, rollout, sliding_window_rollout

DOF_NAMES = ("vx", "vy", "vz", "wx", "wy", "wz")
HORIZONS = (1, 10, 25, 50)


def _windows(sequences: list[np.ndarray], count: int, seed: int) -> tuple[np.ndarray, list[tuple[int, int]]]:
    rng = np.random.default_rng(seed)
    usable = [i for i, s in enumerate(sequences) if len(s) > WINDOW + HORIZON]
    out, where = [], []
    for _ in range(count):
        i = usable[int(rng.integers(len(usable)))]
        start = int(rng.integers(0, len(sequences[i]) - WINDOW - HORIZON + 1))
        out.append(sequences[i][start : start + WINDOW + HORIZON])
        where.append((i, start))
    return np.stack(out).astype(np.float32), where


def _rmse(pred: np.ndarray, truth: np.ndarray) -> dict[str, dict[str, float]]:
    err = pred - truth
    return {
        f"h{h}": {dof: float(np.sqrt(np.mean(err[:, h - 1, j] ** 2))) for j, dof in enumerate(DOF_NAMES)}
        for h in HORIZONS
    }


def evaluate(
    model_path: str | Path,
    data_dir: str | Path = "data/nnpc",
    *,
    windows: int = 256,
    seed: int = 0,
    plot: str | Path | None = None,
    streaming_windows: int = 32,
) -> dict[str, Any]:
    """RMSE per horizon and DOF on held-out dyads: the model's fast scheme, the paper's exact
    sliding-window scheme, and constant-velocity extrapolation, on the same windows."""
    weights = load_model(model_path)
    std = weights.standardisation
    torch.set_num_threads(2)
    model = from_weights(weights).eval()
    sequences = load_sequences(data_dir, "validation")
    batch, where = _windows(sequences, windows, seed)
    norm = (batch - std.mean) / std.std
    context = torch.from_numpy(norm[:, :WINDOW].astype(np.float32))
    truth = batch[:, WINDOW:]
    with torch.no_grad():
        exact = sliding_window_rollout(model, context, HORIZON).numpy() * std.std + std.mean
        carried = rollout(model, context, HORIZON).numpy() * std.std + std.mean
    constant = np.repeat(batch[:, WINDOW - 1 : WINDOW], HORIZON, axis=1)
    # The run-time predictor exactly as the controller runs it: numpy, state carried from the
    # start of the sequence, on a subset of the windows.
    # Also made mirror-symmetric, as the NNPC controller runs it by default (MirrorSymmetric).
    streamed, symmetric = [], []
    for i, start in where[:streaming_windows]:
        pred = LSTMPredictor(weights)
        both = MirrorSymmetric(LSTMPredictor(weights))
        seq = sequences[i]
        for k in range(start + WINDOW):
            pred.push(seq[k])
            both.push(seq[k])
        streamed.append(pred.predict_all(HORIZON).copy())
        symmetric.append(both.predict_all(HORIZON).copy())
    stream_truth = truth[:streaming_windows]
    results = {
        "model": str(model_path),
        "windows": windows,
        "validation_sequences": len(sequences),
        "rmse": {
            "model_fast": _rmse(carried, truth),
            "exact_sliding_window": _rmse(exact, truth),
            "constant_velocity": _rmse(constant, truth),
        },
        "rmse_streaming_runtime": {
            "windows": len(streamed),
            "model_streaming": _rmse(np.array(streamed), stream_truth),
            "model_streaming_symmetric": _rmse(np.array(symmetric), stream_truth),
            "exact_sliding_window": _rmse(exact[:streaming_windows], stream_truth),
        },
        "units": "m/s and rad/s",
    }
    results["fast_vs_exact_rmse_ratio_h50"] = float(
        np.sqrt(np.mean((carried[:, -1] - truth[:, -1]) ** 2)) / np.sqrt(np.mean((exact[:, -1] - truth[:, -1]) ** 2))
    )
    if plot is not None:
        results["plot"] = str(plot_predictions(weights, sequences, plot))
    return results


def plot_predictions(weights: Any, sequences: list[np.ndarray], path: str | Path) -> Path:
    """Like the paper's prediction figure: actual vx, vy with a 50-step prediction every second."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seq = max(sequences, key=len)
    rate = 200.0
    t = np.arange(len(seq)) / rate
    pred = LSTMPredictor(weights)
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    starts = []
    for k in range(len(seq)):
        pred.push(seq[k])
        if k >= WINDOW and (k - WINDOW) % int(rate) == 0 and k + HORIZON < len(seq):
            traj = pred.predict_all(HORIZON)
            starts.append((k, traj.copy()))
    for ax, j, name in ((axes[0], 0, "x velocity (m/s)"), (axes[1], 1, "y velocity (m/s)")):
        ax.plot(t, seq[:, j], color="tab:blue", label="actual")
        for n, (k, traj) in enumerate(starts):
            ax.plot(
                t[k + 1 : k + 1 + HORIZON],
                traj[:, j],
                color="tab:red",
                lw=2,
                label="50-step prediction" if n == 0 else None,
            )
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[1].set_xlabel("time (s)")
    fig.suptitle("NNPC: actual board velocity and 50-step predictions (held-out dyad)")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def bench_nnpc(model_path: str | Path, *, ticks: int = 200, seed: int = 0) -> dict[str, Any]:
    """Per-tick cost on one thread: the paper's exact scheme (torch, 50 window re-runs of 150
    steps) against the streaming numpy predictor (the LSTM steps it takes per tick, counted)."""
    weights = load_model(model_path)
    torch.set_num_threads(1)
    model = from_weights(weights).eval()
    rng = np.random.default_rng(seed)
    history = rng.normal(0.0, 1.0, (WINDOW + ticks, 6)).astype(np.float32) * 0.1
    window = torch.from_numpy(
        ((history[:WINDOW] - weights.standardisation.mean) / weights.standardisation.std).astype(np.float32)
    )[None]
    exact_ms = []
    for _ in range(max(10, ticks // 10)):
        t0 = time.perf_counter()
        sliding_window_rollout(model, window, HORIZON)
        exact_ms.append((time.perf_counter() - t0) * 1e3)
    pred = LSTMPredictor(weights)
    for k in range(WINDOW):
        pred.push(history[k])
    fast_ms = []
    steps_before = pred.steps_run
    for k in range(ticks):
        t0 = time.perf_counter()
        pred.push(history[WINDOW + k])
        pred.predict_all(HORIZON)
        fast_ms.append((time.perf_counter() - t0) * 1e3)
    both = MirrorSymmetric(LSTMPredictor(weights))
    for k in range(WINDOW):
        both.push(history[k])
    symmetric_ms = []
    for k in range(ticks):
        t0 = time.perf_counter()
        both.push(history[WINDOW + k])
        both.predict_all(HORIZON)
        symmetric_ms.append((time.perf_counter() - t0) * 1e3)
    ex, fa, sy = np.array(exact_ms), np.array(fast_ms), np.array(symmetric_ms)
    return {
        "benchmark": "nnpc",
        "threads": 1,
        "exact_sliding_window_ms": {"median": float(np.median(ex)), "p99": float(np.percentile(ex, 99))},
        "streaming_numpy_ms": {"median": float(np.median(fa)), "p99": float(np.percentile(fa, 99))},
        # The controller's default: the same, made mirror-symmetric (two states, one network).
        "streaming_symmetric_ms": {"median": float(np.median(sy)), "p99": float(np.percentile(sy, 99))},
        "speedup_median": float(np.median(ex) / np.median(fa)),
        "lstm_steps_per_tick": {"exact": WINDOW * HORIZON, "streaming": (pred.steps_run - steps_before) / ticks},
        "target_ms": {"median": 2.0, "p99": 5.0},
    }
