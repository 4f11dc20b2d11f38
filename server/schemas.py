"""Request bodies of the REST API, validated on arrival (unknown fields are refused)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, field_validator
from typing_extensions import TypedDict

from control.errors import ConfigError
from control.vocabulary import LeaderKind

# Every string the API takes: no NUL (PostgreSQL refuses it), bounded length.
Text = Annotated[str, StringConstraints(pattern=r"^[^\x00]*$", max_length=500)]
ShortText = Annotated[str, StringConstraints(pattern=r"^[^\x00]*$", min_length=1, max_length=100)]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")


class LoginIn(_In):
    username: Annotated[str, StringConstraints(pattern=r"^[^\x00]*$", min_length=1, max_length=64)]
    password: Annotated[str, StringConstraints(pattern=r"^[^\x00]*$", min_length=1, max_length=200)]


class OperatorIn(_In):
    username: Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_.-]+$", min_length=2, max_length=64)]
    password: Annotated[str, StringConstraints(pattern=r"^[^\x00]*$", min_length=8, max_length=200)]


class ConsentIn(_In):
    version: Annotated[str, StringConstraints(pattern=r"^[^\x00]*$", min_length=1, max_length=32)]


class DemographicsIn(_In):
    age: Annotated[int, Field(ge=18, le=120, description="years; the protocol enrols adults")]
    gender: Annotated[str, StringConstraints(pattern=r"^[^\x00]*$", min_length=1, max_length=32)]
    handedness: Literal["left", "right", "ambidextrous"]
    field_of_study: ShortText
    robot_familiarity: Annotated[int, Field(ge=1, le=5, description="1 (none) to 5 (expert)")]


class EnrolIn(_In):
    enrolment_index: Annotated[int, Field(ge=0, le=1_000_000)] | None = Field(
        default=None,
        description="the enrolment index to take (its schedule follows from it and the study's seed); default: the "
        "next free one. "
        "A script that spreads one study's participants over several servers names each one's index (409 if taken).",
    )
    code: Annotated[str, StringConstraints(pattern=r"^[A-Z0-9][A-Z0-9-]{1,28}$")] | None = Field(
        default=None,
        description="the participant's pseudonymous code (capitals, digits and dashes; a dyad's members get -1 "
        "and -2 after it); default: a random one, P-XXXXXX. For a lab's own scheme, or a virtual study whose codes "
        "follow from its seed (409 if the study has it already).",
    )


class TransitionIn(_In):
    to: Annotated[str, StringConstraints(pattern=r"^[a-z0-9_]+$", max_length=32)]
    note: Text | None = None


class TrialStartIn(_In):
    schedule_index: Annotated[int, Field(ge=0, le=10_000)] | None = Field(
        default=None, description="default: the block's next trial to run"
    )
    task: Literal["translation", "rotation", "competency"] | None = Field(
        default=None,
        description="competency training only (competency: align the board with the tape from a translated and rotated "
        "start)",
    )
    direction: Literal["left", "right", "cw", "ccw"] | None = Field(
        default=None, description="competency training only"
    )
    leader: LeaderKind = "simulated"
    participant_model: dict[str, float | str] | None = Field(
        default=None, description="the simulated leader's parameters (control.humans.params.ParticipantParams)"
    )

    @field_validator("participant_model")
    @classmethod
    def _model(cls, value: dict[str, float | str] | None) -> dict[str, float | str] | None:
        if value is None:
            return None
        from control.humans.params import ParticipantParams

        try:
            ParticipantParams.from_dict(value)
        except (ConfigError, TypeError, ValueError) as exc:
            raise ValueError(f"participant_model: {exc}") from None
        return value


class ReasonIn(_In):
    reason: Annotated[str, StringConstraints(pattern=r"^[^\x00]*$", min_length=1, max_length=500)] = "operator"


class ExcludeIn(_In):
    """Why a scheduled trial is left out (required; kept in the audit log and the exports)."""

    reason: Annotated[
        str, StringConstraints(pattern=r"^[^\x00]*$", strip_whitespace=True, min_length=3, max_length=500)
    ]


class ViewAtIn(_In):
    """A time of a recorded trial, from its first motion-capture sample (s)."""

    t_s: Annotated[float, Field(ge=0.0, le=86400.0, allow_inf_nan=False)]


class EstopResetIn(_In):
    """Why the E-STOP may be released (required: what was wrong, and that it is safe now)."""

    reason: Annotated[
        str, StringConstraints(pattern=r"^[^\x00]*$", strip_whitespace=True, min_length=3, max_length=500)
    ]


class NoteIn(_In):
    text: Annotated[str, StringConstraints(pattern=r"^[^\x00]*$", strip_whitespace=True, min_length=1, max_length=4000)]


class SurveyIn(_In):
    survey_index: Annotated[int, Field(ge=1, le=2)]
    answers: dict[Annotated[str, StringConstraints(max_length=64)], Any]


class Problem(BaseModel):
    """An error answer: ``detail`` says what is wrong and, where it helps, what is allowed next
    (409s carry more fields, e.g. ``allowed``, ``state``, ``running``)."""

    model_config = ConfigDict(extra="allow")
    detail: Any


def _problem(what: str) -> dict[str, Any]:
    return {"model": Problem, "description": what}


# The error answers of the operator's routes (each also answers 422 for a malformed request).
OPERATOR_ERRORS: dict[int | str, dict[str, Any]] = {
    401: _problem(
        "not signed in, or the sign-in has ended: POST /api/auth/login, then send `Authorization: Bearer <token>`"
    ),
    403: _problem("a write signed in by cookie from a page that is not this server's (scripts use the Bearer token)"),
    404: _problem("no such study, participant, session or trial (or trial file)"),
    409: _problem("the protocol's state does not allow it now; `detail` says why and what is allowed"),
}
PARTICIPANT_ERRORS: dict[int | str, dict[str, Any]] = {
    403: _problem("the participant link is not valid, was replaced, or has expired with the session"),
    409: _problem("nothing to answer now, or the survey was answered already"),
}


# -- answers (documented in the OpenAPI; the typed client returns them) ----------------------------
class Attempt(TypedDict):
    """One attempt at a scheduled trial (``schedule_index`` >= 0) or a practice trial (< 0)."""

    id: int
    site: str
    session_id: int
    schedule_index: int
    attempt: int
    trial_key: str
    state: str  # running, completed, aborted (timed out, stopped, failed), invalid
    spec: dict[str, Any]  # what was run: label, controller (unless blinded), task, direction, ...
    outcome: str | None  # completed, timeout, stopped, aborted, invalid
    reason: str | None
    trial_file: str | None
    checksum: str | None
    metrics: dict[str, Any] | None  # the paper's metrics (server/analysis/metrics.py) once it ended
    started_at: str | None
    ended_at: str | None


class ScheduledTrial(TypedDict, total=False):
    """One trial of a session's schedule, with its attempts and what became of it."""

    index: int
    block: int
    label: str
    controller: str
    task: str
    direction: str | None  # None for a dyad's run the lab does not simulate
    repetition: int
    analysed: bool
    attempts: list[Attempt]
    status: str  # to do, running, completed, excluded
    excluded: dict[str, Any] | None  # by (an operator or "attempt limit"), reason, at
    timeout_s: float
    # A dyad study's runs: the task's number (``task`` is its name), the lab's planar task for
    # it, and whether the follower is blindfolded.
    task_number: int
    simulated_as: str | None
    blind: bool


class SessionView(TypedDict):
    """A session as the console shows it."""

    id: int
    participant: str
    participant_id: int
    study: str
    state: str
    states: list[str]
    next: str | None
    can_advance: bool
    waiting_for: str | None  # why it cannot go on yet
    block: int | None
    label: str | None  # the partner's blinded label in a block or the survey after it
    schedule: dict[str, Any]
    trials: list[ScheduledTrial]
    practice: list[Attempt]
    instructions: dict[str, dict[str, str]]
    running: Attempt | None


class Enrolment(TypedDict, total=False):
    """A participant (in a dyad study, its first member, with ``dyad``) and their session."""

    id: int
    code: str
    study: str
    enrolment_index: int
    member: int
    dyad: list[dict[str, Any]] | None
    session_id: int
    state: str  # the session's
    consent: bool
    demographics: bool
    created_at: str | None


class SignIn(TypedDict):
    token: str
    username: str
    expires_in_s: float


class StudyInfo(TypedDict):
    """A registered study: its key, name, kind (hri, hhi), seed, how many enrolled, its definition."""

    key: str
    name: str
    kind: str
    seed: int
    enrolled: int
    definition: dict[str, Any]


class Note(TypedDict):
    """An experimenter's note, with who, when, the session's state and the trial then running."""

    id: int
    at: str
    by: str
    text: str | None
    state: str | None
    trial_key: str | None


class SurveyAnswer(TypedDict):
    """A submitted survey: its answers (statement id -> 1..5) and scores."""

    id: int
    session_id: int
    survey_index: int
    instrument: str
    label: str | None
    answers: dict[str, int]
    scores: dict[str, Any]
    submitted_at: str | None


class ParticipantLink(TypedDict):
    """A participant's own link: ``/p/<token>`` opens their survey and the leader's instructions."""

    participant: str
    token: str
    path: str
    version: int


class ControlStatus(TypedDict, total=False):
    """The control process: whether it runs, its state, controller and trial, its 3D view's port,
    deadline misses and crashes, this server's site, the E-STOP latch, the presses the control
    process holds until a reset (``estop_held``: it starts no trial meanwhile), the E-STOP
    listener's address and trial ends waiting to be stored."""

    backend: str
    running: bool
    state: str | None
    controller: str | None
    trial: str | None
    viser_port: int | None
    deadline_misses: int
    estop_held: int
    crashes: list[Any]
    site: str
    estop: dict[str, Any]
    estop_url: str | None
    trial_ends_pending: list[dict[str, str]]


class Results(TypedDict):
    """A study's results: per condition x task the means and stds of the analysed trials
    (``study``; ``per_participant``), and ``outcomes``: what became of every attempt and trial."""

    metrics: list[str]
    per_participant: list[dict[str, Any]]
    study: list[dict[str, Any]]
    outcomes: dict[str, dict[str, dict[str, Any]]]


class AuditRow(TypedDict):
    """One entry of the append-only audit log."""

    id: int
    at: str
    actor: str
    action: str
    entity: str
    entity_id: int | None
    before: dict[str, Any] | None
    after: dict[str, Any] | None


class ViewShown(TypedDict):
    """Where the 3D view was put (the recording's time, board and base poses) and whether it is shown."""

    t_s: float
    board_pose: list[float]
    base_pose: list[float] | None
    shown: bool
    why: str | None


class OperatorInfo(TypedDict):
    id: int
    username: str


class SignedOut(TypedDict):
    signed_out: str
    everywhere: bool  # every sign-in of the operator ended, not only this one


class EstopState(TypedDict):
    """The E-STOP latch of this site: latched or not, when, by whom, why."""

    latched: bool
    at: str | None
    by: str | None
    reason: str | None


class EstopPressed(TypedDict):
    """What an E-STOP press answers: whether the stop was sent (and the error if not), the latch,
    whether the journal and the audit have it, and how long after the route began the stop was
    sent (ms)."""

    sent: bool
    error: str | None
    estop: EstopState
    journal: str
    audit: str
    stop_sent_ms: float


class Balance(TypedDict):
    """Sessions per counterbalancing cell, and the spread between the fullest and emptiest."""

    cells: dict[str, int]
    competency: dict[str, int]
    sessions: int
    spread: int


class TrialSeriesView(TypedDict):
    """A recorded trial as the console's card and replay draw it (server/analysis/trialfile.py):
    arrays on one thinned time base, from the first motion-capture sample."""

    trial_key: str
    state: str
    task: str
    direction: str | None
    start: list[float] | None
    goal: list[float] | None
    complete_file: bool
    samples: int
    t0_s: float
    t_s: list[float | None]
    x_m: list[float | None]
    y_m: list[float | None]
    yaw_rad: list[float | None]
    main: list[float | None]
    main_unit: str
    mj_reference: list[float | None]
    window_s: list[float] | None
    tau_z_nm: list[float | None] | None
    tau_x_nm: list[float | None] | None
    vx_mps: list[float | None]
    vy_mps: list[float | None]
    wz_radps: list[float | None]
    modes: list[dict[str, Any]]


class ParticipantHome(TypedDict):
    participant: str
    state: str
    survey_pending: int | None


class SurveyForm(TypedDict):
    """The survey a participant's link shows now (``survey_index`` None: nothing to answer)."""

    survey_index: int | None
    label: str | None
    instrument: dict[str, Any]


class LeaderInstructions(TypedDict):
    """The leader's instruction: the trial running or next, with its blinded label, start and goal,
    and the partner's operating instructions (``translate``, ``rotate``; none if the study gives none)."""

    participant: str
    state: str
    label: str | None
    trial: dict[str, Any] | None
    operating: dict[str, str] | None
