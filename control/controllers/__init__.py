"""Follower controllers, by name, with their parameters. Tests parametrize over the whole registry.

A controller's parameters are its config dataclass's fields (``EVICConfig``, ...; the paper's
values by default); a study file may set some of them for its lab (``[parameters.LABEL]``), as
may ``comanip sim trial --param NAME=VALUE``. :func:`controller_config` checks them by name and
type, then by the config's own rules.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

from control.controllers.admittance import AdmittanceConfig, AdmittanceController
from control.controllers.base import Controller, ControllerContext
from control.controllers.bmvic import BMVICConfig, BMVICController
from control.controllers.evic import EVICConfig, EVICController
from control.controllers.nnpc import NNPCConfig, NNPCController
from control.controllers.passive import PassiveController
from control.errors import ConfigError

CONTROLLERS: dict[str, Callable[[ControllerContext], Controller]] = {
    "evic": EVICController,
    "bmvic": BMVICController,
    "nnpc": NNPCController,
    "passive": PassiveController,
    "admittance": AdmittanceController,
}

# Each controller's parameters (its config dataclass); none: it has no parameters.
CONTROLLER_CONFIGS: dict[str, type[Any] | None] = {
    "evic": EVICConfig,
    "bmvic": BMVICConfig,
    "nnpc": NNPCConfig,
    "passive": None,
    "admittance": AdmittanceConfig,
}

# A parameter's value as a study file or the command line gives it.
ParamValue = float | int | str | bool


def controller_config(name: str, params: Mapping[str, ParamValue] | None) -> Any:
    """The config of controller ``name`` with ``params`` set over the paper's defaults (None when
    nothing is set).

    Raises:
        ConfigError: an unknown controller or parameter (the known ones are listed), a value of
            the wrong type, or one the controller's own rules refuse.
    """
    if name not in CONTROLLERS:
        raise ConfigError(f"unknown controller {name!r}; expected one of: {', '.join(CONTROLLERS)}")
    if not params:
        return None
    cls = CONTROLLER_CONFIGS[name]
    if cls is None:
        raise ConfigError(f"controller {name!r} has no parameters")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values: dict[str, Any] = {}
    for key, value in params.items():
        field = fields.get(key)
        if field is None:
            raise ConfigError(f"{name}: unknown parameter {key!r}; expected one of: {', '.join(fields)}")
        default = field.default
        if isinstance(default, bool) or isinstance(value, bool):
            ok = isinstance(default, bool) and isinstance(value, bool)
        elif isinstance(default, int):
            ok = isinstance(value, int)
        elif isinstance(default, float):
            ok = isinstance(value, (int, float))
            value = float(value) if ok else value
        else:  # a text parameter (str, or an optional path)
            ok = isinstance(value, str)
        if not ok:
            raise ConfigError(
                f"{name}.{key}: {value!r} is not a {type(default).__name__ if default is not None else 'str'}"
            )
        values[key] = value
    try:
        return cls(**values)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{name}: {exc}") from None


def make_controller(
    name: str, context: ControllerContext | None = None, params: Mapping[str, ParamValue] | None = None
) -> Controller:
    """Build a registered controller with the paper's parameters, or ``params`` over them.

    Raises:
        ConfigError: the name is not registered, or a parameter is wrong (:func:`controller_config`).
    """
    config = controller_config(name, params)
    factory = CONTROLLERS[name]
    if config is None:
        return factory(context or ControllerContext())
    return factory(context or ControllerContext(), config)  # type: ignore[call-arg]
