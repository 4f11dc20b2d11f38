"""A recorded trial file as people use it after the trial: downloaded as one table with units in
its column names (Arrow, CSV, Parquet; each loads in pandas in one call), and as the series the
console's trial card and replay draw (the board's path against its minimum-jerk reference, the
partner's torques, the board's twist, the controller's modes).

The download is *long*: one row per recorded sample of any channel (``channel``, ``t_s``,
``seq``, ``text``) with every channel's values in their own columns, empty (null) where that
channel has no such value. Units: ``_n`` newtons, ``_nm`` newton-metres, ``_m`` metres, ``_rad``
radians, ``_mps`` m/s, ``_radps`` rad/s, ``_s`` seconds; quaternion components (``qx`` ... ``qw``)
and the leader model's internal state (``phase``, ``cue_level``, ``correcting``, ``done``) have
none. ``joint_cmd`` is Baxter's JointCommand as sent: ``baxter_mode`` (3: torque mode, 1: position
hold) and ``cmd_*_nm_or_rad``, N·m in torque mode and rad in position hold. The file's
description (the trial's metadata) travels in the Arrow and Parquet schemas' metadata
(``comanip.trial``) and, for CSV, not at all (see the trial view of the API).

    import pandas as pd
    df = pd.read_parquet("P-1234-t03-a1.parquet")
    ft = df[df.channel == "ft_left"][["t_s", "fx_n", "tz_nm"]]
"""

from __future__ import annotations

import functools
import io
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from control.runtime.channels import unit_name
from server.analysis.series import AnalysisError, TrialSeries, from_recorded

if TYPE_CHECKING:
    import pyarrow as pa

FORMATS = {
    "arrow": ("application/vnd.apache.arrow.file", "arrow"),
    "csv": ("text/csv", "csv"),
    "parquet": ("application/vnd.apache.parquet", "parquet"),
    # Not a table: the trial for Foxglove and the ROS tools (server.analysis.trialmcap).
    "mcap": ("application/x-mcap", "mcap"),
}


def load_recorded(path: str | Path) -> Any:
    """The trial file at ``path`` (:class:`control.runtime.recorder.RecordedTrial`), or an
    :class:`AnalysisError` that says why it cannot be read."""
    from control.runtime.recorder import load_trial

    try:
        return load_trial(path)
    except FileNotFoundError:
        raise AnalysisError(f"no trial file {path}") from None
    except Exception as exc:  # truncated or foreign files: pyarrow raises several kinds
        raise AnalysisError(f"cannot read trial file {path}: {exc}") from None


def table(path: str | Path) -> pa.Table:
    """Every sample of the trial file as one long table (see the module docstring)."""
    import pyarrow as pa

    trial = load_recorded(path)
    value_columns: dict[str, list[tuple[int, np.ndarray]]] = {}
    parts_channel: list[np.ndarray] = []
    parts_t: list[np.ndarray] = []
    parts_seq: list[np.ndarray] = []
    parts_text: list[list[str | None]] = []
    offset = 0
    for name, cols in trial.channels.items():
        n = int(cols["t"].size)
        parts_channel.append(np.full(n, name, dtype=object))
        parts_t.append(np.asarray(cols["t"], dtype=float))
        parts_seq.append(np.asarray(cols["seq"], dtype=np.int64))
        parts_text.append([None] * n)
        for col, values in cols.items():
            if col not in ("t", "seq"):
                value_columns.setdefault(unit_name(col), []).append((offset, np.asarray(values, dtype=float)))
        offset += n
    for name, rows in trial.texts.items():
        parts_channel.append(np.full(len(rows), name, dtype=object))
        parts_t.append(np.array([r[0] for r in rows], dtype=float))
        parts_seq.append(np.zeros(len(rows), dtype=np.int64))
        parts_text.append([r[1] for r in rows])
        offset += len(rows)
    total = offset
    t = np.concatenate(parts_t) if parts_t else np.zeros(0)
    order = np.argsort(t, kind="stable")
    arrays: dict[str, pa.Array] = {
        "channel": pa.array(np.concatenate(parts_channel)[order] if parts_channel else [], type=pa.string()),
        "t_s": pa.array(t[order], type=pa.float64()),
        "seq": pa.array(np.concatenate(parts_seq)[order] if parts_seq else [], type=pa.int64()),
        "text": pa.array(
            np.array([x for part in parts_text for x in part], dtype=object)[order] if total else [], type=pa.string()
        ),
    }
    for col, pieces in value_columns.items():
        full = np.full(total, np.nan)
        mask = np.ones(total, dtype=bool)
        for start, values in pieces:
            full[start : start + values.size] = values
            mask[start : start + values.size] = False
        arrays[col] = pa.array(full[order], mask=mask[order], type=pa.float64())
    meta = {
        b"comanip.trial": json.dumps(trial.metadata).encode(),
        b"comanip.complete": b"true" if trial.complete else b"false",
    }
    return pa.table(arrays).replace_schema_metadata(meta)


def encode(data: pa.Table, fmt: str) -> bytes:
    """``data`` as an Arrow IPC file, a CSV or a Parquet file."""
    import pyarrow as pa

    buffer = io.BytesIO()
    if fmt == "arrow":
        # zstd-compressed buffers (Arrow 0.17+, pandas.read_feather read them): 9x smaller.
        with pa.ipc.new_file(buffer, data.schema, options=pa.ipc.IpcWriteOptions(compression="zstd")) as writer:
            writer.write_table(data)
    elif fmt == "csv":
        import pyarrow.csv as pacsv

        pacsv.write_csv(data.replace_schema_metadata(None), buffer)
    elif fmt == "parquet":
        import pyarrow.parquet as pq

        pq.write_table(data, buffer, compression="zstd")
    else:
        raise ValueError(f"format must be one of {', '.join(FORMATS)}, not {fmt!r}")
    return buffer.getvalue()


def _thin(n: int, points: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, max(points, 2))).round().astype(int)) if n else np.zeros(0, dtype=int)


def _clean(values: np.ndarray) -> list[float | None]:
    return [None if not math.isfinite(float(v)) else round(float(v), 5) for v in values]


def view(path: str | Path, *, points: int = 600) -> dict[str, Any]:
    """What the trial card and the replay draw, thinned to about ``points`` samples: the board's
    pose, the task's coordinate against its MJ reference (Eq. calc_min_jerk over the task's
    completion window, start value to end value; null outside it), the partner's z and x torques at the board
    centre, the board's twist (board frame) and the controller's mode changes."""
    from control.completion import completion_window
    from server.analysis.metrics import mj_reference, smoothed_rate

    trial = load_recorded(path)
    series: TrialSeries = from_recorded(trial, path)
    t, pose = series.t, series.pose
    main = series.main
    window = completion_window(t, main)
    reference = (
        mj_reference(t, main, window.t_start, window.t_end)[0] if window is not None else np.full(t.shape, np.nan)
    )
    vx_w, vy_w, wz = (smoothed_rate(t, pose[:, k]) for k in range(3))
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    keep = _thin(t.size, points)
    wrench = series.wrench
    modes = [{"t_s": round(float(at), 3), "mode": text} for at, text in trial.texts.get("mode", [])]
    t0 = float(t[0])
    return {
        "task": series.task,
        "direction": series.meta.get("direction"),
        "start": series.meta.get("start_pose"),
        "goal": series.meta.get("goal_pose"),
        "complete_file": bool(trial.complete),
        "samples": int(t.size),
        "t0_s": t0,
        "t_s": _clean(t[keep] - t0),
        "x_m": _clean(pose[keep, 0]),
        "y_m": _clean(pose[keep, 1]),
        "yaw_rad": _clean(pose[keep, 2]),
        "main": _clean(main[keep]),
        "main_unit": "m" if series.task == "translation" else "rad",
        "mj_reference": _clean(reference[keep]),
        "window_s": None if window is None else [window.t_start - t0, window.t_end - t0],
        "tau_z_nm": None if wrench is None else _clean(wrench[keep, 5]),
        "tau_x_nm": None if wrench is None else _clean(wrench[keep, 3]),
        "vx_mps": _clean((c * vx_w + s * vy_w)[keep]),
        "vy_mps": _clean((-s * vx_w + c * vy_w)[keep]),
        "wz_radps": _clean(wz[keep]),
        "modes": [{"t_s": round(m["t_s"] - t0, 3), "mode": m["mode"]} for m in modes],
    }


@functools.lru_cache(maxsize=4)
def _poses(path: str, modified_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """The trial's board poses (t, [x y z qx qy qz qw]) and base poses (t, [x y yaw]); kept for the
    last few files a replay scrubs through (``modified_ns`` keys a file that changed)."""
    trial = load_recorded(path)
    mocap = trial.channels.get("mocap")
    if mocap is None or mocap["t"].size < 2:
        raise AnalysisError(f"{path}: no motion-capture data to replay")
    board = np.column_stack([mocap[k] for k in ("x", "y", "z", "qx", "qy", "qz", "qw")])
    base = trial.channels.get("base_pose")
    if base is None or base["t"].size < 2:
        return np.asarray(mocap["t"], dtype=float), board, None, None
    return (
        np.asarray(mocap["t"], dtype=float),
        board,
        np.asarray(base["t"], dtype=float),
        np.column_stack([base[k] for k in ("x", "y", "yaw")]),
    )


def pose_at(path: str | Path, t_s: float) -> dict[str, Any]:
    """Where the board (and the base) were ``t_s`` seconds after the trial's first motion-capture
    sample, interpolated (the replay's time base: :func:`view`'s ``t_s``)."""
    p = Path(path)
    try:
        modified = p.stat().st_mtime_ns
    except FileNotFoundError:
        raise AnalysisError(f"no trial file {path}") from None
    t, board, base_t, base = _poses(str(p), modified)
    at = float(t[0]) + min(max(float(t_s), 0.0), float(t[-1] - t[0]))
    pose = np.array([np.interp(at, t, board[:, k]) for k in range(7)])
    pose[3:] /= max(float(np.linalg.norm(pose[3:])), 1e-12)
    out: dict[str, Any] = {"t_s": at - float(t[0]), "board_pose": pose.tolist(), "base_pose": None}
    if base_t is not None and base is not None:
        yaw = np.unwrap(base[:, 2])
        out["base_pose"] = [
            float(np.interp(at, base_t, base[:, 0])),
            float(np.interp(at, base_t, base[:, 1])),
            float(np.interp(at, base_t, yaw)),
        ]
    return out
