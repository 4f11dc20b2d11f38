"""The safety monitor: the robot stops even when the control process dies or stalls.

The hardware backend starts it as its own process (``comanip safety-monitor``), with its own
rosbridge connection, before anything is commanded, and a hardware trial does not start without
it. While a trial commands the robot, the control process sends it a heartbeat after every
command (a UDP datagram on loopback, stamped with the sender's ``CLOCK_MONOTONIC``). When the
heartbeat is silent for longer than ``silence_s`` (30 ms by default: 15 ticks of the 500 Hz
loop), when the control process dies (the monitor is re-parented), or when the control process
asks it to (its own hold could not be sent), the monitor commands both arms to position hold at
the newest angles it has seen (or, without fresh angles, leaves them to Baxter's command timeout)
and a zero twist to the base, at ``rate_hz``, for at least ``hold_s`` (1 s). A control process
that comes back after a stall learns of it from the monitor's reply to its next heartbeat, and
its trial ends with the reason.

What it cannot do: send anything while rosbridge itself is down (then the base's own command
watchdog and Baxter's joint command timeout stop the robot: what the lab must provide,
docs/safety.md), or run while the whole machine is frozen.

Messages (ASCII datagrams, control process -> monitor): ``ping`` (answered ``ready C STATE``,
C = 1 when its rosbridge link is up), ``arm PID T`` (the first heartbeat of a trial), ``hb T``,
``disarm``, ``stop REASON``. The monitor answers a heartbeat only once it has stopped the robot:
``fired REASON``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from control.backends.hardware.netft import DeviceError
from control.errors import ConfigError

STATES = ("idle", "armed", "firing", "fired")
# Joint angles older than this are no place to hold (the arm is left to Baxter's own timeout).
HOLD_ANGLES_MAX_AGE_S = 0.5
RECONNECT_EVERY_S = 0.5


@dataclass(frozen=True)
class SafetyMonitorConfig:
    """``[hardware.safety_monitor]``: ``silence_s`` of heartbeat silence stops the robot, which
    is then commanded to hold for ``hold_s`` at ``rate_hz``; ``required`` (default true): a
    hardware trial does not start without a running monitor."""

    required: bool = True
    silence_s: float = 0.03
    hold_s: float = 1.0
    rate_hz: float = 100.0
    ready_timeout_s: float = 10.0

    def __post_init__(self) -> None:
        if not 0.004 <= self.silence_s <= 0.5:
            raise ConfigError(f"hardware.safety_monitor.silence_s must be within 0.004-0.5 s, got {self.silence_s}")
        if not 1.0 <= self.hold_s <= 60.0:
            raise ConfigError(
                "hardware.safety_monitor.hold_s must be within 1-60 s (at least a second of zero twist), got "
                f"{self.hold_s}"
            )
        if not 20.0 <= self.rate_hz <= 500.0:
            raise ConfigError(f"hardware.safety_monitor.rate_hz must be within 20-500 Hz, got {self.rate_hz}")
        if not self.ready_timeout_s > 0:
            raise ConfigError(f"hardware.safety_monitor.ready_timeout_s must be > 0, got {self.ready_timeout_s}")


class MonitorCore:
    """The monitor's decisions on the heartbeat's own timestamps (no process, no network):
    ``idle`` (no trial), ``armed`` (a trial's heartbeat is watched), ``firing`` (the robot is
    being stopped, for ``hold_s``), ``fired`` (stopped; latched until the next ``arm`` or a
    ``disarm``)."""

    def __init__(self, config: SafetyMonitorConfig) -> None:
        self.config = config
        self.state = "idle"
        self.last_beat = -math.inf
        self.pid: int | None = None
        self.fired_at: float | None = None
        self.reason: str | None = None
        self.fires = 0

    def arm(self, pid: int, stamp: float) -> None:
        if self.state == "firing":
            return  # the hold runs its course first
        self.state, self.pid, self.last_beat, self.reason = "armed", pid, stamp, None

    def beat(self, stamp: float) -> None:
        if self.state == "armed":
            self.last_beat = max(self.last_beat, stamp)

    def disarm(self) -> None:
        if self.state != "firing":
            self.state = "idle"

    def fire(self, now: float, reason: str) -> None:
        if self.state == "firing":
            return
        self.state, self.fired_at, self.reason = "firing", now, reason
        self.fires += 1

    def poll(self, now: float, *, worker_alive: bool = True) -> bool:
        """Judge the heartbeat at ``now``; whether the robot is to be commanded to stop now."""
        if self.state == "armed":
            if not worker_alive:
                self.fire(now, "the control process died")
            elif now - self.last_beat > self.config.silence_s:
                self.fire(
                    now,
                    f"the control loop was silent for {1000 * (now - self.last_beat):.0f} ms (limit "
                    f"{1000 * self.config.silence_s:.0f} ms)",
                )
        if self.state == "firing":
            assert self.fired_at is not None
            if now - self.fired_at < self.config.hold_s:
                return True
            self.state = "fired"
        return False


class SafetyMonitor:
    """The monitor process: a UDP socket for the heartbeat, its own rosbridge link (``robot``, a
    :class:`~control.backends.hardware.ros.BaxterBase`), and :class:`MonitorCore`."""

    def __init__(
        self,
        robot: Any,
        config: SafetyMonitorConfig,
        *,
        address: tuple[str, int] = ("127.0.0.1", 0),
        parent_pid: int | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.robot = robot
        self.config = config
        self.core = MonitorCore(config)
        self.clock = clock
        self.parent_pid = parent_pid
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(address)
        self.sock.setblocking(False)
        self.address: tuple[str, int] = self.sock.getsockname()
        self.peer: Any = None
        self.hold_q: list[float] | None = None
        self._last_command = -math.inf
        self._last_reconnect = -math.inf
        self.commands = 0
        self.stopping = False

    # -- the robot ---------------------------------------------------------------------------
    def connect(self) -> None:
        self.robot.start(set_timeout=False)

    def connected(self) -> bool:
        return bool(self.robot.client.connected)

    def _reconnect(self, now: float) -> None:
        if self.connected() or now - self._last_reconnect < RECONNECT_EVERY_S:
            return
        self._last_reconnect = now
        with contextlib.suppress(Exception):
            self.robot.client.close()
        self.robot.client = type(self.robot.client)(self.robot.url)  # a fresh link: no doubled subscriptions
        with contextlib.suppress(DeviceError):
            self.robot.start(set_timeout=False)

    def _hold_angles(self, now: float) -> list[float] | None:
        t, rows, _ = self.robot.arm_state()
        if t is None or rows is None or now - t > HOLD_ANGLES_MAX_AGE_S:
            return None
        q = [float(r[0]) for r in rows]
        return q if all(math.isfinite(v) for v in q) else None

    def _command_stop(self, now: float) -> None:
        if now - self._last_command < 1.0 / self.config.rate_hz:
            return
        self._last_command = now
        with contextlib.suppress(DeviceError):
            self.robot.command_twist(0.0, 0.0, 0.0)
            self.commands += 1
        if self.hold_q is not None:
            with contextlib.suppress(DeviceError):
                self.robot.hold_position(self.hold_q)

    # -- the heartbeat ---------------------------------------------------------------------------
    def _reply(self, text: str, peer: Any) -> None:
        with contextlib.suppress(OSError):
            self.sock.sendto(text.encode(), peer)

    def handle(self, data: bytes, peer: Any, now: float) -> None:
        text = data.decode(errors="replace")
        op, _, rest = text.partition(" ")
        parts = text.split(" ")
        core = self.core
        if op == "ping":
            self._reply(f"ready {int(self.connected())} {core.state}", peer)
            return
        if op in ("arm", "hb"):
            self.peer = peer
            try:
                stamp = float(parts[2] if op == "arm" else parts[1])
                if op == "arm":
                    core.arm(int(parts[1]), stamp)
                else:
                    core.beat(stamp)
            except (IndexError, ValueError):
                return
            if core.state in ("firing", "fired"):
                self._reply(f"fired {core.reason}", peer)
        elif op == "disarm":
            core.disarm()
        elif op == "stop":
            core.fire(now, rest or "the control process asked")
            if core.state == "firing":
                self.hold_q = self._hold_angles(now)

    def _parent_alive(self) -> bool:
        return self.parent_pid is None or os.getppid() == self.parent_pid

    def step(self, now: float) -> None:
        """Every queued datagram, then the decision (a starved monitor judges the heartbeat by its
        senders' stamps, so its own lateness is not taken for the loop's silence)."""
        while True:
            try:
                data, peer = self.sock.recvfrom(512)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            self.handle(data, peer, now)
        was = self.core.state
        stopping = self.core.poll(now, worker_alive=self._parent_alive())
        if was != "firing" and self.core.state == "firing":
            self.hold_q = self._hold_angles(now)
            if self.peer is not None:  # waiting in its socket for a control process that comes back
                self._reply(f"fired {self.core.reason}", self.peer)
        if stopping:
            self._command_stop(now)
        if not self.connected():
            self._reconnect(now)

    def serve(self) -> None:
        """Until SIGTERM/SIGINT/SIGHUP, or until the process that started it is gone and no hold
        is under way."""
        while not self.stopping:
            now = self.clock()
            self.step(now)
            if not self._parent_alive() and self.core.state in ("idle", "fired"):
                break
            wait = 0.002 if self.core.state in ("armed", "firing") else 0.02
            with contextlib.suppress(OSError, ValueError):
                select.select([self.sock], [], [], wait)
        if self.core.state in ("armed", "firing"):
            # Told to stop mid-trial: the robot stops first.
            self.core.fire(self.clock(), "the safety monitor was stopped")
            self.hold_q = self._hold_angles(self.clock())
            self._last_command = -math.inf
            self._command_stop(self.clock())
        with contextlib.suppress(Exception):
            self.robot.client.flush()
        with contextlib.suppress(Exception):
            self.robot.client.close()
        self.sock.close()


class MonitorLink:
    """The control process's side: the heartbeat and the monitor's answers."""

    def __init__(
        self,
        address: tuple[str, int],
        process: subprocess.Popen[str] | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.address = address
        self.process = process
        self.clock = clock  # the heartbeat's stamps: CLOCK_MONOTONIC, which the monitor's clock shares
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect(address)
        self.sock.setblocking(False)
        self.armed = False
        self._checks = 0
        self.fired: str | None = None

    def _send(self, text: str) -> None:
        with contextlib.suppress(OSError):
            self.sock.send(text.encode())

    def ready(self, timeout_s: float = 2.0) -> str:
        """The monitor's state once it answers with its rosbridge link up and is not holding the
        robot (a stop it is making runs its ``hold_s`` first).

        Raises:
            DeviceError: no answer, its rosbridge link down, or still holding, within ``timeout_s``.
        """
        self._drain()
        deadline = time.monotonic() + timeout_s
        answer = None
        while time.monotonic() < deadline:
            self._alive()
            self._send("ping")
            ready, _, _ = select.select([self.sock], [], [], 0.05)
            if not ready:
                continue
            with contextlib.suppress(OSError):
                answer = self.sock.recv(512).decode(errors="replace").split()
            if answer and answer[0] == "ready" and answer[1:2] == ["1"]:
                state = answer[2] if len(answer) > 2 else "idle"
                if state != "firing":
                    return state
                time.sleep(0.05)
        up = bool(answer) and answer is not None and answer[0] == "ready" and answer[1:2] == ["1"]
        detail = (
            "it is still holding the robot after a stop"
            if up
            else "its rosbridge link is down"
            if answer
            else "it did not answer"
        )
        raise DeviceError(f"the safety monitor is not ready ({detail}): a hardware trial does not start without it")

    def _drain(self) -> list[str]:
        out = []
        while True:
            try:
                out.append(self.sock.recv(512).decode(errors="replace"))
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:
                return out

    def _alive(self) -> None:
        if self.process is not None and self.process.poll() is not None:
            raise DeviceError(f"the safety monitor exited (code {self.process.returncode}): the robot is not watched")

    def beat(self) -> None:
        """After each command of a trial (the first one arms the monitor)."""
        stamp = self.clock()
        if self.armed:
            self._send(f"hb {stamp!r}")
        else:
            self.armed = True
            self.fired = None
            self._send(f"arm {os.getpid()} {stamp!r}")

    def check(self) -> None:
        """Raise when the monitor stopped the robot or died (every tick; its process is polled
        every 50th)."""
        for text in self._drain():
            if text.startswith("fired"):
                self.fired = text[6:] or "no reason given"
        if self.fired is not None and self.armed:
            raise DeviceError(f"the safety monitor stopped the robot: {self.fired}")
        self._checks += 1
        if self._checks % 50 == 0:
            self._alive()

    def disarm(self) -> None:
        if self.armed:
            self._send("disarm")
        self.armed = False

    def request_stop(self, reason: str) -> None:
        """The control process could not stop the robot itself: the monitor does."""
        self._send(f"stop {reason}")

    def close(self, timeout_s: float = 3.0) -> None:
        self.disarm()
        self.sock.close()
        proc = self.process
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def spawn(ros: dict[str, Any], config: SafetyMonitorConfig) -> MonitorLink:
    """Start ``comanip safety-monitor`` for this process's robot and wait until it is ready.

    It runs in its own session, so that a Ctrl-C at the terminal, which stops the control
    process, does not stop its monitor at the same moment.

    Raises:
        DeviceError: it did not come up (its error is quoted).
    """
    args = [
        sys.executable,
        "-m",
        "control.backends.hardware.safety_monitor",
        "--url",
        str(ros["url"]),
        "--base-topic",
        str(ros.get("base_topic", "/cmd_vel")),
    ]
    args += [
        "--silence-s",
        repr(config.silence_s),
        "--hold-s",
        repr(config.hold_s),
        "--rate-hz",
        repr(config.rate_hz),
        "--parent-pid",
        str(os.getpid()),
    ]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], config.ready_timeout_s)
    line = proc.stdout.readline() if ready else ""
    if not line:
        proc.kill()
        _, err = proc.communicate(timeout=5)
        raise DeviceError(f"the safety monitor did not start: {(err or '').strip().splitlines()[-1:] or 'no answer'}")
    info = json.loads(line)
    link = MonitorLink((info["address"][0], int(info["address"][1])), proc)
    try:
        link.ready(config.ready_timeout_s)
    except DeviceError:
        link.close()
        raise
    return link


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="comanip safety-monitor", description=__doc__.split("\n\n")[0] if __doc__ else None
    )
    add_arguments(parser)
    args = parser.parse_args(argv)
    if args.config:
        raise ConfigError("--config: use `comanip safety-monitor --config FILE` (this entry point takes --url)")
    return run(args)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        default=None,
        help="hardware TOML: its [hardware.ros] and [hardware.safety_monitor] (comanip safety-monitor only)",
    )
    parser.add_argument("--url", default=None, help="rosbridge (ws://host:9090), instead of --config")
    parser.add_argument("--base-topic", default="/cmd_vel", help="with --url: the base's geometry_msgs/Twist topic")
    parser.add_argument(
        "--silence-s", type=float, default=None, help="heartbeat silence that stops the robot (default 0.03 s)"
    )
    parser.add_argument(
        "--hold-s",
        type=float,
        default=None,
        help="how long it then commands hold and a zero twist (default 1 s, at least 1)",
    )
    parser.add_argument(
        "--rate-hz", type=float, default=None, help="how often it sends them meanwhile (default 100 Hz)"
    )
    parser.add_argument("--listen", default="127.0.0.1:0", help="HOST:PORT for the heartbeat (0: a free port)")
    parser.add_argument(
        "--parent-pid", type=int, default=None, help="stop the robot, then exit, when this parent process is gone"
    )


def run(args: argparse.Namespace, ros: dict[str, Any] | None = None, config: SafetyMonitorConfig | None = None) -> int:
    """Serve until stopped; ``ros`` and ``config``: a hardware TOML's (``comanip safety-monitor
    --config``), else ``--url`` and the defaults."""
    from control.backends.hardware.ros import BaxterBase

    if ros is None:
        if not args.url:
            raise ConfigError("safety-monitor: give --config (a hardware TOML) or --url")
        ros = {"url": args.url, "base_topic": args.base_topic}
    config = config or SafetyMonitorConfig()
    config = dataclasses.replace(
        config,
        silence_s=config.silence_s if args.silence_s is None else float(args.silence_s),
        hold_s=config.hold_s if args.hold_s is None else float(args.hold_s),
        rate_hz=config.rate_hz if args.rate_hz is None else float(args.rate_hz),
    )
    host, _, port = str(args.listen).rpartition(":")
    robot = BaxterBase(url=ros["url"], base_topic=ros.get("base_topic", "/cmd_vel"))
    monitor = SafetyMonitor(robot, config, address=(host or "127.0.0.1", int(port or 0)), parent_pid=args.parent_pid)

    def stop(*_: Any) -> None:
        monitor.stopping = True

    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, stop)
    try:
        monitor.connect()
    except DeviceError as exc:
        print(f"comanip safety-monitor: {exc}", file=sys.stderr, flush=True)
        return 2
    print(
        json.dumps(
            {
                "address": list(monitor.address),
                "pid": os.getpid(),
                "rosbridge": ros["url"],
                "silence_s": config.silence_s,
                "hold_s": config.hold_s,
            }
        ),
        flush=True,
    )
    monitor.serve()
    return 0


if __name__ == "__main__":
    sys.exit(main())
