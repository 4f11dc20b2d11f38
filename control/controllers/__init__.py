"""Follower controllers, by name. Tests parametrize over the whole registry."""

from __future__ import annotations

from collections.abc import Callable

from control.controllers.admittance import AdmittanceController
from control.controllers.base import Controller, ControllerContext
from control.controllers.bmvic import BMVICController
from control.controllers.evic import EVICController
from control.controllers.nnpc import NNPCController
from control.controllers.passive import PassiveController
from control.errors import ConfigError

CONTROLLERS: dict[str, Callable[[ControllerContext], Controller]] = {
    "evic": EVICController,
    "bmvic": BMVICController,
    "nnpc": NNPCController,
    "passive": PassiveController,
    "admittance": AdmittanceController,
}


def make_controller(name: str, context: ControllerContext | None = None) -> Controller:
    """Build a registered controller with its default (paper) parameters.

    Raises:
        ConfigError: the name is not registered.
    """
    try:
        factory = CONTROLLERS[name]
    except KeyError:
        raise ConfigError(f"unknown controller {name!r}; expected one of: {', '.join(CONTROLLERS)}") from None
    return factory(context or ControllerContext())
