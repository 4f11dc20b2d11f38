"""A control worker under a supervisor: a real process on a real socket."""

from collections.abc import Iterator

import pytest

from server.supervisor import Supervisor


@pytest.fixture
def supervisor() -> Iterator[Supervisor]:
    sup = Supervisor(heartbeat_timeout_s=10.0)
    sup.start()
    yield sup
    sup.shutdown()
