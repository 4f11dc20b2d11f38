"""Validation helpers for frozen configs: each error names the field and the value."""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from control.errors import ConfigError


def finite(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{name} must be finite, got {value!r}")
    return float(value)


def positive(name: str, value: object) -> float:
    v = finite(name, value)
    if v <= 0.0:
        raise ConfigError(f"{name} must be > 0, got {value!r}")
    return v


def non_negative(name: str, value: object) -> float:
    v = finite(name, value)
    if v < 0.0:
        raise ConfigError(f"{name} must be >= 0, got {value!r}")
    return v


def in_range(name: str, value: object, lo: float, hi: float) -> float:
    v = finite(name, value)
    if not lo <= v <= hi:
        raise ConfigError(f"{name} must be in [{lo}, {hi}], got {value!r}")
    return v


def integer(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{name} must be an integer, got {value!r}")
    return value


def seed(name: str, value: object) -> int:
    """A random seed: a non-negative integer (numpy's generators take no other)."""
    if integer(name, value) < 0:
        raise ConfigError(f"{name} must be a non-negative integer, got {value!r}")
    return int(value)  # type: ignore[call-overload]


def vector(name: str, value: Iterable[object], length: int) -> tuple[float, ...]:
    items = tuple(value)
    if len(items) != length:
        raise ConfigError(f"{name} must have {length} entries, got {len(items)}")
    return tuple(finite(f"{name}[{i}]", v) for i, v in enumerate(items))


def choice(name: str, value: object, options: Iterable[str]) -> str:
    opts = tuple(options)
    if value not in opts:
        raise ConfigError(f"unknown {name} {value!r}; expected one of: {', '.join(opts)}")
    return str(value)


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """A TOML file's contents; a missing or malformed file is a :class:`ConfigError` naming it."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read the {what} {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
