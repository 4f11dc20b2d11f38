"""Crash-safe trial recording in the Arrow IPC stream format, and loading it back.

One file per trial (``<trial_id>.arrows``) holds every channel at its native rate. **Format 2**
(since 2026-12-20) is columnar: one row per sample, ``channel`` (string), ``t`` (float64 s),
``seq`` (int64), ``text`` (string, null where none), then one **float32** column per value, named
with its unit (``fx_n``, ``tz_nm``, ``x_m``, ``q_left_s0_rad``, ...: :func:`unit_name`; channels
that measure the same thing share a column, e.g. ``ft_left`` and ``ft_right`` both fill
``fx_n``) and NaN where the row's channel has no such value (no validity bitmaps: a buffer less
per column and batch to decompress); each value field carries its unit
in its Arrow field metadata (``unit``). float32 keeps 7 significant digits (0.1 µm on a metre,
1e-6 N·m on a torque), far below every sensor's noise; time stays float64. The file reads in one
call::

    import pyarrow as pa
    df = pa.ipc.open_stream("P01-T03.arrows").read_pandas()
    ft = df[df.channel == "ft_left"][["t", "fx_n", "tz_nm"]]

The schema's metadata carries the trial's description (``comanip.trial``), the channel layouts
(``comanip.channels``), each channel's columns (``comanip.fields``) and ``comanip.format``.
Files of **format 1** (rows of ``(channel, t, seq, values list<float64>, text)``) still load.

The file is valid from its first byte on: the schema and an empty batch are on disk before the
first sample. Rows are buffered and written as one record batch per flush (every
``flush_interval_s``, at most 1 s, of wall time *or* of trial time, whichever passes first: a
trial run faster than real time is flushed as often, in trial time, as one in real time), and
the file is flushed to disk each time, so a worker killed with SIGKILL leaves a file readable up
to its last batch and loses at most ``flush_interval_s`` of the trial. The batches are built and
written by a writer thread, so the control loop only appends to lists and swaps them. On a clean
close the SHA-256 of the file is written beside it (``<trial_id>.arrows.sha256``, ``sha256sum``
format).

    from control.runtime.recorder import load_trial
    trial = load_trial("data/trials/P01-T03.arrows")
    trial.channels["ft_left"]["fz"]          # numpy array (float64) at 100 Hz
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import queue
import threading
from dataclasses import dataclass, field
from pathlib import Path
from time import monotonic
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from control.runtime.channels import CHANNELS, FIELDS, FORMAT, JOINT_NAMES, VALUE_FIELDS, unit_name, unit_of
from control.types import FloatArray, Recorded

__all__ = [
    "CHANNELS",
    "FIELDS",
    "FORMAT",
    "JOINT_NAMES",
    "SCHEMA",
    "VALUE_FIELDS",
    "RecordedTrial",
    "TrialRecorder",
    "load_trial",
    "unit_name",
]
_CODE = {name: code for code, name in enumerate(CHANNELS)}


@functools.cache
def _dictionary() -> pa.Array:
    """The channel names as Arrow strings (made on first use: converting a Python list makes
    pyarrow import pandas, which the control process need not do when it starts)."""
    return pa.array(list(CHANNELS), pa.string())


SCHEMA = pa.schema(
    [
        pa.field("channel", pa.dictionary(pa.int8(), pa.string())),
        pa.field("t", pa.float64()),
        pa.field("seq", pa.int64()),
        pa.field("text", pa.string()),
    ]
    + [pa.field(name, pa.float32(), metadata={"unit": unit_of(name)}) for name in VALUE_FIELDS]
)
# LZ4 rather than zstd: format 2 has a buffer per value column and batch, and zstd's cost per
# buffer made a 10 s simulated trial load in 43 ms against LZ4's 20 ms (format 1: 11-12 ms), for
# 117 against 136 KB per second of trial (format 1: 232; comanip bench runtime, 2-core box).
COMPRESSION = "lz4"
_WIDTH = {name: len(cols) for name, cols in CHANNELS.items()}


def sha256_of(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_checksum(path: str | Path) -> str:
    """Write ``<path>.sha256`` for the file as it is now and return the hex digest."""
    path = Path(path)
    digest = sha256_of(path)
    Path(f"{path}.sha256").write_text(f"{digest}  {path.name}\n")
    return digest


class TrialRecorder:
    """Appends samples as they arrive; writes them out in batches; survives a crash."""

    schema = SCHEMA
    compression = COMPRESSION

    def __init__(self, path: str | Path, metadata: dict[str, Any], flush_interval_s: float = 0.5) -> None:
        if not 0.0 < flush_interval_s <= 1.0:
            raise ValueError(f"flush_interval_s must be in (0, 1], got {flush_interval_s}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        meta = {
            "comanip.trial": json.dumps(metadata, default=str),
            "comanip.channels": json.dumps(CHANNELS),
            "comanip.fields": json.dumps(FIELDS),
            "comanip.format": FORMAT,
        }
        self._file = open(self.path, "wb")  # noqa: SIM115 - kept open for the trial's life
        options = pa.ipc.IpcWriteOptions(compression=self.compression)
        self._schema = self.schema.with_metadata(meta)
        self._writer = pa.ipc.new_stream(self._file, self._schema, options=options)
        self.flush_interval_s = flush_interval_s
        # The devices' clock at the trial's start (control/backends/base.py: time_origin): the
        # file's times are seconds into the trial on every backend.
        self.t0 = 0.0
        self._last_flush = monotonic()
        self._last_flush_t: float | None = None
        self._reset_buffers()
        self.counts: dict[str, int] = dict.fromkeys(CHANNELS, 0)
        self.rows_written = 0
        self.closed = False
        self.error: Exception | None = None
        # A first, empty batch now: Arrow's codec and list builders start up before the trial's
        # loop runs, not in its first flush (a 10 ms stall of the 500 Hz loop).
        self._write(([], [], [], ([], np.zeros(0)), []))
        self._queue: queue.Queue[Any] = queue.Queue()
        self._thread = threading.Thread(target=self._write_loop, name="recorder-writer", daemon=True)
        self._thread.start()

    def _reset_buffers(self) -> None:
        self._channel: list[str] = []
        self._t: list[float] = []
        self._seq: list[int] = []
        self._lengths: list[int] = []
        self._text: list[str | None] = []
        # Every row's values go straight into one flat buffer: the writer thread then hands Arrow
        # whole arrays and never touches a Python object per row (that held the GIL and made the
        # 500 Hz loop late at every flush).
        self._flat = np.empty(max(getattr(self, "_capacity", 0), 65536))
        self._capacity = self._flat.size
        self._used = 0

    def record(
        self,
        channel: str,
        t: float,
        values: FloatArray | list[float] | tuple[float, ...],
        seq: int = 0,
        text: str | None = None,
        *,
        trial_time: bool = False,
    ) -> None:
        """Buffer one sample (cheap: a few list appends and one slice copy). ``t`` is on the
        devices' clock, recorded as seconds into the trial (less :attr:`t0`); ``trial_time``:
        ``t`` is seconds into the trial already.

        Raises:
            ValueError: a channel not in :data:`CHANNELS`, or a sample of another width than its layout.
        """
        n = len(values)
        if _WIDTH.get(channel, -1) != n:
            raise ValueError(
                f"channel {channel!r} takes {_WIDTH[channel]} values, got {n}"
                if channel in _WIDTH
                else f"unknown channel {channel!r} (known: {', '.join(CHANNELS)})"
            )
        end = self._used + n
        if end > self._capacity:
            grown = np.empty(max(2 * self._capacity, end))
            grown[: self._used] = self._flat[: self._used]
            self._flat, self._capacity = grown, grown.size
        if n:
            self._flat[self._used : end] = values
        self._used = end
        self._channel.append(channel)
        self._t.append(t if trial_time else t - self.t0)
        self._seq.append(seq)
        self._lengths.append(n)
        self._text.append(text)
        self.counts[channel] = self.counts.get(channel, 0) + 1

    def take(self, sample: Recorded, channel: str | None = None) -> None:
        """Buffer one sample of the message set (:mod:`control.types`): in its type's channel, or
        ``channel`` where the type is recorded in more than one (a sensor's, a command's)."""
        self.record(channel or sample.CHANNEL, sample.t, sample.values(), sample.seq)  # type: ignore[attr-defined]

    def maybe_flush(self, t: float | None = None) -> bool:
        """Flush if the interval has passed, in wall time or in trial time ``t`` (the newest
        sample's time when not given); returns whether it did."""
        if t is None and self._t:
            t = self._t[-1]
        if self._last_flush_t is None:
            self._last_flush_t = t
        trial_due = t is not None and self._last_flush_t is not None and t - self._last_flush_t >= self.flush_interval_s
        if trial_due or monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()
            self._last_flush_t = t
            return True
        return False

    def flush(self) -> None:
        """Hand the buffered rows to the writer thread (returns at once)."""
        self._last_flush = monotonic()
        if not self._t:
            return
        self._last_flush_t = self._t[-1]
        rows = (self._channel, self._t, self._seq, (self._lengths, self._flat[: self._used].copy()), self._text)
        self._reset_buffers()
        self.rows_written += len(rows[1])
        self._queue.put(rows)

    def _write_loop(self) -> None:
        while True:
            rows = self._queue.get()
            if rows is None:
                return
            if rows[0] == "__sync__":
                rows[1].set()
                continue
            try:
                self._write(rows)
            except Exception as exc:
                self.error = exc

    def _write(
        self, rows: tuple[list[str], list[float], list[int], tuple[list[int], FloatArray], list[str | None]]
    ) -> None:
        channel, t, seq, (lengths, flat), text = rows
        n = len(t)
        offsets = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.asarray(lengths, dtype=np.int64), out=offsets[1:])
        # The batch's rows grouped by channel (time order kept within each): every value column is
        # then one run of a channel's samples and runs of NaN, which compress to almost nothing.
        # (All in Arrow and numpy: no Python step per row, which would hold the GIL the 500 Hz
        # loop needs; the channel names are the few of the dictionary, mapped to fixed codes.)
        names = pc.dictionary_encode(pa.array(channel, pa.string()))
        fixed = np.array([_CODE[name] for name in names.dictionary.to_pylist()], dtype=np.int8)
        codes = fixed[names.indices.to_numpy(zero_copy_only=False)] if n else np.zeros(0, dtype=np.int8)
        order = np.argsort(codes, kind="stable")
        codes = codes[order]
        starts = offsets[:-1][order]
        bounds = np.searchsorted(codes, np.arange(len(CHANNELS) + 1))
        filled: dict[str, np.ndarray] = {}
        for code, name in enumerate(CHANNELS):
            lo, hi = int(bounds[code]), int(bounds[code + 1])
            cols = FIELDS[name]
            if hi == lo or not cols:
                continue
            block = flat[starts[lo:hi, None] + np.arange(len(cols))]
            for j, col in enumerate(cols):
                if col not in filled:
                    filled[col] = np.full(n, np.nan, dtype=np.float32)
                filled[col][lo:hi] = block[:, j]
        arrays = [
            pa.DictionaryArray.from_arrays(pa.array(codes, pa.int8()), _dictionary()),
            pa.array(np.asarray(t, dtype=np.float64)[order]),
            pa.array(np.asarray(seq, dtype=np.int64)[order]),
            pa.array(text, pa.string()).take(pa.array(order)),
        ]
        for col in VALUE_FIELDS:
            arrays.append(
                pa.array(filled[col] if col in filled else np.full(n, np.nan, dtype=np.float32), type=pa.float32())
            )
        self._writer.write_batch(pa.record_batch(arrays, schema=self._schema))
        self._file.flush()
        os.fsync(self._file.fileno())

    def wait(self) -> None:
        """Block until everything handed over so far is on disk."""
        done = threading.Event()
        self._queue.put(("__sync__", done))
        done.wait()

    def close(self) -> str:
        """Write what is left, end the stream, and write the checksum; returns it."""
        if self.closed:
            return sha256_of(self.path)
        self.flush()
        self._queue.put(None)
        self._thread.join()
        self._writer.close()
        self._file.close()
        self.closed = True
        if self.error is not None:
            raise OSError(f"writing {self.path} failed: {self.error}") from self.error
        return write_checksum(self.path)


@dataclass
class RecordedTrial:
    """A trial file loaded into numpy: ``channels[name]`` maps ``t``, ``seq`` and each value column to arrays."""

    path: Path
    metadata: dict[str, Any]
    channels: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    texts: dict[str, list[tuple[float, str]]] = field(default_factory=dict)
    complete: bool = True
    batches: int = 0

    def counts(self) -> dict[str, int]:
        out = {name: int(cols["t"].size) for name, cols in self.channels.items()}
        out.update({name: len(rows) for name, rows in self.texts.items()})
        return out

    def to_pandas(self, channel: str) -> Any:
        """One channel as a pandas DataFrame (needs pandas)."""
        import pandas as pd

        return pd.DataFrame(self.channels[channel])


def load_trial(path: str | Path) -> RecordedTrial:
    """Load a trial file, complete or cut short by a crash (up to its last whole batch)."""
    path = Path(path)
    tables: list[pa.RecordBatch] = []
    complete = True
    with open(path, "rb") as handle:
        reader = pa.ipc.open_stream(handle)
        meta = reader.schema.metadata or {}
        while True:
            try:
                tables.append(reader.read_next_batch())
            except StopIteration:
                break
            except (pa.ArrowInvalid, OSError, EOFError):
                complete = False
                break
    metadata = json.loads(meta.get(b"comanip.trial", b"{}"))
    layouts: dict[str, list[str]] = json.loads(meta.get(b"comanip.channels", b"{}"))
    out = RecordedTrial(path=path, metadata=metadata, complete=complete, batches=len(tables))
    if not tables:
        return out
    table = pa.Table.from_batches(tables)  # columns are joined only where read
    if table.num_rows == 0:
        return out
    # Arrow-native: the channel names as dictionary codes, and each channel's rows found by them
    # (no Python object per row: ~4x less CPU than decoding every row's list).
    channel = table.column("channel")
    encoded = (channel if pa.types.is_dictionary(channel.type) else pc.dictionary_encode(channel)).combine_chunks()
    codes = encoded.indices.to_numpy(zero_copy_only=False)
    names = encoded.dictionary.to_pylist()
    t = table.column("t").to_numpy()
    seq = table.column("seq").to_numpy()
    legacy = "values" in table.schema.names  # format 1: a list<float64> of values per row
    if legacy:
        values = pa.concat_arrays(table.column("values").chunks)
        offsets = values.offsets.to_numpy()
        flat = values.values.to_numpy(zero_copy_only=False)
    else:
        fields: dict[str, list[str]] = json.loads(meta.get(b"comanip.fields", b"{}"))
        decoded: dict[str, np.ndarray] = {}

        def column(name: str) -> np.ndarray:
            # float32 as stored (a channel's own rows are never missing; the writer fills the
            # other rows with NaN, so there is no null to handle)
            if name not in decoded:
                decoded[name] = table.column(name).to_numpy()
            return decoded[name]

    first = {int(code): int(np.argmax(codes == code)) for code in np.unique(codes)}
    for code in sorted(first, key=first.__getitem__):  # channels in the order they first appear
        name = names[code]
        idx = np.nonzero(codes == code)[0]
        columns = layouts.get(name, [])
        if columns:
            cols: dict[str, np.ndarray] = {"t": t[idx], "seq": seq[idx]}
            if legacy:
                lengths = offsets[idx + 1] - offsets[idx]
                if np.any(lengths != len(columns)):
                    raise ValueError(
                        f"{path}: channel {name!r} has rows of {sorted(set(lengths.tolist()))} values, its layout "
                        f"{len(columns)}"
                    )
                block = flat[offsets[idx][:, None] + np.arange(len(columns))]
                for j, col in enumerate(columns):
                    cols[col] = block[:, j]
            else:
                for col, stored in zip(columns, fields.get(name, [unit_name(c) for c in columns]), strict=True):
                    cols[col] = column(stored)[idx].astype(np.float64)
            if name == "joint_cmd" and "baxter_mode" not in cols:
                cols["baxter_mode"] = cols["seq"].astype(np.float64)  # before 2026-12-24 the mode was the seq
            out.channels[name] = cols
        else:
            text = table.column("text").take(pa.array(idx)).to_pylist()
            out.texts[name] = [(float(t[i]), str(x)) for i, x in zip(idx, text, strict=True)]
    return out
