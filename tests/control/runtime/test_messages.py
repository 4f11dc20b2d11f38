"""The typed, versioned message protocol."""

import json

import pytest

from control.runtime import messages as m

EXAMPLES = [
    m.Configure(controller="nnpc", realtime=True, telemetry_hz=20.0, lab_overrides=["board.mass_kg=10.3"]),
    m.StartTrial(
        trial_id="P01-T01",
        task="translation",
        direction="left",
        seed=3,
        participant={"reaction_delay_s": 0.2},
        metadata={"block": 1},
    ),
    m.StopTrial(reason="participant asked"),
    m.EStop(reason="button"),
    m.EStop(reason="pedal", press_id="0f3a9c"),
    m.ReleaseEStop(press_ids=["0f3a9c", "b7"]),
    m.ShowPose(trial_id="P01-T01", t=2.5, board_pose=[0.1, 0.2, 0.85, 0.0, 0.0, 0.0, 1.0], base_pose=[1.5, 0.0, 3.14]),
    m.Shutdown(),
    m.Ping(nonce=42),
    m.State(
        state="running", trial_id="P01-T01", sim_time_s=1.5, ticks=750, deadline_misses=2, viser_port=8081, pid=123
    ),
    m.Pong(nonce=42),
    m.EStopAck(press_id="0f3a9c", state="running"),
    m.TrialStarted(trial_id="P01-T01", path="/tmp/a.arrows"),
    m.TrialEnded(
        trial_id="P01-T01", outcome="aborted", reason="control process crashed", samples={"mocap": 10}, result={"x": 1}
    ),
    m.SafetyEventMsg(trial_id="P01-T01", t=1.0, rule="wrench_limit", detail="150 N", action="controlled_stop"),
    m.Error(message="nope", received="{"),
    m.Error(
        message="start_trial: the E-STOP was pressed",
        about="start_trial",
        trial_id="P01-T01",
        code="estop_held",
        press_ids=["0f3a9c"],
    ),
    m.Telemetry(
        trial_id=None,
        t=0.5,
        board_pose=[0, 0, 0.85, 0, 0, 0, 1],
        board_twist=[0] * 6,
        wrench=[0] * 6,
        base_twist=[0, 0, 0],
        mode="stop",
        leader_intent={"phase": 0.1},
        wall_s=0.52,
        deadline_misses=1,
        realtime=True,
    ),
    m.Heartbeat(loop_iterations=1234, ticks=250),
]


def test_every_message_type_has_an_example():
    assert {type(e) for e in EXAMPLES} == set(m.COMMAND_TYPES) | set(m.EVENT_TYPES)


@pytest.mark.parametrize("message", EXAMPLES, ids=lambda e: e.type)
def test_every_message_round_trips(message):
    line = m.encode(message)
    assert line.endswith(b"\n")
    decode = m.decode_command if isinstance(message, m.COMMAND_TYPES) else m.decode_event
    assert decode(line) == message


@pytest.mark.parametrize(
    ("line", "fragment"),
    [
        (b"{not json", "not JSON"),
        (b"[1, 2]", "expected a JSON object"),
        (json.dumps({"type": "ping", "v": 2}).encode(), "unsupported protocol version 2"),
        (json.dumps({"type": "ping"}).encode(), "unsupported protocol version None"),
        (json.dumps({"type": "fly", "v": 1}).encode(), "invalid command"),
        (json.dumps({"type": "start_trial", "v": 1, "task": "translation", "direction": "left"}).encode(), "trial_id"),
        (json.dumps({"type": "configure", "v": 1, "telemetry_hz": -1}).encode(), "telemetry_hz"),
        (json.dumps({"type": "ping", "v": 1, "surprise": 1}).encode(), "surprise"),
    ],
)
def test_malformed_or_wrong_version_messages_are_rejected_clearly(line, fragment):
    with pytest.raises(m.ProtocolError, match=fragment):
        m.decode_command(line)


def test_events_are_not_accepted_as_commands():
    with pytest.raises(m.ProtocolError):
        m.decode_command(m.encode(m.Pong(nonce=1)))
