"""The channels a trial file records, their value columns and units (no pyarrow: the server
imports this at start; :mod:`control.runtime.recorder` writes and reads the files)."""

from __future__ import annotations

JOINT_NAMES = tuple(f"{side}_{j}" for side in ("left", "right") for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2"))
CHANNELS: dict[str, tuple[str, ...]] = {
    "ft_left": ("fx", "fy", "fz", "tx", "ty", "tz"),
    "ft_right": ("fx", "fy", "fz", "tx", "ty", "tz"),
    "mocap": ("x", "y", "z", "qx", "qy", "qz", "qw"),
    "joints": tuple(f"q_{n}" for n in JOINT_NAMES)
    + tuple(f"qd_{n}" for n in JOINT_NAMES)
    + tuple(f"tau_{n}" for n in JOINT_NAMES),
    # Hardware: Baxter's JointCommand as sent, its mode (3: torques in N·m; 1: position hold, in
    # rad) and its 14 values. (Files written before 2026-12-24 carry the mode in ``seq``;
    # ``load_trial`` gives them the column.)
    "joint_cmd": ("baxter_mode", *(f"cmd_{n}" for n in JOINT_NAMES)),
    "controller_cmd": ("vx", "vy", "wz"),
    "base_cmd": ("vx", "vy", "wz"),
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
