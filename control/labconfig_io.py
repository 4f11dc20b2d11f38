"""Loading a lab configuration from TOML files and ``key=value`` overrides (validated)."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

from control.config import LabConfig, from_mapping
from control.errors import ConfigError


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def apply_override(data: dict[str, Any], assignment: str) -> None:
    """Apply ``a.b.c=value`` to a nested mapping; ``value`` is JSON or a bare string."""
    key, sep, raw = assignment.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"override {assignment!r} must look like section.field=value")
    parts = key.strip().split(".")
    node = data
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"override {assignment!r}: {part!r} is not a section")
        node = child
    node[parts[-1]] = _parse_value(raw.strip())


def parse_assignments(assignments: list[str], what: str = "parameter") -> dict[str, Any]:
    """``NAME=VALUE`` pairs (``VALUE`` JSON or a bare string) as a mapping (``comanip sim trial
    --param``)."""
    out: dict[str, Any] = {}
    for assignment in assignments:
        key, sep, raw = assignment.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"{what} {assignment!r} must look like name=value")
        out[key.strip()] = _parse_value(raw.strip())
    return out


def load_lab_config(path: str | Path | None = None, overrides: list[str] | None = None) -> LabConfig:
    """Read a lab config (TOML, optional) and apply overrides; every value is validated.

    Raises:
        ConfigError: unreadable file, unknown field, or a value out of range.
    """
    data: dict[str, Any] = {}
    if path is not None:
        try:
            data = tomllib.loads(Path(path).read_text())
        except FileNotFoundError:
            raise ConfigError(f"config file not found: {path}") from None
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"config file {path} is unreadable: {exc}") from None
        data = data.get("lab", data)
    for assignment in overrides or []:
        apply_override(data, assignment)
    return from_mapping(LabConfig, data)
