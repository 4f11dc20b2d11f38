"""The channels a trial file records, their value columns and units (no pyarrow: the server
imports this at start; :mod:`control.runtime.recorder` writes and reads the files)."""

from __future__ import annotations

from control.types import JOINT_NAMES, BaseTwist, JointCommandSent, JointSample, PoseSample, WrenchSample

__all__ = ["CHANNELS", "FIELDS", "FORMAT", "JOINT_NAMES", "UNIT_TEXT", "VALUE_FIELDS", "unit_name", "unit_of"]

# The file's layout, from the message set (control/types.py): each recorded sample type declares
# its channel and fields; the loop's own channels (the base's pose, modes, safety events, the
# simulated leader's intent) are declared here.
CHANNELS: dict[str, tuple[str, ...]] = {
    WrenchSample.channel_of("left"): WrenchSample.FIELDS,
    WrenchSample.channel_of("right"): WrenchSample.FIELDS,
    PoseSample.CHANNEL: PoseSample.FIELDS,
    JointSample.CHANNEL: JointSample.FIELDS,
    JointCommandSent.CHANNEL: JointCommandSent.FIELDS,
    "controller_cmd": BaseTwist.FIELDS,
    "base_cmd": BaseTwist.FIELDS,
    "base_pose": ("x", "y", "yaw"),
    "mode": (),
    "safety": (),
    "intent": ("phase", "cue_level", "correcting", "done"),
}
FORMAT = "2"
# A value's unit, from its column name (format 2's field names; the downloads use the same).
_UNITS = {
    "fx": "n",
    "fy": "n",
    "fz": "n",
    "tx": "nm",
    "ty": "nm",
    "tz": "nm",
    "x": "m",
    "y": "m",
    "z": "m",
    "yaw": "rad",
    "vx": "mps",
    "vy": "mps",
    "wz": "radps",
    "latency": "s",
}
_BARE = ("qx", "qy", "qz", "qw", "phase", "cue_level", "correcting", "done", "baxter_mode")
_PREFIX_UNITS = (("qd_", "radps"), ("q_", "rad"), ("tau_", "nm"), ("cmd_", "nm_or_rad"))
UNIT_TEXT = {
    "n": "N",
    "nm": "N·m",
    "m": "m",
    "rad": "rad",
    "mps": "m/s",
    "radps": "rad/s",
    "nm_or_rad": "N·m (torque mode) or rad (position hold)",
    "s": "s",
}


def unit_name(column: str) -> str:
    """A recorded column's name with its unit (``fx`` -> ``fx_n``, ``q_left_s0`` -> ``q_left_s0_rad``)."""
    if column in _BARE:
        return column
    if column in _UNITS:
        return f"{column}_{_UNITS[column]}"
    for prefix, unit in _PREFIX_UNITS:
        if column.startswith(prefix):
            return f"{column}_{unit}"
    return column


def unit_of(field_name: str) -> str:
    """The unit of a format-2 value field, as text (``fx_n`` -> ``N``; ``""`` for none)."""
    for suffix in sorted(UNIT_TEXT, key=len, reverse=True):
        if field_name.endswith(f"_{suffix}"):
            return UNIT_TEXT[suffix]
    return ""


# Each channel's value fields (format 2), and every value field once, in the channels' order.
FIELDS: dict[str, tuple[str, ...]] = {name: tuple(unit_name(c) for c in cols) for name, cols in CHANNELS.items()}
VALUE_FIELDS: tuple[str, ...] = tuple(dict.fromkeys(f for cols in FIELDS.values() for f in cols))
