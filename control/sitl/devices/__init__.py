"""The lab's devices emulated on loopback, speaking their real protocols: one package for the
SITL lab (which hands them its samples each physics step) and for the hardware drivers' tests
(where each streams on a clock of its own, the ``FreeRunning*`` classes).

* :mod:`.netft`: an ATI Net F/T box (RDT over UDP, ``netftapi2.xml`` over HTTP).
* :mod:`.natnet`: OptiTrack Motive's NatNet (3.x and 4.1+ layouts, unicast and multicast).
* :mod:`.cortex`: Motion Analysis Cortex's SDK streaming.
* :mod:`.rosbridge`: rosbridge v2, and a Baxter on a base behind it.

Each has the fault switches its docstring names; :mod:`control.sitl.lab` and the tests set them.
A protocol fix is made here once.
"""

from control.sitl.devices.base import LOOPBACK, STREAM_PRIORITY, Streamer
from control.sitl.devices.cortex import CORTEX_BOARD_BODY, CORTEX_BOARD_MARKERS, CortexServer
from control.sitl.devices.natnet import FreeRunningNatNet, NatNetServer, natnet_frame, server_info
from control.sitl.devices.netft import FreeRunningNetFT, NetFTBox
from control.sitl.devices.rosbridge import (
    KNOWN_TYPES,
    ROBOT_TOPICS,
    FreeRunningRobot,
    RosbridgeServer,
    check_robot_message,
)

__all__ = [
    "CORTEX_BOARD_BODY",
    "CORTEX_BOARD_MARKERS",
    "KNOWN_TYPES",
    "LOOPBACK",
    "ROBOT_TOPICS",
    "STREAM_PRIORITY",
    "CortexServer",
    "FreeRunningNatNet",
    "FreeRunningNetFT",
    "FreeRunningRobot",
    "NatNetServer",
    "NetFTBox",
    "RosbridgeServer",
    "Streamer",
    "check_robot_message",
    "natnet_frame",
    "server_info",
]
