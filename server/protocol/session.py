"""The session and trial state machines of the human-robot study.

Human-robot session: consent -> demographics -> competency_1 -> competency_2 -> block_1 -> survey_1 ->
block_2 -> survey_2 -> debrief -> complete. Only the next state is legal; leaving a block
requires every trial of that block completed. Trials: pending -> running -> completed | aborted |
invalid; an aborted or invalid attempt stays on record and the trial is run again as a new
attempt.

Human-human (dyad) session: consent -> demographics -> block_1 (the dyad's runs) -> survey_1 (the
leader's survey) -> debrief -> complete.
"""

from __future__ import annotations

from collections.abc import Iterable

SESSION_STATES = (
    "consent",
    "demographics",
    "competency_1",
    "competency_2",
    "block_1",
    "survey_1",
    "block_2",
    "survey_2",
    "debrief",
    "complete",
)
HHI_SESSION_STATES = ("consent", "demographics", "block_1", "survey_1", "debrief", "complete")
STATES_BY_KIND = {"hri": SESSION_STATES, "hhi": HHI_SESSION_STATES}
TRIAL_TRANSITIONS: dict[str, tuple[str, ...]] = {
    "pending": ("running",),
    "running": ("completed", "aborted", "invalid"),
    "completed": ("invalid",),
    "aborted": (),
    "invalid": (),
}
REPEATED_OUTCOMES = ("aborted", "invalid")


class IllegalTransition(ValueError):
    """A transition the protocol does not allow; ``allowed`` lists the legal next states."""

    def __init__(self, what: str, current: str, requested: str, allowed: Iterable[str], why: str = "") -> None:
        self.current, self.requested, self.allowed = current, requested, tuple(allowed)
        options = ", ".join(self.allowed) or "none"
        reason = f" ({why})" if why else ""
        super().__init__(f"{what} cannot go from {current!r} to {requested!r}{reason}; allowed next: {options}")


def next_session_state(current: str, states: tuple[str, ...] = SESSION_STATES) -> str | None:
    if current not in states:
        raise ValueError(f"unknown session state {current!r}")
    i = states.index(current)
    return states[i + 1] if i + 1 < len(states) else None


def check_session_transition(
    current: str, requested: str, *, block_done: bool = True, states: tuple[str, ...] = SESSION_STATES
) -> None:
    """Raise :class:`IllegalTransition` unless ``requested`` may follow ``current``.

    Args:
        block_done: whether every trial of the current block is completed (when leaving a block).
    """
    if requested not in states:
        raise IllegalTransition(
            "the session", current, requested, [s for s in [next_session_state(current, states)] if s], "unknown state"
        )
    nxt = next_session_state(current, states)
    if requested != nxt:
        raise IllegalTransition("the session", current, requested, [nxt] if nxt else [])
    if current.startswith("block_") and not block_done:
        raise IllegalTransition("the session", current, requested, [], f"{current} still has trials to run")


def check_trial_transition(current: str, requested: str) -> None:
    allowed = TRIAL_TRANSITIONS.get(current)
    if allowed is None:
        raise ValueError(f"unknown trial state {current!r}")
    if requested not in allowed:
        raise IllegalTransition("the trial", current, requested, allowed)


def block_of_state(state: str) -> int | None:
    """1 or 2 while the session is in a trial block, else None."""
    return int(state[-1]) if state.startswith("block_") else None
