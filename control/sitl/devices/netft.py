"""An ATI Net F/T box: RDT over UDP and its ``netftapi2.xml`` over HTTP.

RDT: start ``0x0002``, stop ``0x0000``, software bias ``0x0042``; 36-byte records ``>IIIiiiiii``
(RDT sequence, F/T sequence, status, six counts); a new stream starts at sequence 1 on every start
request; the sequences are uint32 and wrap. ``netftapi2.xml`` describes the calibration of a
configuration (counts per unit, units); ``?index=N`` configuration N; ``setcfgsel`` names the
active one, whose counts the stream is in.
"""

from __future__ import annotations

import contextlib
import struct
import threading
from collections.abc import Sequence
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import numpy as np

from control.backends.hardware.netft import (
    CMD_SET_SOFTWARE_BIAS,
    CMD_START_REALTIME,
    CMD_STOP,
    RDT_HEADER,
    RECORD,
    REQUEST,
    SEQ_MODULUS,
)
from control.sitl.devices.base import LOOPBACK, OnItsOwnClock, Streamer, udp_socket

NETFT_XML = (
    '<?xml version="1.0" encoding="utf-8"?>\n'
    "<netft><prodname>SITL Net F/T ({name})</prodname>{sel}<cfgcpf>{cpf}</cfgcpf><cfgcpt>{cpt}</cfgcpt>"
    "<scfgfu>{fu}</scfgfu><scfgtu>{tu}</scfgtu><comrdtrate>{rate}</comrdtrate></netft>"
)
STATUS_FAULT = 0x80000000  # the status word's "a fault" bit

# One calibration configuration: counts per force unit, counts per torque unit, the units.
Configuration = tuple[float, float, str, str]


class NetFTBox:
    """One Net F/T box. ``publish(wrench)`` sends one record to the streaming client.

    ``configurations`` are the box's calibrations with ``active`` selected (``setcfgsel``); the
    unindexed ``netftapi2.xml`` describes configuration 0, as a box can. ``rng`` gives the box the
    unbiased zero offset of a real gauge (a few newtons, as a Mini45's); without one it reads 0.

    Faults, by the RDT sequence number of the record they touch: ``drop`` (never sent), ``swap``
    (sent after the next one), ``bad_status`` (the fault bit in the status word), ``garbage_after``
    (a malformed datagram follows the record); ``silent`` sends nothing, ``ignore_starts`` lets
    that many start requests go unanswered."""

    def __init__(
        self,
        name: str = "netft",
        *,
        rng: np.random.Generator | None = None,
        rate_hz: float = 1000.0,
        cpf: float = 1_000_000.0,
        cpt: float = 1_000_000.0,
        force_unit: str = "N",
        torque_unit: str = "N-m",
        configurations: Sequence[Configuration] | None = None,
        active: int = 0,
    ) -> None:
        self.name = name
        configs = list(configurations) if configurations is not None else [(cpf, cpt, force_unit, torque_unit)]
        self.cpf, self.cpt = configs[active][:2]
        self.sock = udp_socket()
        self.port = self.sock.getsockname()[1]
        self.client: tuple[str, int] | None = None
        self.seq = 0
        self.ft_seq = 0
        zero = np.zeros(6) if rng is None else np.concatenate([rng.normal(0.0, 4.0, 3), rng.normal(0.0, 0.08, 3)])
        # (Plain floats: a record is six numbers, 1000 times a second per box.)
        self.zero_offset: list[float] = zero.tolist()
        self.bias = [0.0] * 6
        self.last_raw = [0.0] * 6
        self.lock = threading.Lock()
        self.silent = False
        self.ignore_starts = 0
        self.next_stream_seq = 0  # the sequence before a new stream's first record (0: it starts at 1)
        self.drop: set[int] = set()
        self.swap: set[int] = set()
        self.bad_status: set[int] = set()
        self.garbage_after: set[int] = set()
        self._held: bytes | None = None  # a swapped record, sent after the next
        self.sent = 0
        self.commands: list[int] = []  # every RDT command received, in order
        self.requests: dict[str, int] = {"start": 0, "stop": 0, "bias": 0, "ignored": 0}
        self.pages_read: list[str] = []
        self.running = True
        sel = f"<setcfgsel>{active}</setcfgsel>"

        def page(k: int) -> bytes:
            c_f, c_t, fu, tu = configs[k]
            return NETFT_XML.format(
                name=name, sel=sel, cpf=_count_text(c_f), cpt=_count_text(c_t), fu=fu, tu=tu, rate=int(rate_hz)
            ).encode()

        pages = {"/netftapi2.xml": page(0)} | {f"/netftapi2.xml?index={k}": page(k) for k in range(len(configs))}
        box = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                body = pages.get(self.path)
                box.pages_read.append(self.path)
                if body is None:
                    self.send_response(404)
                    self.end_headers()
                    return
                self.send_response(200)
                self.send_header("Content-Type", "text/xml")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args: Any) -> None:
                return None

        self.http = ThreadingHTTPServer((LOOPBACK, 0), Handler)
        self.http_port = self.http.server_address[1]
        self.threads = [
            threading.Thread(target=self._commands, name=f"sitl-netft-{name}", daemon=True),
            threading.Thread(target=self.http.serve_forever, name=f"sitl-netft-http-{name}", daemon=True),
        ]
        for t in self.threads:
            t.start()

    def _commands(self) -> None:
        while self.running:
            try:
                data, addr = self.sock.recvfrom(64)
            except (TimeoutError, OSError):
                continue
            if len(data) != REQUEST.size:
                continue
            header, command, _count = REQUEST.unpack(data)
            if header != RDT_HEADER:
                continue
            with self.lock:
                self.commands.append(command)
                if command == CMD_START_REALTIME:
                    self.requests["start"] += 1
                    if self.ignore_starts > 0:
                        self.ignore_starts -= 1
                        self.requests["ignored"] += 1
                        continue
                    self.client, self.seq = addr, self.next_stream_seq  # a stream starts at sequence 1
                    self.next_stream_seq = 0
                elif command == CMD_STOP:
                    self.requests["stop"] += 1
                    self.client = None
                elif command == CMD_SET_SOFTWARE_BIAS:
                    self.requests["bias"] += 1
                    self.bias = list(self.last_raw)

    @property
    def streaming(self) -> bool:
        return self.client is not None

    def publish(self, wrench: np.ndarray | Sequence[float], status: int = 0) -> None:
        """One measured wrench (sensor frame, N and N·m) as a record to the streaming client."""
        raw = [float(w) + z for w, z in zip(wrench, self.zero_offset, strict=True)]
        with self.lock:
            self.last_raw = raw
            client = self.client
            if client is None or self.silent:
                return
            self.seq = (self.seq + 1) % SEQ_MODULUS
            self.ft_seq = (self.ft_seq + 1) % SEQ_MODULUS
            out = [r - b for r, b in zip(raw, self.bias, strict=True)]
            seq, ft_seq = self.seq, self.ft_seq
        if seq in self.drop:
            return
        cpf, cpt = self.cpf, self.cpt
        counts = [round(v * cpf) for v in out[:3]] + [round(v * cpt) for v in out[3:]]
        packet = RECORD.pack(seq, ft_seq, status | (STATUS_FAULT if seq in self.bad_status else 0), *counts)
        if seq in self.swap:
            self._held = packet
            return
        with contextlib.suppress(OSError, struct.error):
            self.sock.sendto(packet, client)
            self.sent += 1
            if self._held is not None:
                self.sock.sendto(self._held, client)
                self._held = None
            if seq in self.garbage_after:
                self.sock.sendto(b"\x12\x34garbage!", client)

    def jump_sequence(self, seq: int) -> None:
        """The next record carries ``seq + 1`` (to wrap the uint32, or to restart at 1)."""
        with self.lock:
            self.seq = seq % SEQ_MODULUS

    def stats(self) -> dict[str, Any]:
        with self.lock:
            return {
                "port": self.port,
                "streaming": self.client is not None,
                "seq": self.seq,
                "sent": self.sent,
                "silent": self.silent,
                **self.requests,
            }

    def close(self) -> None:
        self.running = False
        self.http.shutdown()
        self.http.server_close()
        self.threads[0].join(timeout=1.0)
        self.sock.close()


class FreeRunningNetFT(OnItsOwnClock, NetFTBox):
    """A box on its own clock: a constant ``wrench`` (N, N·m; settable) at ``rate_hz``."""

    def __init__(
        self, *, wrench: Sequence[float] = (1.0, -2.0, 30.0, 0.1, -0.2, 0.05), rate_hz: float = 1000.0, **box: Any
    ) -> None:
        super().__init__(rate_hz=rate_hz, **box)
        self.wrench = tuple(float(v) for v in wrench)
        self.streamer = Streamer(lambda: self.publish(self.wrench), rate_hz, name=f"netft-stream-{self.name}")


def _count_text(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else str(value)
