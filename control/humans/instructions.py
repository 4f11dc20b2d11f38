"""What a participant is told about operating a partner, as a simulated person reads it.

The paper's participants were "given basic operating instructions for both EVIC and NNPC
controllers. This instruction included how to translate in the anterior and lateral directions,
and how to rotate the board for each controller". The study file carries those instructions per
controller: the words the experimenter says (shown to the operator and on the participant's page)
and, for a simulated participant, a reading of them as a choice *within the person's own
repertoire* (:class:`CueChoice`): which of its cues to give, held or pulsed, and how strong to
start. The person model never learns the partner's name or parameters; the same reading gives the
same behaviour with any partner (``tests/control/test_people.py``).

* ``roll`` (the x-torque cue of Fig. xtorqs: the board tilted by lifting one handle) and ``push``
  (in a translation the sideways push of Fig. ztorqs; in a turn, walking one's end round):
  ``pulsed`` is what a person does with a human partner (a cue at the start, given again while
  the partner lags, ended once the partner answers); ``held``: kept while the intended motion is
  unfinished and let go in time to stop (:data:`control.humans.leader.STOP_MARGIN_S`); ``none``:
  not given (a translation's board is simply moved; in a turn the person does not walk its end
  round but gives along the turn, leaving it to the partner). In a turn ``pulsed`` and ``held``
  push alike: the person walks its end round as it plans.
* ``strength``: how strong to start, a factor on the cues (the person's learned ``cue_gain``
  still adapts on top of it).
* ``lag``: what the person does while the partner lags behind its plan. ``wait`` is what it
  does with a human partner (it slows its plan, and stops it, for a partner who does not keep up:
  :data:`control.humans.leader.LAG_SLOW` x ``hesitancy``); ``go_on``: it keeps its plan's pace
  and drags the board along (the hands still pull no harder than the person's limit), as a
  person told that the partner picks the motion up and carries on with it would.

Without instructions (a human partner) a person uses :data:`UNINSTRUCTED`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

from control.errors import ConfigError
from control.validate import choice, in_range

CUE_MODES = ("pulsed", "held", "none")
LAG_MODES = ("wait", "go_on")
CHOICE_KEYS = ("roll", "push", "strength", "lag")
TASK_KINDS = ("translation", "rotation")


@dataclass(frozen=True)
class CueChoice:
    """How a person gives its cues in one kind of task."""

    roll: str = "pulsed"
    push: str = "pulsed"
    strength: float = 1.0
    lag: str = "wait"

    def __post_init__(self) -> None:
        choice("roll", self.roll, CUE_MODES)
        choice("push", self.push, CUE_MODES)
        in_range("strength", self.strength, 0.3, 3.0)
        choice("lag", self.lag, LAG_MODES)


@dataclass(frozen=True)
class Reading:
    """A simulated participant's reading of one partner's operating instructions."""

    translation: CueChoice = field(default_factory=CueChoice)
    rotation: CueChoice = field(default_factory=CueChoice)

    def for_task(self, kind: str) -> CueChoice:
        """The choice for a task kind (an anterior move uses the translation's)."""
        return self.rotation if kind == "rotation" else self.translation

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {k: asdict(getattr(self, k)) for k in TASK_KINDS}

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any] | None, source: str = "instructions") -> Reading:
        """Validated construction (a study file's ``simulated`` table, a trial spec): unknown keys are named."""
        if not raw:
            return UNINSTRUCTED
        if not isinstance(raw, Mapping):
            raise ConfigError(f"{source}: must be a table of {', '.join(TASK_KINDS)}")
        unknown = sorted(set(raw) - set(TASK_KINDS))
        if unknown:
            raise ConfigError(f"{source}: unknown task kind(s) {', '.join(unknown)}; expected {', '.join(TASK_KINDS)}")
        parts = {}
        for kind in TASK_KINDS:
            spec = raw.get(kind) or {}
            if not isinstance(spec, Mapping):
                raise ConfigError(f"{source}.{kind}: must be a table with {', '.join(CHOICE_KEYS)}")
            extra = sorted(set(spec) - set(CHOICE_KEYS))
            if extra:
                raise ConfigError(
                    f"{source}.{kind}: unknown key(s) {', '.join(extra)}; expected {', '.join(CHOICE_KEYS)}"
                )
            try:
                parts[kind] = CueChoice(**dict(spec))
            except (ConfigError, TypeError) as exc:
                raise ConfigError(f"{source}.{kind}: {exc}") from None
        return cls(**parts)


UNINSTRUCTED = Reading()
