"""The rosbridge client's send queue: how long a message may wait before the link is a fault."""

from __future__ import annotations

import pytest

from control.backends.hardware import ros
from control.backends.hardware.netft import DeviceError
from control.errors import ConfigError


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def a_client_whose_sender_is_stuck(
    monkeypatch: pytest.MonkeyPatch, max_wait_s: float
) -> tuple[ros.RosbridgeClient, Clock]:
    clock = Clock()
    monkeypatch.setattr(ros.time, "monotonic", clock)
    client = ros.RosbridgeClient("ws://127.0.0.1:1")
    client.connected, client._ws = True, object()  # connected, and no sender thread takes the queue
    client.max_wait_s = max_wait_s
    return client, clock


@pytest.mark.parametrize("max_wait_s", [ros.MAX_WAIT_S, 0.5])
def test_a_message_that_waits_longer_than_the_limit_is_a_fault_and_not_before(
    monkeypatch: pytest.MonkeyPatch, max_wait_s: float
) -> None:
    client, clock = a_client_whose_sender_is_stuck(monkeypatch, max_wait_s)
    client.send_text('{"op": "publish"}')
    clock.t += max_wait_s * 0.99
    client.send_text('{"op": "publish"}')  # still within the limit
    clock.t += max_wait_s * 0.02
    with pytest.raises(DeviceError, match="rosbridge cannot keep up: a message has waited"):
        client.send_text('{"op": "publish"}')


@pytest.mark.parametrize("wait", [0.0, -0.1, ros.MAX_SEND_WAIT_S + 0.01])
def test_a_send_wait_outside_its_range_is_refused(wait: float) -> None:
    with pytest.raises(ConfigError, match="send_wait_max_s"):
        ros.BaxterBase(url="ws://127.0.0.1:1", send_wait_max_s=wait)


def test_the_hardware_files_send_wait_reaches_the_client() -> None:
    robot = ros.BaxterBase(url="ws://127.0.0.1:1", send_wait_max_s=0.3)
    assert robot.client.max_wait_s == 0.3
    assert ros.BaxterBase(url="ws://127.0.0.1:1").client.max_wait_s == ros.MAX_WAIT_S
