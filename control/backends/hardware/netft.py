"""ATI Net F/T over RDT (UDP port 49152), as ATI's Net F/T manual describes it.

Request (8 bytes, big-endian ``>HHI``): header 0x1234, command, sample count (0 = until told to
stop). Commands: 0x0000 stop streaming, 0x0002 start high-speed real-time streaming, 0x0042 set
the box's software bias. Each record (36 bytes, ``>IIIiiiiii``): RDT sequence, F/T sequence,
status word, then Fx, Fy, Fz, Tx, Ty, Tz in counts; a datagram may carry several records (RDT
buffering). Counts per force and per torque and their units come from the box's active
calibration configuration (``setcfgsel`` in ``/netftapi2.xml``, then ``/netftapi2.xml?index=N``:
``cfgcpf``, ``cfgcpt``, ``scfgfu``, ``scfgtu``), or from the configuration.

What the driver guarantees: every record is timestamped on arrival with the caller's clock. RDT
sequence numbers are uint32 that wrap and restart at 1 on each stream (ATI's manual; the ROS
``netft_rdt_driver`` compares them modulo 2^32): a forward gap (mod 2^32) counts as lost records,
a repeated sequence or one at most ``REORDER_WINDOW`` behind as out of order (dropped, never
passed on), and one further behind (or a jump forward of more than ``MAX_GAP``) as a new stream,
as after a start request or from a box that restarted its stream (counted in ``restarts``). A start
request that brings no data is sent again, ``start_attempts`` times in all (the ROS driver tries 10
times), before the box is reported unreachable. A datagram whose size is not a multiple of 36 bytes
is counted and dropped; a non-zero status word is counted and surfaced and its record is not passed
on as fresh. When the box stops answering, the newest sample simply grows old, and the safety
layer's stale-data rule stops the robot. :meth:`NetFTDriver.bias` sets the box's software bias and
waits for a biased sample.
"""

from __future__ import annotations

import contextlib
import socket
import struct
import threading
import time
import urllib.error
import urllib.request
import xml.etree.ElementTree as ET
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from control.backends.hardware.udp import Receiver, rate_hz
from control.errors import ComanipError
from control.types import WrenchSample

RDT_PORT = 49152
RDT_HEADER = 0x1234
CMD_STOP = 0x0000
CMD_START_REALTIME = 0x0002
CMD_SET_SOFTWARE_BIAS = 0x0042
REQUEST = struct.Struct(">HHI")
SEQ_MODULUS = 2**32
# A record at most this many behind the last is a reordered datagram (dropped); further behind,
# the box began a new stream (at 1).
REORDER_WINDOW = 32
# A forward jump larger than this (minutes of samples at 7 kHz) is a new stream, not lost records.
MAX_GAP = 1_000_000
RECORD = struct.Struct(">IIIiiiiii")
# SI value of one unit, for the unit names the box reports in scfgfu / scfgtu.
FORCE_UNITS = {
    "N": 1.0,
    "kN": 1000.0,
    "lbf": 4.4482216152605,
    "klbf": 4448.2216152605,
    "kgf": 9.80665,
    "gf": 0.00980665,
}
TORQUE_UNITS = {
    "N-m": 1.0,
    "Nm": 1.0,
    "N-mm": 0.001,
    "kN-m": 1000.0,
    "lbf-in": 0.1129848290276167,
    "lbf-ft": 1.3558179483314004,
    "kgf-cm": 0.0980665,
    "gf-cm": 0.0000980665,
}


class DeviceError(ComanipError):
    """A device that cannot be used (unreachable, misconfigured, an unexpected answer)."""


@dataclass(frozen=True)
class NetFTCalibration:
    counts_per_force: float
    counts_per_torque: float
    force_unit: str = "N"
    torque_unit: str = "N-m"

    def __post_init__(self) -> None:
        if not self.counts_per_force > 0 or not self.counts_per_torque > 0:
            raise DeviceError(
                f"counts per force and torque must be positive, got {self.counts_per_force} and "
                f"{self.counts_per_torque}"
            )
        if self.force_unit not in FORCE_UNITS:
            raise DeviceError(f"unknown force unit {self.force_unit!r}; known: {', '.join(FORCE_UNITS)}")
        if self.torque_unit not in TORQUE_UNITS:
            raise DeviceError(f"unknown torque unit {self.torque_unit!r}; known: {', '.join(TORQUE_UNITS)}")

    @property
    def newton_per_count(self) -> float:
        return FORCE_UNITS[self.force_unit] / self.counts_per_force

    @property
    def newton_metre_per_count(self) -> float:
        return TORQUE_UNITS[self.torque_unit] / self.counts_per_torque


def parse_calibration_xml(text: str | bytes) -> NetFTCalibration:
    """The active calibration from ``netftapi2.xml``; a missing or bad field is named."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise DeviceError(f"netftapi2.xml is not XML: {exc}") from None
    found = {el.tag.rsplit("}", 1)[-1].lower(): (el.text or "").strip() for el in root.iter()}
    missing = [k for k in ("cfgcpf", "cfgcpt") if not found.get(k)]
    if missing:
        raise DeviceError(f"netftapi2.xml lacks {', '.join(missing)} (counts per force / torque)")
    try:
        cpf, cpt = float(found["cfgcpf"]), float(found["cfgcpt"])
    except ValueError:
        raise DeviceError(
            f"netftapi2.xml: counts per force/torque are not numbers ({found['cfgcpf']!r}, {found['cfgcpt']!r})"
        ) from None
    return NetFTCalibration(cpf, cpt, found.get("scfgfu") or "N", found.get("scfgtu") or "N-m")


def active_configuration(text: str | bytes) -> int | None:
    """``setcfgsel`` of ``netftapi2.xml``: the index of the box's active calibration
    configuration (None where the file does not say)."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise DeviceError(f"netftapi2.xml is not XML: {exc}") from None
    for el in root.iter():
        if el.tag.rsplit("}", 1)[-1].lower() == "setcfgsel":
            try:
                return int((el.text or "").strip())
            except ValueError:
                raise DeviceError(f"netftapi2.xml: setcfgsel is not an index ({el.text!r})") from None
    return None


def fetch_calibration(host: str, http_port: int = 80, timeout_s: float = 2.0) -> NetFTCalibration:
    """The counts per unit of the box's *active* configuration, as ATI's own demo reads them:
    ``setcfgsel`` from ``netftapi2.xml``, then that configuration's ``netftapi2.xml?index=N``
    (the unindexed file may describe another configuration: one in lbf read as N is 4.45x off)."""
    url = f"http://{host}:{http_port}/netftapi2.xml"
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as response:
            text = response.read()
        index = active_configuration(text)
        if index is None:
            return parse_calibration_xml(text)
        url = f"{url}?index={index}"
        with urllib.request.urlopen(url, timeout=timeout_s) as response:
            return parse_calibration_xml(response.read())
    except (urllib.error.URLError, OSError, TimeoutError) as exc:
        raise DeviceError(
            f"cannot read the calibration from {url}: {exc}; set counts_per_force/counts_per_torque in the "
            "configuration instead"
        ) from None


@dataclass
class NetFTStats:
    received: int = 0
    lost: int = 0
    out_of_order: int = 0
    malformed: int = 0
    status_errors: int = 0
    restarts: int = 0
    start_requests: int = 0
    biases: int = 0
    last_status: int = 0
    datagrams: int = 0
    first_t: float | None = None
    last_t: float | None = None

    def rate_hz(self) -> float:
        return rate_hz(self.received, self.first_t, self.last_t)

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "rate_hz": self.rate_hz(), "last_status_hex": f"0x{self.last_status:08x}"}


@dataclass
class NetFTDriver:
    """One Net F/T box, streaming on its own receive thread.

    Args:
        name: the sensor's name in observations (``left``, ``right``).
        host, port: the box's address (RDT on UDP 49152).
        calibration: counts and units; ``None`` reads them from the box over HTTP.
        clock: the backend's clock (seconds); samples are stamped with it on arrival.
    """

    name: str
    host: str
    port: int = RDT_PORT
    calibration: NetFTCalibration | None = None
    http_port: int = 80
    clock: Callable[[], float] = time.monotonic
    start_attempts: int = 10
    start_wait_s: float = 0.1
    stats: NetFTStats = field(default_factory=NetFTStats)

    def __post_init__(self) -> None:
        self._sock: socket.socket | None = None
        self._receiver: Receiver | None = None
        self._lock = threading.Lock()
        self._latest: WrenchSample | None = None
        self._last_seq: int | None = None
        self._history: deque[WrenchSample] = deque(maxlen=100_000)

    def start(self) -> None:
        if self.calibration is None:
            self.calibration = fetch_calibration(self.host, self.http_port)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("", 0))
        sock.settimeout(0.1)
        sock.connect((self.host, self.port))
        self._sock = sock
        self._receiver = Receiver(sock, self.feed, self.clock, f"netft-{self.name}")
        for _ in range(max(1, self.start_attempts)):
            before = self.stats.received + self.stats.status_errors
            with self._lock:
                self._last_seq = None  # a start request begins a new stream at sequence 1
            self.stats.start_requests += 1
            self._request(CMD_START_REALTIME)
            deadline = time.monotonic() + self.start_wait_s
            while time.monotonic() < deadline:
                if self.stats.received + self.stats.status_errors > before:
                    return
                time.sleep(0.002)
        self.stop()
        raise DeviceError(
            f"Net F/T {self.name!r} at {self.host}:{self.port} sent no data after {self.start_attempts} start requests"
        )

    def _request(self, command: int, count: int = 0) -> None:
        if self._sock is None:
            raise DeviceError(f"Net F/T {self.name!r} is not started")
        try:
            self._sock.send(REQUEST.pack(RDT_HEADER, command, count))
        except OSError as exc:
            raise DeviceError(f"Net F/T {self.name!r} at {self.host}:{self.port}: {exc}") from None

    def bias(self, timeout_s: float = 0.5) -> None:
        """Zero the box's output at the current load (its software bias), then wait until two
        samples newer than the request have arrived so that what follows is biased.

        Raises:
            DeviceError: the box sent nothing within ``timeout_s``.
        """
        received = self.stats.received
        self._request(CMD_SET_SOFTWARE_BIAS)
        self.stats.biases += 1
        deadline = time.monotonic() + timeout_s
        while self.stats.received < received + 2:
            if time.monotonic() > deadline:
                raise DeviceError(f"Net F/T {self.name!r} sent no sample within {timeout_s} s of its bias request")
            time.sleep(0.002)
        with self._lock:
            self._history.clear()

    def stop(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(DeviceError):
                self._request(CMD_STOP)
        if self._receiver is not None:
            self._receiver.stop()
            self._receiver = None
        self._sock = None

    def latest(self) -> WrenchSample | None:
        with self._lock:
            return self._latest

    def stats_json(self) -> dict[str, Any]:
        return self.stats.to_json()

    def drain(self) -> list[WrenchSample]:
        """Every sample received since the last call (the newest 100,000 at most)."""
        with self._lock:
            out = list(self._history)
            self._history.clear()
        return out

    def feed(self, data: bytes, t: float) -> None:
        """Parse one datagram received at ``t`` (the receive thread calls this)."""
        stats = self.stats
        stats.datagrams += 1
        if not data or len(data) % RECORD.size:
            stats.malformed += 1
            return
        cal = self.calibration
        assert cal is not None
        for offset in range(0, len(data), RECORD.size):
            rdt_seq, _ft_seq, status, *counts = RECORD.unpack_from(data, offset)
            last = self._last_seq
            if last is not None:
                ahead = (rdt_seq - last) % SEQ_MODULUS
                if 0 < ahead <= MAX_GAP:
                    stats.lost += ahead - 1  # (mod 2^32: across a wrap too)
                elif ahead == 0 or SEQ_MODULUS - ahead <= REORDER_WINDOW:
                    stats.out_of_order += 1  # repeated or reordered: never passed on
                    continue
                else:
                    stats.restarts += 1  # the box began a new stream
            self._last_seq = rdt_seq
            if status != 0:
                stats.status_errors += 1
                stats.last_status = status
                continue
            stats.received += 1
            stats.first_t = t if stats.first_t is None else stats.first_t
            stats.last_t = t
            c = np.asarray(counts, dtype=float)
            sample = WrenchSample(
                t=t, force_n=c[:3] * cal.newton_per_count, torque_nm=c[3:] * cal.newton_metre_per_count, seq=rdt_seq
            )
            with self._lock:
                self._latest = sample
                self._history.append(sample)


def read_samples(
    host: str,
    port: int,
    samples: int,
    *,
    calibration: NetFTCalibration | None = None,
    http_port: int = 80,
    timeout_s: float = 5.0,
) -> dict[str, Any]:
    """``comanip hardware netft``: ``samples`` records from one box, with the sequence statistics."""
    driver = NetFTDriver("netft", host, port, calibration=calibration, http_port=http_port)
    got: list[WrenchSample] = []
    driver.start()
    try:
        deadline = time.monotonic() + timeout_s
        while len(got) < samples and time.monotonic() < deadline:
            got += driver.drain()
            time.sleep(0.002)
    finally:
        driver.stop()
    got = got[:samples]
    assert driver.calibration is not None
    return {
        "host": host,
        "port": port,
        "calibration": asdict(driver.calibration),
        "requested": samples,
        "samples": [
            {"t": s.t, "seq": s.seq, "force_n": s.force_n.round(6).tolist(), "torque_nm": s.torque_nm.round(6).tolist()}
            for s in got
        ],
        "stats": driver.stats.to_json(),
        "timed_out": len(got) < samples,
    }
