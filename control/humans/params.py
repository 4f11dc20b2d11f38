"""One simulated person's parameters, and the population they are drawn from.

Every field is a property of the *person*, never of the partner it meets: the same person model
leads (or follows) EVIC, NNPC, BMVIC and a human partner. The population
(``control/humans/population.toml``) is fitted to the paper's blind human-human data only
(``comanip calibrate --fit``: Table avg_std, Fig. cvel, section int_force, Figs. ztorqs/xtorqs);
the human-robot results are then a prediction.

Where each field comes from:

* ``preferred_speed_mps`` and ``preferred_angular_speed_radps``: the leader's *planned* steady
  speeds (0.35 m/s and 0.4 rad/s by default: section lmsc's Fig. cvel and EVIC's rotation speed
  "determined similarly"). The population's mean planned speed is fitted (0.42 m/s) so that the
  dyad's *achieved* steady speed over a long move is Fig. cvel's 0.35 m/s: a blind follower is
  dragged, and the board goes slower than the leader plans.
* ``handedness``: 4 of the HHI study's 42 participants were left-handed.
* ``reaction_delay_s``, hand impedance: the usual ranges of human arm studies (not in the paper;
  an assumption).
* ``roll_cue_nm`` and ``push_cue_n`` (the roll and sideways-push cues of Figs. ztorqs/xtorqs),
  ``cue_strength`` (how hard it flexes an arm to correct), ``tension_n`` and
  ``tension_variability`` (the anterior interaction force of section int_force, F_i/F_e ~ 20),
  ``hesitancy`` (how long a leader waits for a partner who lags), ``decision_bound_s``,
  ``torque_scale_nm``, ``roll_scale_nm`` (the blind follower's evidence accumulation): fitted
  to Table avg_std and the figures; their *form* is an assumption the paper does not support or
  refute.
* ``tremor_n`` (physiological tremor, 8-12 Hz) and ``drift_n`` (slow postural drift, below 2 Hz):
  the hands' force noise (:class:`control.humans.body.HandNoise`); levels from motor-control
  literature (force tremor of ~0.05 N at light loads), an assumption, checked against the torque
  rates the paper's MTM implies (``comanip calibrate`` reports the still-board share).
* ``aim_error_translation`` and ``aim_error_rotation``: the leader's first move ends off the goal
  by a share of the move drawn per trial (sd), and a corrective move follows (the end-of-task
  fine adjustment). An endpoint error proportional to the movement's size, corrected by a
  secondary submovement, is the usual account of aimed human movements (Meyer et al.'s
  optimized-submovement model); the paper reports no aim error, so its form is an assumption and
  its two sizes are fitted to Table avg_std (MJE and completion time, above all the rotations':
  their MJE, 393 +- 392, is about twice what a minimum-jerk turn of the table's duration gives).
* ``max_hand_force_n``: the sideways force at which a person stops pulling the board harder
  along its plan and waits instead (it resists an unwanted motion up to 2.5 times that; an
  assumption: the paper reports no such limit).

The **learned** fields (``cue_gain``, ``pace``, ``firmness``) start at 1 and change only by
:func:`control.humans.adaptation.adapt`, one rule for every partner (see there).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from control.errors import ConfigError
from control.validate import choice, in_range, non_negative, positive, read_toml

POPULATION_FILE = Path(__file__).with_name("population.toml")
LEARNED = ("cue_gain", "pace", "firmness")
NON_NEGATIVE = (
    "reaction_delay_s",
    "start_delay_s",
    "tremor_n",
    "drift_n",
    "tension_n",
    "tension_variability",
    "aim_error_translation",
    "aim_error_rotation",
)


@dataclass(frozen=True)
class ParticipantParams:
    """One simulated person. Units are in the names; both roles use the same person model."""

    hand_stiffness_npm: float = 260.0
    hand_damping_nspm: float = 45.0
    vertical_stiffness_npm: float = 900.0
    vertical_damping_nspm: float = 60.0
    reaction_delay_s: float = 0.20
    start_delay_s: float = 0.5
    preferred_speed_mps: float = 0.35
    preferred_angular_speed_radps: float = 0.40
    cue_strength: float = 1.15
    roll_cue_nm: float = 3.8
    push_cue_n: float = 11.5
    tremor_n: float = 0.06
    drift_n: float = 0.4
    tension_n: float = 10.0
    tension_variability: float = 0.25
    max_hand_force_n: float = 16.0
    hesitancy: float = 1.0
    handedness: str = "right"
    # Follower side: how the person weighs what it feels (evidence accumulation, not thresholds).
    torque_scale_nm: float = 3.0
    roll_scale_nm: float = 1.5
    decision_bound_s: float = 0.3
    lateral_yield_nspm: float = 45.0
    hold_yield_nspm: float = 220.0
    anterior_yield_nspm: float = 60.0
    # The first move's end point errs by this share of the move (sd, drawn per trial), then a
    # corrective move (the fine adjustment) takes it to the goal.
    aim_error_translation: float = 0.03
    aim_error_rotation: float = 0.05
    # Learned in practice (control/humans/adaptation.py); 1 = as the person arrives.
    cue_gain: float = 1.0
    pace: float = 1.0
    firmness: float = 1.0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if name == "handedness":
                choice("handedness", value, ("right", "left"))
            elif name in NON_NEGATIVE:
                non_negative(name, value)
            else:
                positive(name, value)
        in_range("reaction_delay_s", self.reaction_delay_s, 0.0, 2.0)
        in_range("tension_variability", self.tension_variability, 0.0, 2.0)
        in_range("aim_error_translation", self.aim_error_translation, 0.0, 0.3)
        in_range("aim_error_rotation", self.aim_error_rotation, 0.0, 0.3)

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> ParticipantParams:
        """Validated construction from a dict (an API body, a file): unknown fields are named."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(raw) - known)
        if unknown:
            raise ConfigError(
                f"unknown participant field(s): {', '.join(unknown)}; expected some of: {', '.join(sorted(known))}"
            )
        try:
            return cls(**raw)
        except TypeError as exc:
            raise ConfigError(f"participant: {exc}") from None

    def with_learned(self, **learned: float) -> ParticipantParams:
        bad = sorted(set(learned) - set(LEARNED))
        if bad:
            raise ConfigError(f"not a learned field: {', '.join(bad)}")
        return ParticipantParams(**{**asdict(self), **learned})

    @classmethod
    def sample(cls, rng: np.random.Generator, population: dict[str, dict[str, Any]] | None = None) -> ParticipantParams:
        """Draw a participant from ``population`` (the bundled one by default), fields in the
        file's order (so a seed always draws the same person from the same file)."""
        pop = population if population is not None else load_population()
        return cls(**{name: draw(spec, rng) for name, spec in pop.items()})

    @classmethod
    def from_seed(cls, seed: int) -> ParticipantParams:
        return cls.sample(np.random.default_rng(seed))


DISTRIBUTIONS: dict[str, tuple[str, ...]] = {
    "uniform": ("lo", "hi"),
    "normal": ("mean", "std", "lo", "hi"),
    "lognormal": ("median", "sigma", "lo", "hi"),
    "bernoulli": ("p", "yes", "no"),
}


def draw(spec: dict[str, Any], rng: np.random.Generator) -> Any:
    kind = spec["dist"]
    if kind == "uniform":
        return float(rng.uniform(spec["lo"], spec["hi"]))
    if kind == "normal":
        return float(np.clip(rng.normal(spec["mean"], spec["std"]), spec["lo"], spec["hi"]))
    if kind == "lognormal":
        return float(np.clip(spec["median"] * np.exp(rng.normal(0.0, spec["sigma"])), spec["lo"], spec["hi"]))
    return spec["yes"] if rng.uniform() < spec["p"] else spec["no"]


def validate_population(raw: dict[str, Any], source: str = "population") -> dict[str, dict[str, Any]]:
    """Check a population table: every drawn field of :class:`ParticipantParams` (the learned
    ones excepted) once, a known distribution with its parameters, ranges that make sense."""
    drawn = [f.name for f in fields(ParticipantParams) if f.name not in LEARNED]
    out: dict[str, dict[str, Any]] = {}
    for name, spec in raw.items():
        if name == "version":
            continue
        if name not in drawn:
            raise ConfigError(f"{source}: {name!r} is not a drawn participant field (expected: {', '.join(drawn)})")
        if not isinstance(spec, dict) or spec.get("dist") not in DISTRIBUTIONS:
            raise ConfigError(f"{source}: {name}.dist must be one of {', '.join(DISTRIBUTIONS)}")
        need = DISTRIBUTIONS[spec["dist"]]
        missing = [k for k in need if k not in spec]
        if missing:
            raise ConfigError(f"{source}: {name} ({spec['dist']}) needs {', '.join(f'{name}.{k}' for k in missing)}")
        extra = sorted(set(spec) - {"dist", *need})
        if extra:
            raise ConfigError(f"{source}: {name} has unknown key(s) {', '.join(f'{name}.{k}' for k in extra)}")
        if spec["dist"] != "bernoulli":
            for k in need:
                if not isinstance(spec[k], (int, float)) or isinstance(spec[k], bool):
                    raise ConfigError(f"{source}: {name}.{k} must be a number, not {spec[k]!r}")
            if spec["lo"] > spec["hi"]:
                raise ConfigError(f"{source}: {name}.lo ({spec['lo']}) is above {name}.hi ({spec['hi']})")
            if spec["dist"] == "lognormal" and spec["median"] <= 0:
                raise ConfigError(f"{source}: {name}.median must be positive")
        elif not 0.0 <= float(spec["p"]) <= 1.0:
            raise ConfigError(f"{source}: {name}.p must be within 0..1")
        out[name] = dict(spec)
    missing_fields = [n for n in drawn if n not in out]
    if missing_fields:
        raise ConfigError(f"{source}: no distribution for {', '.join(missing_fields)}")
    rng = np.random.default_rng(0)
    ParticipantParams.sample(rng, out)  # the draws themselves must validate
    return out


def read_population(path: str | Path) -> dict[str, dict[str, Any]]:
    return validate_population(read_toml(path, "population file"), str(path))


@cache
def _bundled() -> tuple[tuple[str, tuple[tuple[str, Any], ...]], ...]:
    pop = read_population(POPULATION_FILE)
    return tuple((k, tuple(v.items())) for k, v in pop.items())


def load_population() -> dict[str, dict[str, Any]]:
    """The bundled population (read once)."""
    return {k: dict(v) for k, v in _bundled()}
