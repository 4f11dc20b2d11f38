"""The one typed, versioned message protocol between the server and the control worker.

Every message is a JSON object on one line with a ``type`` (the discriminator) and ``v`` (the
protocol version). Commands go server -> worker, events worker -> server. This module imports
nothing heavy (no pybullet, no torch): the server uses it too.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from control.vocabulary import BackendKind, FollowerKind, LeaderKind, Outcome

PROTOCOL_VERSION = 1


class ProtocolError(ValueError):
    """A message that cannot be accepted: not JSON, wrong version, unknown type, bad fields."""


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    v: int = PROTOCOL_VERSION


# -- commands (server -> worker) --------------------------------------------------------------
class Configure(_Message):
    type: Literal["configure"] = "configure"
    backend: BackendKind = "sim"
    controller: str = "evic"
    # The controller's parameters over the paper's (a study file's [parameters.LABEL]; checked by
    # control.controllers.controller_config).
    controller_params: dict[str, float | int | str | bool] = Field(default_factory=dict)
    realtime: bool = False
    telemetry_hz: float = Field(default=30.0, gt=0.0, le=500.0)
    out_dir: str = "data/trials"
    lab_overrides: list[str] = Field(default_factory=list)
    viser: bool = False
    viser_port: int = Field(default=0, ge=0, le=65535)
    # Stream the board's pose, the wrenches, the mode and trial markers to the Lab Streaming Layer
    # (control/runtime/lsl.py; needs comanip[lsl]).
    lsl: bool = False
    enforce_deadlines: bool | None = None
    miss_budget_per_s: int = Field(default=25, ge=0)
    # A tick that begins later than this after its deadline is a deadline miss (a quarter of the
    # 2 ms period: a 500 Hz impedance loop a few hundred microseconds late is not felt).
    miss_tolerance_s: float = Field(default=0.0005, ge=0.0, le=0.002)
    flush_interval_s: float = Field(default=0.5, gt=0.0, le=1.0)
    hardware_config: str | None = None
    dry_run: bool = False


class StartTrial(_Message):
    type: Literal["start_trial"] = "start_trial"
    trial_id: str = Field(min_length=1, max_length=128, pattern=r"^[A-Za-z0-9._-]+$")
    task: str
    direction: str
    seed: int
    participant: dict[str, Any] | None = None
    # The simulated leader's reading of the partner's operating instructions
    # (control.humans.instructions.Reading.from_dict); none: as with a human partner.
    instructions: dict[str, Any] | None = None
    leader: LeaderKind = "simulated"
    follower: FollowerKind = "robot"
    sighted: bool = False
    follower_participant: dict[str, Any] | None = None
    timeout_s: float = Field(default=40.0, gt=0.0, le=3600.0)
    metadata: dict[str, Any] = Field(default_factory=dict)


class StopTrial(_Message):
    type: Literal["stop_trial"] = "stop_trial"
    reason: str = "operator"
    completed: bool = False  # the operator says the task is done (a real or interactive leader)


# A press on the E-STOP listener's line into the worker (control/runtime/stopline.py).
PressId = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_-]+$")]


class EStop(_Message):
    type: Literal["estop"] = "estop"
    reason: str = "operator"
    # Set by the E-STOP listener on the worker's own line (control/runtime/stopline.py): the
    # worker acknowledges the press by this id (EStopAck) once the robot is told.
    press_id: PressId | None = None


MAX_RELEASED_PRESSES = 4096  # the presses one reset releases (the listener's total rate bounds them)


class ReleaseEStop(_Message):
    """An operator reset the E-STOP: the worker forgets these presses from its own line (the
    ones the server latched). A press the server has not latched stays, and the worker refuses
    every trial start until a reset releases it (control/runtime/worker.py, ``PressLatch``)."""

    type: Literal["release_estop"] = "release_estop"
    press_ids: list[PressId] = Field(default_factory=list, max_length=MAX_RELEASED_PRESSES)


class ShowPose(_Message):
    """Between trials: put the 3D view's board (and base) where a recorded trial had them at
    ``t`` (the console's replay); ignored while a trial runs (the view shows that one)."""

    type: Literal["show_pose"] = "show_pose"
    trial_id: str = Field(min_length=1, max_length=128)
    t: float = Field(ge=0.0, le=86400.0)
    board_pose: list[float] = Field(min_length=7, max_length=7)  # x, y, z, qx, qy, qz, qw (world)
    base_pose: list[float] | None = Field(default=None, min_length=3, max_length=3)  # x, y, yaw


class Shutdown(_Message):
    type: Literal["shutdown"] = "shutdown"


class Ping(_Message):
    type: Literal["ping"] = "ping"
    nonce: int = 0


# -- events (worker -> server) ----------------------------------------------------------------
# How a trial ended: the leader's (or the operator's) "done", a fault or an E-STOP, its timeout,
# or a stop that is neither (the operator's, a stop signal, the worker shutting down).
WorkerState = Literal["starting", "idle", "configured", "running", "stopping"]


class State(_Message):
    type: Literal["state"] = "state"
    state: WorkerState
    trial_id: str | None = None
    sim_time_s: float = 0.0
    ticks: int = 0
    deadline_misses: int = 0
    viser_port: int | None = None
    pid: int | None = None
    # E-STOP presses from the worker's own line that no reset has released: while any is held,
    # the worker starts no trial.
    estop_held: int = 0


class Pong(_Message):
    type: Literal["pong"] = "pong"
    nonce: int = 0


class EStopAck(_Message):
    """On the E-STOP line only: the press ``press_id`` reached the loop and the robot was told."""

    type: Literal["estop_ack"] = "estop_ack"
    press_id: str = Field(min_length=1, max_length=64)
    state: WorkerState


class TrialStarted(_Message):
    type: Literal["trial_started"] = "trial_started"
    trial_id: str
    path: str


class TrialEnded(_Message):
    type: Literal["trial_ended"] = "trial_ended"
    trial_id: str
    outcome: Outcome
    reason: str
    path: str | None = None
    checksum: str | None = None
    samples: dict[str, int] = Field(default_factory=dict)
    deadline_misses: int = 0
    sim_time_s: float = 0.0
    result: dict[str, Any] = Field(default_factory=dict)
    devices: dict[str, Any] = Field(default_factory=dict)  # on hardware: each device's link over the trial


class SafetyEventMsg(_Message):
    type: Literal["safety_event"] = "safety_event"
    trial_id: str | None
    t: float
    rule: str
    detail: str
    action: str


class Error(_Message):
    type: Literal["error"] = "error"
    message: str
    received: str | None = None
    # The message it answers (its ``type``) and, for a trial's messages, the trial: a waiter
    # takes only its own errors (a stop refused while a start is awaited is not the start's).
    about: str | None = None
    trial_id: str | None = None
    # What kind of refusal, where the server answers it differently: ``estop_held``, a start
    # refused because E-STOP presses on the worker's own line (``press_ids``) are not released.
    code: Literal["estop_held"] | None = None
    press_ids: list[PressId] = Field(default_factory=list, max_length=MAX_RELEASED_PRESSES)


class Telemetry(_Message):
    type: Literal["telemetry"] = "telemetry"
    trial_id: str | None
    t: float
    board_pose: list[float]
    board_twist: list[float]
    wrench: list[float]
    base_twist: list[float]
    mode: str
    leader_intent: dict[str, Any] | None = None
    # How the trial keeps up with the wall: its wall seconds so far (``t`` over it is the
    # real-time factor), its deadline misses so far, and whether it is paced in real time.
    wall_s: float = 0.0
    deadline_misses: int = 0
    realtime: bool = False


# What the server sends the worker, and what the worker sends back (one discriminated union each).
WorkerCommand = Annotated[
    Configure | StartTrial | StopTrial | EStop | ReleaseEStop | ShowPose | Shutdown | Ping, Field(discriminator="type")
]


class Heartbeat(_Message):
    """Sent from a thread of its own twice a second, whatever the loop does: the process is
    alive; ``loop_iterations`` (the loop's passes since the worker started) says whether its loop
    still moves on. A starved loop moves on slowly and is left alone; a hung one does not."""

    type: Literal["heartbeat"] = "heartbeat"
    loop_iterations: int
    ticks: int = 0


WorkerEvent = Annotated[
    State | Pong | EStopAck | TrialStarted | TrialEnded | SafetyEventMsg | Error | Telemetry | Heartbeat,
    Field(discriminator="type"),
]
COMMAND_TYPES = (Configure, StartTrial, StopTrial, EStop, ReleaseEStop, ShowPose, Shutdown, Ping)
EVENT_TYPES = (State, Pong, EStopAck, TrialStarted, TrialEnded, SafetyEventMsg, Error, Telemetry, Heartbeat)
_commands: TypeAdapter[Any] = TypeAdapter(WorkerCommand)
_events: TypeAdapter[Any] = TypeAdapter(WorkerEvent)


def encode(message: BaseModel) -> bytes:
    """One message as a JSON line."""
    return message.model_dump_json().encode() + b"\n"


MAX_MESSAGE_BYTES = 4 * 1024 * 1024  # one line; a trial's end with its result is ~100 KB


def read_lines(stream: Any, limit: int = MAX_MESSAGE_BYTES) -> Iterator[bytes | ProtocolError]:
    """The lines of a byte stream, none longer than ``limit``: a longer one is skipped to its end
    and given as a :class:`~control.runtime.messages.ProtocolError` (memory stays bounded)."""
    while True:
        line = stream.readline(limit + 1)
        if not line:
            return
        if len(line) > limit and not line.endswith(b"\n"):
            skipped = len(line)
            while line and not line.endswith(b"\n"):
                line = stream.readline(limit + 1)
                skipped += len(line)
            yield ProtocolError(f"message too long (over {limit} bytes; {skipped} skipped)")
            continue
        yield line


def _decode(line: bytes | str, adapter: TypeAdapter[Any], kind: str) -> Any:
    if len(line) > MAX_MESSAGE_BYTES:
        raise ProtocolError(f"message too long ({len(line)} bytes; at most {MAX_MESSAGE_BYTES})")
    text = line.decode(errors="replace") if isinstance(line, bytes) else line
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ProtocolError(f"malformed message (not JSON: {exc.msg} at column {exc.colno})") from None
    except RecursionError:
        raise ProtocolError("malformed message: nested too deeply") from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise ProtocolError(f"malformed message: {exc}") from None
    if not isinstance(data, dict):
        raise ProtocolError(f"malformed message: expected a JSON object, got {type(data).__name__}")
    version = data.get("v")
    if version != PROTOCOL_VERSION:
        raise ProtocolError(f"unsupported protocol version {version!r}; this side speaks v{PROTOCOL_VERSION}")
    try:
        return adapter.validate_python(data)
    except RecursionError:
        raise ProtocolError("malformed message: nested too deeply") from None
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "message"
        raise ProtocolError(f"invalid {kind} ({where}): {first.get('msg')}") from None


def decode_command(line: bytes | str) -> Any:
    """Parse a command line. Raises :class:`ProtocolError` with a clear message."""
    return _decode(line, _commands, "command")


def decode_event(line: bytes | str) -> Any:
    """Parse an event line. Raises :class:`ProtocolError` with a clear message."""
    return _decode(line, _events, "event")
