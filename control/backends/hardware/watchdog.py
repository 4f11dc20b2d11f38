"""The base driver's own command watchdog, measured: ``comanip hardware check --watchdog``.

When rosbridge itself is lost, nothing comanip runs can reach the base: only the base driver's
command watchdog (``cmd_vel_timeout``, ``command_timeout``) stops it. This check measures it
from the driver's odometry: a small forward twist (``probe_mps``, 5 cm/s by default) renewed
at 50 Hz for ``probe_s``, then silence; the time from the last command until the odometry reads
the base at rest is the watchdog plus the base's deceleration from the probe speed (a few
hundredths of a second at 5 cm/s). Then an explicit zero twist. The base moves about 2.5 cm:
run it with nobody at the board.

The result is written beside the hardware TOML (``FILE.watchdog.json``); a hardware trial
refuses to start while the last measurement is above ``[hardware] base_watchdog_max_s`` (0.6 s:
a 0.5 s watchdog, as common drivers have, plus the stop and one odometry period) or found no
watchdog at all.
"""

from __future__ import annotations

import contextlib
import json
import math
import threading
import time
from pathlib import Path
from typing import Any

from control.backends.hardware.netft import DeviceError
from control.backends.hardware.ros import RosbridgeClient

RENEW_S = 0.02
AT_REST_MPS = 0.005


def result_path(config_path: str | Path) -> Path:
    path = Path(config_path)
    return path.with_name(path.name + ".watchdog.json")


def load_result(config_path: str | Path | None) -> dict[str, Any] | None:
    """The last measurement for this hardware TOML, or None."""
    if config_path is None:
        return None
    path = result_path(config_path)
    try:
        out = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return out if isinstance(out, dict) else None


def refusal(config_path: str | Path | None, limit_s: float) -> str | None:
    """Why a trial must not start on this measurement (None: it may)."""
    result = load_result(config_path)
    if result is None:
        return None
    measured = result.get("watchdog_s")
    where = f"comanip hardware check --watchdog, {result.get('measured_at')}"
    if measured is None:
        return (
            f"the base did not stop by itself within {result.get('timeout_s')} s of its last command ({where}): "
            "set its driver's command timeout"
        )
    if float(measured) > limit_s:
        return (
            f"the base's command watchdog was measured at {float(measured):.2f} s (limit {limit_s:.2f} s; "
            f"{where}): set its driver's command timeout lower"
        )
    return None


def measure_base_watchdog(
    ros: dict[str, Any],
    odom_topic: str = "/odom",
    *,
    probe_mps: float = 0.05,
    probe_s: float = 0.5,
    timeout_s: float = 3.0,
    limit_s: float = 0.6,
) -> dict[str, Any]:
    """Probe the base and time its watchdog (see the module docstring).

    Raises:
        DeviceError: no rosbridge, no odometry, or a base that does not move.
    """
    client = RosbridgeClient(str(ros["url"]))
    topic = str(ros.get("base_topic", "/cmd_vel"))
    lock = threading.Lock()
    samples: list[tuple[float, float]] = []

    def on_odom(msg: dict[str, Any]) -> None:
        twist = ((msg.get("twist") or {}).get("twist") or {}) if isinstance(msg, dict) else {}
        lin, ang = twist.get("linear") or {}, twist.get("angular") or {}
        try:
            speed = math.hypot(float(lin.get("x") or 0.0), float(lin.get("y") or 0.0)) + 0.3 * abs(
                float(ang.get("z") or 0.0)
            )
        except (TypeError, ValueError):
            return
        with lock:
            samples.append((time.monotonic(), speed))

    def twist(vx: float) -> None:
        client.publish(
            topic, {"linear": {"x": float(vx), "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}
        )

    client.connect()
    try:
        client.advertise(topic, "geometry_msgs/Twist", queue_size=1)
        client.subscribe(odom_topic, "nav_msgs/Odometry", on_odom)
        deadline = time.monotonic() + 2.0
        while not samples and time.monotonic() < deadline and not client.errors:
            time.sleep(0.01)
        if client.errors:
            raise DeviceError(client.errors[0])
        if not samples:
            raise DeviceError(
                f"no odometry on {odom_topic} within 2 s: the watchdog is measured from the base driver's "
                "nav_msgs/Odometry"
            )
        end = time.monotonic() + probe_s
        while time.monotonic() < end:
            twist(probe_mps)
            time.sleep(RENEW_S)
        last_command = time.monotonic()
        with lock:
            moved = max((v for t, v in samples if t >= last_command - probe_s / 2), default=0.0)
        if moved < probe_mps / 2:
            twist(0.0)
            raise DeviceError(
                f"the base did not move under a {probe_mps} m/s probe (its odometry read {moved:.3f} m/s): is it "
                "enabled?"
            )
        stopped_at = None
        while time.monotonic() < last_command + timeout_s:
            time.sleep(0.005)
            with lock:
                after = [(t, v) for t, v in samples if t > last_command]
            if len(after) >= 2 and after[-1][1] < AT_REST_MPS and after[-2][1] < AT_REST_MPS:
                stopped_at = next(
                    t
                    for k, (t, v) in enumerate(after)
                    if v < AT_REST_MPS and all(w < AT_REST_MPS for _, w in after[k:])
                )
                break
        twist(0.0)  # whatever the watchdog did, the base is told to stop now
        client.flush()
    finally:
        with contextlib.suppress(Exception):
            client.close()
    watchdog = None if stopped_at is None else round(stopped_at - last_command, 3)
    return {
        "watchdog_s": watchdog,
        "limit_s": limit_s,
        "ok": watchdog is not None and watchdog <= limit_s,
        "probe_mps": probe_mps,
        "timeout_s": timeout_s,
        "odom_topic": odom_topic,
        "base_topic": topic,
        "measured_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "note": "from the last command until the odometry read the base at rest: the watchdog plus the deceleration "
        "from the probe speed",
    }
