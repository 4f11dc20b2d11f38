"""Training the NNPC network with the paper's iterated-prediction curriculum (Engel et al.).

    comanip nnpc train --config experiments/nnpc/train.toml

Stage ``h`` of the curriculum trains on windows of 150 measured steps followed by ``h`` steps
the model predicts itself, each fed back as input (its own predictions become part of the data,
as in the paper's Training section: "149 steps of real data and the prediction appended", then
148 and two, ...), with MSE on every predicted step against the truth, in batches of 32 windows.
The stages run 1, 2, 5, 10, 25, 50 steps (the paper goes one step at a time; the schedule is in
the config). Each stage stops early when the validation loss (held-out dyads) has not improved
for ``patience`` evaluations; the best weights of the last stage are exported.

Checkpoints (``checkpoint.pt``) after every evaluation allow ``--resume``; ``metrics.jsonl`` logs
every evaluation; everything random derives from the config's seed. CPU by default, CUDA when
present (``device = "auto"``).
"""

from __future__ import annotations

import json
import math
import time
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from control.errors import ConfigError
from control.nnpc.dataset import generate_dataset, load_sequences
from control.nnpc.model import WINDOW, Standardisation, save_model
from control.nnpc.predictor import MIRROR
from control.nnpc.torch_model import TwistLSTM, rollout, to_weights


@dataclass(frozen=True)
class TrainConfig:
    data_dir: str = "data/nnpc"
    data_steps: int = 500_000
    data_seed: int = 0
    data_workers: int = 2
    out_dir: str = "data/nnpc/run"
    export: str = "experiments/nnpc/nnpc_model.npz"
    seed: int = 0
    batch_size: int = 32
    learning_rate: float = 1e-3
    stages: tuple[int, ...] = (1, 2, 5, 10, 25, 50)
    iterations_per_stage: tuple[int, ...] = (1500, 500, 500, 500, 500, 500)
    eval_every: int = 100
    patience: int = 3
    val_windows: int = 256
    max_minutes: float = 30.0
    device: str = "auto"
    threads: int = 2
    hidden: int = 100
    layers: int = 3
    # Each sequence also in its mirror image (the lab's left and right swapped: vy, wx and wz
    # negated): the lab, its tasks and its people are mirror-symmetric, so the predictor should be,
    # and a finite sample of people is not (see mirrored()).
    mirror: bool = True

    def __post_init__(self) -> None:
        if len(self.stages) != len(self.iterations_per_stage):
            raise ConfigError("train.stages and train.iterations_per_stage must have the same length")
        if not self.stages or any(h < 1 or h > 50 for h in self.stages):
            raise ConfigError(f"train.stages must be horizons in 1..50, got {self.stages}")
        if self.batch_size < 1 or self.eval_every < 1 or self.patience < 1:
            raise ConfigError("train.batch_size, train.eval_every and train.patience must be positive")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ConfigError(f"train.device must be auto, cpu or cuda, got {self.device!r}")


def load_train_config(path: str | Path) -> TrainConfig:
    try:
        raw = tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"training config not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"training config {path} is not valid TOML: {exc}") from None
    flat: dict[str, Any] = {}
    for section in ("data", "train", "output"):
        for key, value in raw.get(section, {}).items():
            name = {"data": f"data_{key}", "output": key}.get(section, key) if section != "train" else key
            if section == "data" and key == "dir":
                name = "data_dir"
            flat[name] = tuple(value) if isinstance(value, list) else value
    known = {f for f in TrainConfig.__dataclass_fields__}
    unknown = set(flat) - known
    if unknown:
        raise ConfigError(f"unknown training setting(s) in {path}: {', '.join(sorted(unknown))}")
    return TrainConfig(**flat)


def mirrored(sequences: list[np.ndarray]) -> list[np.ndarray]:
    """Each twist sequence in the lab's mirror image (:data:`control.nnpc.predictor.MIRROR`):
    the training data as symmetric as the lab (the predictor is made exactly so at run time,
    :class:`control.nnpc.predictor.MirrorSymmetric`)."""
    return [(s * MIRROR).astype(np.float32) for s in sequences]


class WindowSampler:
    """Random windows of ``WINDOW + horizon`` steps from standardised sequences."""

    def __init__(self, sequences: list[np.ndarray], rng: np.random.Generator) -> None:
        self.sequences = [s for s in sequences if len(s) > WINDOW + 50]
        if not self.sequences:
            raise ConfigError("no sequence is long enough for a 150 + 50 step window")
        lengths = np.array([len(s) for s in self.sequences], dtype=float)
        self.weights = lengths / lengths.sum()
        self.rng = rng

    def batch(self, size: int, horizon: int) -> np.ndarray:
        span = WINDOW + horizon
        idx = self.rng.choice(len(self.sequences), size=size, p=self.weights)
        out = np.empty((size, span, 6), dtype=np.float32)
        for row, i in enumerate(idx):
            seq = self.sequences[i]
            start = int(self.rng.integers(0, len(seq) - span + 1))
            out[row] = seq[start : start + span]
        return out


def standardisation_of(sequences: list[np.ndarray]) -> Standardisation:
    stacked = np.concatenate(sequences, axis=0).astype(np.float64)
    std = stacked.std(axis=0)
    std[std < 1e-6] = 1e-6
    return Standardisation(mean=stacked.mean(axis=0), std=std)


def pick_device(name: str) -> torch.device:
    if name == "cuda" or (name == "auto" and torch.cuda.is_available()):
        return torch.device("cuda")
    return torch.device("cpu")


@dataclass
class Progress:
    stage: int = 0
    iteration: int = 0
    best_val: float = math.inf
    bad_evals: int = 0
    windows: int = 0
    train_seconds: float = 0.0
    history: list[dict[str, Any]] = field(default_factory=list)


def train(config: TrainConfig, *, resume: bool = False, progress_bar: bool = True) -> dict[str, Any]:
    """Train (or resume) and export the model; returns a summary with the metrics."""
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    data = Path(config.data_dir)
    if not (data / "manifest.json").exists():
        generate_dataset(data, config.data_steps, seed=config.data_seed, workers=config.data_workers)
    train_seqs = load_sequences(data, "train")
    val_seqs = load_sequences(data, "validation")
    if config.mirror:
        train_seqs, val_seqs = train_seqs + mirrored(train_seqs), val_seqs + mirrored(val_seqs)
    std = standardisation_of(train_seqs)
    norm = [((s - std.mean) / std.std).astype(np.float32) for s in train_seqs]
    val_norm = [((s - std.mean) / std.std).astype(np.float32) for s in val_seqs]
    rng = np.random.default_rng(config.seed)
    sampler = WindowSampler(norm, rng)
    val_sampler = WindowSampler(val_norm, np.random.default_rng(config.seed + 1))
    device = pick_device(config.device)
    model = TwistLSTM(config.hidden, config.layers).to(device)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = out / "checkpoint.pt"
    prog = Progress()
    if resume and ckpt.exists():
        state = torch.load(ckpt, map_location=device, weights_only=False)
        model.load_state_dict(state["model"])
        optimiser.load_state_dict(state["optimiser"])
        prog = Progress(**state["progress"])
        rng.bit_generator.state = state["rng"]
    best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    val_batches = {h: torch.from_numpy(val_sampler.batch(config.val_windows, h)).to(device) for h in set(config.stages)}
    total_iters = sum(config.iterations_per_stage)
    done_before = sum(config.iterations_per_stage[: prog.stage]) + prog.iteration
    bar = None
    if progress_bar:
        from tqdm import tqdm

        bar = tqdm(total=total_iters, initial=done_before, desc="nnpc", unit="it", dynamic_ncols=True)
    log = open(out / "metrics.jsonl", "a")  # noqa: SIM115 - kept open for the run
    started = time.monotonic() - prog.train_seconds
    try:
        while prog.stage < len(config.stages):
            horizon = config.stages[prog.stage]
            limit = config.iterations_per_stage[prog.stage]
            while prog.iteration < limit:
                batch = torch.from_numpy(sampler.batch(config.batch_size, horizon)).to(device)
                model.train()
                pred = rollout(model, batch[:, :WINDOW], horizon)
                loss = torch.mean((pred - batch[:, WINDOW:]) ** 2)  # Eq. definition_Ix (mean over the batch)
                optimiser.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
                optimiser.step()
                prog.iteration += 1
                prog.windows += config.batch_size
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(stage=horizon, loss=f"{loss.item():.4f}")
                if prog.iteration % config.eval_every == 0 or prog.iteration == limit:
                    val = evaluate_loss(model, val_batches[horizon], horizon)
                    prog.train_seconds = time.monotonic() - started
                    entry = {
                        "stage": horizon,
                        "iteration": prog.iteration,
                        "train_loss": float(loss.item()),
                        "val_loss": val,
                        "windows": prog.windows,
                        "seconds": prog.train_seconds,
                    }
                    prog.history.append(entry)
                    log.write(json.dumps(entry) + "\n")
                    log.flush()
                    if val < prog.best_val:
                        prog.best_val, prog.bad_evals = val, 0
                        best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
                    else:
                        prog.bad_evals += 1
                    torch.save(
                        {
                            "model": model.state_dict(),
                            "optimiser": optimiser.state_dict(),
                            "progress": asdict(prog),
                            "rng": rng.bit_generator.state,
                        },
                        ckpt,
                    )
                    if prog.bad_evals >= config.patience or prog.train_seconds > config.max_minutes * 60:
                        break
            model.load_state_dict(best_state)
            prog.stage += 1
            prog.iteration = 0
            prog.best_val, prog.bad_evals = math.inf, 0
            if prog.train_seconds > config.max_minutes * 60:
                break
    finally:
        log.close()
        if bar is not None:
            bar.close()
    seconds = time.monotonic() - started
    header = {
        "trained_on": str(data),
        "train_sequences": len(train_seqs),
        "validation_sequences": len(val_seqs),
        "data_steps": int(sum(len(s) for s in train_seqs) + sum(len(s) for s in val_seqs)),
        "seed": config.seed,
        "stages": list(config.stages[: prog.stage]),
        "train_seconds": seconds,
        "windows": prog.windows,
        "windows_per_s": prog.windows / max(seconds, 1e-9),
        "final_val_loss": prog.history[-1]["val_loss"] if prog.history else None,
        "device": str(device),
    }
    save_model(config.export, to_weights(model.cpu(), std, header))
    return {"export": config.export, **header}


@torch.no_grad()
def evaluate_loss(model: TwistLSTM, batch: torch.Tensor, horizon: int) -> float:
    model.eval()
    pred = rollout(model, batch[:, :WINDOW], horizon)
    return float(torch.mean((pred - batch[:, WINDOW:]) ** 2).item())
