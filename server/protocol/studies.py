"""Study definitions (``experiments/studies/*.toml``), validated on load.

Unknown fields and impossible values are rejected with the field's dotted name, e.g.
``study hri: controllers.A: unknown controller 'pid'``.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from control.errors import ConfigError
from server.protocol.bundled import bundled_toml
from server.protocol.instruments import bundled_instrument

KNOWN_CONTROLLERS = ("evic", "bmvic", "nnpc", "passive", "admittance")
PLANAR_DIRECTIONS = {"translation": ("left", "right"), "rotation": ("cw", "ccw")}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class TaskType(_Strict):
    """A task type run in both directions, ``trials_per_direction`` times each, in the order
    ``direction_order`` says: ``alternate`` (first, other, first, other, ...: the paper's "ran
    that task type one direction, and then ran the same task type, but in the other direction",
    read as pairs; so the last trials analysed cover both directions) or ``blocked`` (all of
    the first direction, then all of the other)."""

    name: Literal["translation", "rotation"]
    first_direction: str
    trials_per_direction: Annotated[int, Field(ge=1, le=20)] = 3
    direction_order: Literal["alternate", "blocked"] = "alternate"
    timeout_s: Annotated[float, Field(gt=0, le=600)] = 40.0

    @model_validator(mode="after")
    def _direction(self) -> TaskType:
        if self.first_direction not in PLANAR_DIRECTIONS[self.name]:
            raise ValueError(f"first_direction {self.first_direction!r} is not a direction of {self.name} ({', '.join(PLANAR_DIRECTIONS[self.name])})")
        return self

    @property
    def directions(self) -> tuple[str, str]:
        a, b = PLANAR_DIRECTIONS[self.name]
        return (a, b) if self.first_direction == a else (b, a)

    def runs(self) -> list[tuple[str, int]]:
        """(direction, repetition) of each trial of this task type, in order."""
        first, other = self.directions
        n = self.trials_per_direction
        if self.direction_order == "blocked":
            return [(first, r) for r in range(1, n + 1)] + [(other, r) for r in range(1, n + 1)]
        return [(d, r) for r in range(1, n + 1) for d in (first, other)]


class Survey(_Strict):
    instrument: str
    after_each_controller: bool = True

    @field_validator("instrument")
    @classmethod
    def _known(cls, value: str) -> str:
        try:
            bundled_instrument(value)
        except ConfigError as exc:
            raise ValueError(str(exc)) from None
        return value


# After this many attempts that did not complete (aborted, timed out), a trial is excluded and the
# block goes on; none: repeated until it completes (an operator may still exclude it).
MaxAttempts = Annotated[
    int | None,
    Field(ge=1, le=100, description="after this many attempts that did not complete (aborted, timed out), a trial is excluded and the block goes on; none: repeat until it completes"),
]


class HRIStudy(_Strict):
    """The paper's human-robot study."""

    kind: Literal["hri"]
    name: str
    seed: int
    controllers: dict[str, str] = Field(description="blinded label -> controller")
    task_types: list[TaskType]
    competency_training: bool = True
    survey: Survey
    analysed_last_trials_per_task_type: Annotated[int, Field(ge=1)] = 2
    max_attempts_per_trial: MaxAttempts = None

    @field_validator("controllers")
    @classmethod
    def _controllers(cls, value: dict[str, str]) -> dict[str, str]:
        if len(value) != 2:
            raise ValueError(f"the study compares exactly two controllers, got {len(value)}")
        for label, name in value.items():
            if name not in KNOWN_CONTROLLERS:
                raise ValueError(f"{label}: unknown controller {name!r}; expected one of: {', '.join(KNOWN_CONTROLLERS)}")
            if not label.isalnum() or len(label) > 3:
                raise ValueError(f"blinded label {label!r} must be a short alphanumeric code (like 'A')")
        if len(set(value.values())) != 2:
            raise ValueError("the two labels must name different controllers")
        return value

    @model_validator(mode="after")
    def _consistent(self) -> HRIStudy:
        names = [t.name for t in self.task_types]
        if len(names) != len(set(names)):
            raise ValueError("task_types: each task type appears once")
        for t in self.task_types:
            if self.analysed_last_trials_per_task_type > 2 * t.trials_per_direction:
                raise ValueError(f"analysed_last_trials_per_task_type={self.analysed_last_trials_per_task_type} exceeds the {2 * t.trials_per_direction} trials of {t.name}")
        return self

    @property
    def labels(self) -> list[str]:
        return sorted(self.controllers)


class HHITask(_Strict):
    number: Annotated[int, Field(ge=1, le=99)]
    name: str
    simulated_as: Literal["translation", "rotation"] | None = None


class HHIStudy(_Strict):
    """The paper's human-human study."""

    kind: Literal["hhi"]
    name: str
    seed: int
    tasks: list[HHITask]
    runs_per_task: Annotated[int, Field(ge=2, le=50)] = 6
    blind_fraction: Annotated[float, Field(ge=0.0, le=1.0)] = 0.5
    leader_by_coin_flip: bool = True
    survey: Survey | None = None
    max_attempts_per_trial: MaxAttempts = None

    @model_validator(mode="after")
    def _even(self) -> HHIStudy:
        runs = len(self.tasks) * self.runs_per_task
        if abs(runs * self.blind_fraction - round(runs * self.blind_fraction)) > 1e-9:
            raise ValueError(f"blind_fraction={self.blind_fraction} does not split {runs} runs evenly")
        if len({t.number for t in self.tasks}) != len(self.tasks):
            raise ValueError("tasks: numbers must be unique")
        return self


Study = HRIStudy | HHIStudy


def _format(exc: ValidationError, name: str) -> str:
    parts = []
    for err in exc.errors():
        where = ".".join(str(p) for p in err.get("loc", ()) if p not in ("hri", "hhi")) or "study"
        parts.append(f"{where}: {err.get('msg', '').removeprefix('Value error, ')}")
    return f"study {name}: " + "; ".join(parts)


def parse_study(data: dict[str, object], name: str = "study") -> Study:
    """Validate a study definition.

    Raises:
        ConfigError: naming each offending field.
    """
    kind = data.get("kind")
    model: type[HRIStudy] | type[HHIStudy]
    if kind == "hri":
        model = HRIStudy
    elif kind == "hhi":
        model = HHIStudy
    else:
        raise ConfigError(f"study {name}: kind must be 'hri' or 'hhi', got {kind!r}")
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_format(exc, name)) from None


def load_study(path: str | Path) -> Study:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"study definition not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"study definition {path} is not valid TOML: {exc}") from None
    return parse_study(data, path.stem)


def bundled_study(name: str) -> Study:
    """A study shipped in ``experiments/studies`` (``hri``, ``hhi``)."""
    return parse_study(bundled_toml("studies", name, "study"), name)
