"""The NNPC network (section "Neural Network Control", Architecture) and its model file.

Input: the 6-D board twist, standardised (zero mean, unit std over the training data); a fully
connected layer with ReLU, 3 LSTM layers of 100 units, a fully connected output: the next step.
The output layer predicts the *change* to the next step, added to the current input (a residual
form of "output the next step": at 200 Hz the next twist is close to the current one, and the
residual form trains far faster; the network's input and output stay the same variables, as
iterated prediction needs).

The model file (``.npz``) holds the weights as plain arrays plus a JSON header with the format
version, the architecture and the standardisation, so the control process can run the network
in numpy without torch.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from control.errors import ComanipError

MODEL_FORMAT = "comanip-nnpc"
MODEL_VERSION = 1
DOFS = 6
WINDOW = 150
HORIZON = 50


# The model trained for this release, a data file beside the control package (the experiments'
# folder is installed next to it: pyproject.toml's package-data), found by path: the control
# process imports neither experiments nor the server. ``COMANIP_NNPC_MODEL`` points elsewhere.
SHIPPED_MODEL = Path(__file__).resolve().parents[2] / "experiments" / "nnpc" / "nnpc_model.npz"


def shipped_model_path() -> Path:
    """The model trained for this release (``experiments/nnpc/nnpc_model.npz``), or
    ``COMANIP_NNPC_MODEL``."""
    override = os.environ.get("COMANIP_NNPC_MODEL")
    return Path(override) if override else SHIPPED_MODEL


class ModelFileError(ComanipError):
    """The model file is missing, truncated, of another version, or inconsistent."""


@dataclass(frozen=True)
class Standardisation:
    mean: np.ndarray
    std: np.ndarray

    def digest(self) -> str:
        return hashlib.sha256(np.concatenate([self.mean, self.std]).astype(np.float64).tobytes()).hexdigest()[:16]


@dataclass
class NNPCWeights:
    """Everything the numpy runtime needs (float32 arrays)."""

    w_in: np.ndarray  # (H, 6)
    b_in: np.ndarray  # (H,)
    w_ih: list[np.ndarray]  # per layer (4H, H)
    w_hh: list[np.ndarray]  # per layer (4H, H)
    b: list[np.ndarray]  # per layer (4H,), b_ih + b_hh
    w_out: np.ndarray  # (6, H)
    b_out: np.ndarray  # (6,)
    standardisation: Standardisation
    header: dict[str, Any]

    @property
    def hidden(self) -> int:
        return int(self.w_in.shape[0])

    @property
    def layers(self) -> int:
        return len(self.w_ih)


def save_model(path: str | Path, weights: NNPCWeights) -> None:
    arrays: dict[str, np.ndarray] = {
        "w_in": weights.w_in,
        "b_in": weights.b_in,
        "w_out": weights.w_out,
        "b_out": weights.b_out,
    }
    for i in range(weights.layers):
        arrays[f"w_ih_{i}"] = weights.w_ih[i]
        arrays[f"w_hh_{i}"] = weights.w_hh[i]
        arrays[f"b_{i}"] = weights.b[i]
    arrays["mean"] = weights.standardisation.mean
    arrays["std"] = weights.standardisation.std
    header = dict(weights.header)
    header.update(
        format=MODEL_FORMAT,
        version=MODEL_VERSION,
        hidden=weights.hidden,
        layers=weights.layers,
        dofs=DOFS,
        window=WINDOW,
        horizon=HORIZON,
        residual=True,
        standardisation_digest=weights.standardisation.digest(),
    )
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as handle:
        np.savez(handle, **{k: np.asarray(v) for k, v in arrays.items()})  # type: ignore[arg-type]


def load_model(path: str | Path) -> NNPCWeights:
    """Load and check a model file; every problem is a :class:`ModelFileError` naming the file.

    Raises:
        ModelFileError: missing, truncated or corrupt file; another format or version; wrong
            shapes; missing, non-finite or zero standardisation, or one that does not match the
            digest recorded when the model was trained.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"NNPC model file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise ModelFileError(f"NNPC model file {path} is truncated or corrupt: {exc}") from None
    try:
        header = json.loads(bytes(arrays.pop("header")).decode())
    except (KeyError, ValueError) as exc:
        raise ModelFileError(f"NNPC model file {path} has no readable header ({exc})") from None
    if header.get("format") != MODEL_FORMAT:
        raise ModelFileError(f"{path} is not an NNPC model file (format {header.get('format')!r})")
    if header.get("version") != MODEL_VERSION:
        raise ModelFileError(
            f"NNPC model file {path} has version {header.get('version')}; this comanip reads version {MODEL_VERSION}"
        )
    try:
        layers, hidden = int(header["layers"]), int(header["hidden"])
        mean = np.asarray(arrays["mean"], dtype=np.float64)
        std = np.asarray(arrays["std"], dtype=np.float64)
        weights = NNPCWeights(
            w_in=arrays["w_in"].astype(np.float32),
            b_in=arrays["b_in"].astype(np.float32),
            w_ih=[arrays[f"w_ih_{i}"].astype(np.float32) for i in range(layers)],
            w_hh=[arrays[f"w_hh_{i}"].astype(np.float32) for i in range(layers)],
            b=[arrays[f"b_{i}"].astype(np.float32) for i in range(layers)],
            w_out=arrays["w_out"].astype(np.float32),
            b_out=arrays["b_out"].astype(np.float32),
            standardisation=Standardisation(mean, std),
            header=header,
        )
    except KeyError as exc:
        raise ModelFileError(f"NNPC model file {path} lacks the array {exc}") from None
    expected = {"w_in": (hidden, DOFS), "w_out": (DOFS, hidden), "mean": (DOFS,), "std": (DOFS,)}
    for name, shape in expected.items():
        if arrays[name].shape != shape:
            raise ModelFileError(f"NNPC model file {path}: {name} has shape {arrays[name].shape}, expected {shape}")
    for i in range(layers):
        if weights.w_ih[i].shape != (4 * hidden, hidden) or weights.w_hh[i].shape != (4 * hidden, hidden):
            raise ModelFileError(f"NNPC model file {path}: layer {i} has the wrong shape")
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std)) and np.all(std > 0)):
        raise ModelFileError(f"NNPC model file {path}: the standardisation is not finite and positive")
    if weights.standardisation.digest() != header.get("standardisation_digest"):
        raise ModelFileError(
            f"NNPC model file {path}: the standardisation does not match the one the model was trained with"
        )
    for name, arr in arrays.items():
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            raise ModelFileError(f"NNPC model file {path}: {name} holds non-finite values")
    return weights
