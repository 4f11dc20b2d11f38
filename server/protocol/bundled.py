"""Definitions shipped in the ``experiments`` package (studies, survey instruments)."""

from __future__ import annotations

import tomllib
from importlib import resources
from typing import Any

from control.errors import ConfigError


def bundled_toml(folder: str, name: str, what: str) -> dict[str, Any]:
    """``experiments/<folder>/<name>.toml``, parsed; an unknown name lists the bundled ones."""
    root = resources.files("experiments").joinpath(folder)
    target = root.joinpath(f"{name}.toml")
    if not target.is_file():
        known = sorted(p.name.removesuffix(".toml") for p in root.iterdir() if p.name.endswith(".toml"))
        raise ConfigError(f"unknown {what} {name!r}; bundled: {', '.join(known)}")
    return tomllib.loads(target.read_text())
