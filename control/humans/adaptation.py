"""What a simulated participant learns in practice: one rule, the same for every partner.

A person arrives with ``cue_gain = pace = firmness = 1`` and, after each practice attempt and
each of the first :data:`LEARNING_TRIALS` trials of a task type with a partner, moves each of
the three habits a fraction :data:`RATE` of the way towards what that attempt asked of it. The
rule reads only what the leader itself felt and saw (:meth:`control.humans.leader.HumanLeader.experience`):

* ``firmness`` (how stiffly it holds) rises only when the board moved against the intent: towards
  :data:`FIRMER` after an attempt in which the leader had to correct a wrong way, else back
  towards 1. (A partner who runs ahead of the plan towards the goal is gone along with, not held
  back: :data:`control.humans.leader.GO_ALONG_S`.)
* ``cue_gain`` (how strongly it signals) falls when the partner answers promptly (the board
  covered 5 % of the task within :data:`PROMPT_S` of the first cue): towards :data:`CUE_LESS`;
  rises when it answers late (not within :data:`SLOW_START_S`, or never): towards
  :data:`CUE_MORE`; in between it stays.
* ``pace`` (how fast it plans) converges to the partner's achieved speed: towards ``pace`` times
  the ratio of the person's own planned 5-95 % time to the time the board took for it
  (``speed_ratio``, clipped to :data:`PACE_STEP`); an attempt that never got to 95 % says nothing
  about speed and leaves it. Against a partner with a speed of its own this converges to
  ``pace = v_partner / v_planned``; with one that keeps up with the plan, to where it stands.

Habits are learned per partner (a person learns each partner separately: what it learned with
one controller does not carry over to the other), kept within :data:`BOUNDS`, and frozen after
the learning trials, as the paper analyses the last two trials of each type because "each
participant learned throughout the experiment". Nothing here knows which partner it is: the same
experience gives the same change with EVIC, NNPC, BMVIC or a person. That learning follows this
form is an assumption; its size (:data:`RATE`) is not fitted to anything. Each habit moves
monotonically towards a target inside its bounds, so a partner who answers the same way each
time makes it converge geometrically (factor ``1 - RATE`` per attempt; ``tests/control/test_people.py``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

LEARNING_TRIALS = 4
RATE = 0.3
PROMPT_S = 0.8
SLOW_START_S = 1.5
CUE_LESS = 0.8
CUE_MORE = 1.6
FIRMER = 3.0
PACE_STEP = (0.75, 1.33)
BOUNDS = {"cue_gain": (0.7, 1.8), "pace": (0.7, 1.3), "firmness": (0.7, 3.5)}
START = {"cue_gain": 1.0, "pace": 1.0, "firmness": 1.0}


def targets(experience: Mapping[str, Any], learned: Mapping[str, float] | None = None) -> dict[str, float]:
    """What one attempt asked of each habit, given the habits it was made with (see the module docstring)."""
    now = {**START, **(learned or {})}
    latency = experience.get("response_latency_s")
    if latency is not None and float(latency) <= PROMPT_S:
        cue = CUE_LESS
    elif latency is None or float(latency) > SLOW_START_S:
        cue = CUE_MORE
    else:
        cue = float(now["cue_gain"])
    ratio = experience.get("speed_ratio")
    pace = (
        float(now["pace"]) if ratio is None else float(now["pace"]) * min(PACE_STEP[1], max(PACE_STEP[0], float(ratio)))
    )
    wrong_way = int(experience.get("corrections") or 0) > 0
    return {"cue_gain": cue, "pace": pace, "firmness": FIRMER if wrong_way else 1.0}


def adapt(learned: Mapping[str, float], experience: Mapping[str, Any]) -> dict[str, float]:
    """The habits after one more attempt: each moves ``RATE`` of the way to its target."""
    out = {}
    for name, target in targets(experience, learned).items():
        lo, hi = BOUNDS[name]
        value = float(learned.get(name, START[name]))
        out[name] = min(hi, max(lo, value + RATE * (min(hi, max(lo, target)) - value)))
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

    def update(
        self, partner: str, task: str, experience: Mapping[str, Any] | None, *, practice: bool = False
    ) -> dict[str, float]:
        """Count the attempt; learn from it if it is practice or among the first trials of its type."""
        learning = self.learns_from(partner, task, practice)
        if not practice:
            self.seen[(partner, task)] = self.seen.get((partner, task), 0) + 1
        if learning and experience is not None:
            self.habits[partner] = adapt(self.current(partner), experience)
        self.history.append(
            {
                "partner": partner,
                "task": task,
                "practice": practice,
                "learned": learning and experience is not None,
                **self.current(partner),
            }
        )
        return self.current(partner)
