"""Study definitions (``experiments/studies/*.toml``), validated on load.

Unknown fields and impossible values are rejected with the field's dotted name, e.g.
``study hri: controllers.A: unknown controller 'pid'``.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from control.controllers import CONTROLLERS, controller_config
from control.errors import ConfigError
from control.humans.instructions import Reading
from server.protocol.bundled import bundled_toml
from server.protocol.instruments import bundled_instrument

KNOWN_CONTROLLERS = tuple(CONTROLLERS)  # the control side's registry
PLANAR_DIRECTIONS = {"translation": ("left", "right"), "rotation": ("cw", "ccw")}
# What competency training may practise: the study's tasks, and the paper's competency task
# (aligning the board with the tape lines from a translated and rotated start; control.tasks).
PRACTICE_DIRECTIONS = {**PLANAR_DIRECTIONS, "competency": ("left", "right")}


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
            raise ValueError(
                f"first_direction {self.first_direction!r} is not a direction of {self.name} "
                f"({', '.join(PLANAR_DIRECTIONS[self.name])})"
            )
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


class OperatingInstructions(_Strict):
    """What the experimenter tells a participant about operating one partner (the paper: "basic
    operating instructions ... how to translate in the anterior and lateral directions, and how
    to rotate the board for each controller"), shown to the operator in competency training and
    on the participant's page; and, for a simulated participant, how it reads them
    (``simulated``: :class:`control.humans.instructions.Reading`, a choice within the person's own
    repertoire) with a second plausible reading (``simulated_alternative``) for the virtual
    study's sensitivity run (``comanip virtual-study --reading alternative``)."""

    translate: Annotated[str, Field(min_length=1, max_length=1000)]
    rotate: Annotated[str, Field(min_length=1, max_length=1000)]
    simulated: dict[str, Any] | None = None
    simulated_alternative: dict[str, Any] | None = None

    @field_validator("simulated", "simulated_alternative")
    @classmethod
    def _reading(cls, value: dict[str, Any] | None) -> dict[str, Any] | None:
        if value is None:
            return None
        try:
            return Reading.from_dict(value, "reading").to_dict()
        except ConfigError as exc:
            raise ValueError(str(exc)) from None

    def reading(self, which: str = "simulated") -> Reading:
        """The simulated participant's reading (``simulated`` or ``simulated_alternative``; the
        first where the second is not given)."""
        raw = (
            self.simulated_alternative
            if which == "simulated_alternative" and self.simulated_alternative is not None
            else self.simulated
        )
        return Reading.from_dict(raw)


# After this many attempts that did not complete (aborted, timed out), a trial is excluded and the
# block goes on; none: repeated until it completes (an operator may still exclude it).
MaxAttempts = Annotated[
    int | None,
    Field(
        ge=1,
        le=100,
        description="after this many attempts that did not complete (aborted, timed out), a trial is excluded and the "
        "block goes on; none: repeat until it completes",
    ),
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
    instructions: dict[str, OperatingInstructions] = Field(
        default_factory=dict, description="blinded label -> its operating instructions"
    )
    parameters: dict[str, dict[str, float | int | str | bool]] = Field(
        default_factory=dict,
        description="blinded label -> its controller's parameters over the paper's (e.g. EVIC's torque thresholds for "
        "this lab's object: tau_z_threshold_nm)",
    )

    @field_validator("controllers")
    @classmethod
    def _controllers(cls, value: dict[str, str]) -> dict[str, str]:
        if len(value) != 2:
            raise ValueError(f"the study compares exactly two controllers, got {len(value)}")
        for label, name in value.items():
            if name not in KNOWN_CONTROLLERS:
                raise ValueError(
                    f"{label}: unknown controller {name!r}; expected one of: {', '.join(KNOWN_CONTROLLERS)}"
                )
            if not label.isalnum() or len(label) > 3:
                raise ValueError(f"blinded label {label!r} must be a short alphanumeric code (like 'A')")
        if len(set(value.values())) != 2:
            raise ValueError("the two labels must name different controllers")
        return value

    @model_validator(mode="after")
    def _consistent(self) -> HRIStudy:
        for what, given in (("instructions", self.instructions), ("parameters", self.parameters)):
            unknown = sorted(set(given) - set(self.controllers))
            if unknown:
                raise ValueError(
                    f"{what}: {', '.join(unknown)} is not a blinded label of controllers "
                    f"({', '.join(sorted(self.controllers))})"
                )
        for label, params in self.parameters.items():
            try:
                controller_config(self.controllers[label], params)
            except ConfigError as exc:
                raise ValueError(f"parameters.{label}: {exc}") from None
        names = [t.name for t in self.task_types]
        if len(names) != len(set(names)):
            raise ValueError("task_types: each task type appears once")
        for t in self.task_types:
            if self.analysed_last_trials_per_task_type > 2 * t.trials_per_direction:
                raise ValueError(
                    f"analysed_last_trials_per_task_type={self.analysed_last_trials_per_task_type} exceeds the "
                    f"{2 * t.trials_per_direction} trials of {t.name}"
                )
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
