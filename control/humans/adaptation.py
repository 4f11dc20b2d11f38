"""What a simulated participant learns in practice: one rule, the same for every partner.

A person arrives with ``cue_gain = pace = firmness = 1`` and, after each practice attempt and
each of the first :data:`LEARNING_TRIALS` trials of a task type with a partner, moves each of
the three habits a fraction :data:`RATE` of the way towards what that attempt asked of it. The
rule reads only what the leader itself felt and saw (:meth:`control.humans.leader.HumanLeader.experience`):

* ``cue_gain`` (how strongly it signals): towards :data:`CUE_MORE` when the partner was slow to
  start (the board had not covered 5 % of the task within :data:`SLOW_START_S` of its first
  cue, or never did) or the board lagged its plan for over :data:`LAG_S`; towards 1 when the
  partner started promptly and kept up.
* ``pace`` (how fast it plans): towards :data:`PACE_SLOWER` when the board lagged its plan for
  over :data:`LAG_S`, towards :data:`PACE_FASTER` when the board ran ahead of it for over
  :data:`LAG_S`, else towards 1.
* ``firmness`` (how stiffly it holds): towards :data:`FIRMER` when the board ran ahead of the
  plan or went the wrong way (the leader had to correct), else towards 1.

Habits are learned per partner (a person learns each partner separately: what it learned with
one controller does not carry over to the other), kept within :data:`BOUNDS`, and frozen after
the learning trials, as the paper analyses the last two trials of each type because "each
participant learned throughout the experiment". Nothing here knows which partner it is: the same
experience gives the same change with EVIC, NNPC, BMVIC or a person. That learning follows this
form is an assumption; its size (:data:`RATE`) is not fitted to anything.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

LEARNING_TRIALS = 4
RATE = 0.3
SLOW_START_S = 1.5
LAG_S = 1.0
CUE_MORE = 1.6
PACE_SLOWER = 0.8
PACE_FASTER = 1.15
FIRMER = 3.0
BOUNDS = {"cue_gain": (0.7, 1.8), "pace": (0.7, 1.3), "firmness": (0.7, 3.5)}
START = {"cue_gain": 1.0, "pace": 1.0, "firmness": 1.0}


def targets(experience: Mapping[str, Any]) -> dict[str, float]:
    """What one attempt asked of each habit (see the module docstring)."""
    latency = experience.get("response_latency_s")
    lagged = float(experience.get("lag_time_s") or 0.0) > LAG_S
    ahead = float(experience.get("ahead_time_s") or 0.0) > LAG_S
    slow_start = latency is None or float(latency) > SLOW_START_S
    wrong_way = int(experience.get("corrections") or 0) > 0
    return {
        "cue_gain": CUE_MORE if (slow_start or lagged) else 1.0,
        "pace": PACE_SLOWER if lagged else PACE_FASTER if ahead else 1.0,
        "firmness": FIRMER if (ahead or wrong_way) else 1.0,
    }


def adapt(learned: Mapping[str, float], experience: Mapping[str, Any]) -> dict[str, float]:
    """The habits after one more attempt: each moves ``RATE`` of the way to its target."""
    out = {}
    for name, target in targets(experience).items():
        lo, hi = BOUNDS[name]
        value = float(learned.get(name, START[name]))
        out[name] = min(hi, max(lo, value + RATE * (target - value)))
    return out


class Learner:
    """One participant's habits per partner, and which attempts still teach it."""

    def __init__(self) -> None:
        self.habits: dict[str, dict[str, float]] = {}
        self.seen: dict[tuple[str, str], int] = {}
        self.history: list[dict[str, Any]] = []

    def current(self, partner: str) -> dict[str, float]:
        return dict(self.habits.get(partner, START))

    def learns_from(self, partner: str, task: str, practice: bool) -> bool:
        return practice or self.seen.get((partner, task), 0) < LEARNING_TRIALS

    def update(self, partner: str, task: str, experience: Mapping[str, Any] | None, *, practice: bool = False) -> dict[str, float]:
        """Count the attempt; learn from it if it is practice or among the first trials of its type."""
        learning = self.learns_from(partner, task, practice)
        if not practice:
            self.seen[(partner, task)] = self.seen.get((partner, task), 0) + 1
        if learning and experience is not None:
            self.habits[partner] = adapt(self.current(partner), experience)
        self.history.append({"partner": partner, "task": task, "practice": practice, "learned": learning and experience is not None, **self.current(partner)})
        return self.current(partner)
