"""Motion Analysis Cortex: the SDK streaming protocol's packets, the board's pose from its
markers, the client against the SITL lab's Cortex server, and its configuration."""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from control.backends.hardware import cortex
from control.backends.hardware.backend import hardware_config
from control.backends.hardware.cortex import BodyDef, BodyDefs, CortexClient, fit_pose, parse_body_defs, parse_frame
from control.backends.hardware.netft import DeviceError
from control.errors import ConfigError
from control.geometry import matrix_to_quat, quat_to_matrix
from control.sitl.devices import CORTEX_BOARD_MARKERS, CortexServer

PLACES = np.array(list(CORTEX_BOARD_MARKERS.values()))


def rotation(yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    cz, sz, cy, sy, cx, sx = (
        math.cos(yaw),
        math.sin(yaw),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(roll),
        math.sin(roll),
    )
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    return rz @ ry @ rx


def test_a_frame_written_by_hand_reads_back_with_its_markers_unseen_ones_and_delay() -> None:
    # Written field by field from the protocol's description, independently of frame_packet.
    payload = struct.pack("<ii", 41, 2)
    payload += b"wand\0" + struct.pack("<i", 2) + struct.pack("<6f", 1.0, 2.0, 3.0, 9999999.0, 9999999.0, 9999999.0)
    payload += (
        struct.pack("<i", 1) + struct.pack("<7d", *range(7)) + struct.pack("<i", 2) + struct.pack("<2d", 10.0, 20.0)
    )
    payload += b"board\0" + struct.pack("<i", 1) + struct.pack("<3f", 400.0, 500.0, 850.0) + struct.pack("<ii", 0, 0)
    payload += struct.pack("<i", 1) + struct.pack("<3f", 7.0, 8.0, 9.0)  # one unidentified marker
    payload += struct.pack("<ii", 2, 3) + struct.pack("<6h", *range(6))  # two analog channels, three samples
    payload += struct.pack("<ii", 1, 2) + struct.pack("<14f", *range(14))  # one force plate, two samples
    payload += struct.pack("<if", 5, 0.004)
    frame = parse_frame(struct.pack("<HH", 13, len(payload)) + payload)
    assert frame.number == 41
    assert frame.dofs == 2
    assert frame.delay_s == pytest.approx(0.004)
    np.testing.assert_allclose(frame.markers["wand"][0], [1.0, 2.0, 3.0])
    assert np.isnan(frame.markers["wand"][1]).all()
    np.testing.assert_allclose(frame.markers["board"][0], [400.0, 500.0, 850.0])
    with pytest.raises(ValueError, match="header says"):
        parse_frame(struct.pack("<HH", 13, len(payload) - 1) + payload)  # the header's size disagrees
    with pytest.raises(ValueError, match="ends inside a section"):
        parse_frame(struct.pack("<HH", 13, 20) + payload[:20])  # truncated inside the first body
    with pytest.raises(ValueError, match="a count of"):
        parse_frame(struct.pack("<HH", 13, 8) + struct.pack("<ii", 1, -3))


def test_frames_and_body_definitions_round_trip_in_either_width_of_degrees_of_freedom() -> None:
    defs = BodyDefs(
        (
            BodyDef("wand", ("tip", "end"), (("shaft", -1), ("cap", 0)), ("pitch",)),
            BodyDef("board", tuple(CORTEX_BOARD_MARKERS)),
        ),
        ("emg1",),
        2,
    )
    assert parse_body_defs(cortex.body_defs_packet(defs)) == defs
    markers = np.array([[1.0, 2.0, 3.0], [np.nan, np.nan, np.nan]])
    for width in (8, 4):
        data = cortex.frame_packet(
            9,
            [("wand", markers, 2, (0.5, 1.5)), ("board", PLACES * 1000.0, 0, ())],
            delay_s=0.002,
            unidentified=3,
            dof_bytes=width,
        )
        frame = parse_frame(data, width)
        np.testing.assert_allclose(frame.markers["board"], PLACES * 1000.0, rtol=1e-6)
        assert np.isnan(frame.markers["wand"][1]).all()
        assert frame.dofs == 2
        with pytest.raises(ValueError, match=r"ends inside a section|a count of|terminating zero"):
            parse_frame(data, 12 - width)  # read in the other width, the layout does not hold


def test_the_boards_pose_is_the_rigid_fit_of_its_markers_seen() -> None:
    rng = np.random.default_rng(3)
    rot, t = rotation(0.7, 0.05, -0.03), np.array([1.2, -0.4, 0.85])
    measured = PLACES @ rot.T + t
    got = fit_pose(PLACES, measured + rng.normal(0.0, 0.0002, measured.shape))
    assert got is not None
    r, p, rms = got
    np.testing.assert_allclose(r, rot, atol=2e-3)
    np.testing.assert_allclose(p, t, atol=1e-3)
    assert rms < 0.0005
    three = fit_pose(PLACES[:3], measured[:3])  # one marker hidden: three still give the pose
    assert three is not None
    np.testing.assert_allclose(three[1], t, atol=1e-9)
    assert fit_pose(PLACES[:2], measured[:2]) is None
    line = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [1.0, 0.0, 0.0]])
    assert fit_pose(line, line + 1.0) is None
    swapped = measured.copy()
    swapped[[0, 3]] = swapped[[3, 0]]  # two markers' labels swapped
    bad = fit_pose(PLACES, swapped)
    assert bad is not None
    assert bad[2] > 0.05


@pytest.fixture
def server() -> Iterator[CortexServer]:
    srv = CortexServer()
    yield srv
    srv.close()


def client_for(srv: CortexServer, **kwargs: Any) -> CortexClient:
    markers = {k: list(v) for k, v in CORTEX_BOARD_MARKERS.items()}
    options: dict[str, Any] = {
        "host": "127.0.0.1",
        "body": "board",
        "markers": markers,
        "request_port": srv.port,
        "multicast_port": srv.multicast_port,
        "interface": "127.0.0.1",
    }
    options["connect_wait_s"] = 0.05
    return CortexClient(**{**options, **kwargs})


def stream(srv: CortexServer, client: CortexClient, frames: int, position: np.ndarray, quat: np.ndarray) -> None:
    for i in range(frames):
        srv.publish(position, quat, (i + 1) / 200.0)
        time.sleep(0.002)
    deadline = time.monotonic() + 2.0
    while client.stats.frames + client.stats.dropped < frames and time.monotonic() < deadline:
        time.sleep(0.01)


def test_the_client_finds_cortex_checks_the_markerset_and_tracks_the_board(server: CortexServer) -> None:
    client = client_for(server)
    client.start()
    try:
        assert client.server == {"name": "comanip SITL Cortex", "version": "1.8.0.0"}
        rot = rotation(0.4)
        stream(server, client, 60, np.array([0.3, 0.1, 0.9]), matrix_to_quat(rot))
        pose = client.latest()
        assert pose is not None
        np.testing.assert_allclose(pose.position_m, [0.3, 0.1, 0.9], atol=1e-4)  # millimetres, as metres
        np.testing.assert_allclose(quat_to_matrix(pose.quaternion_xyzw, np.empty((3, 3))), rot, atol=1e-4)
        assert client.dof_bytes == 8  # the wand's degrees of freedom, read as the SDK's doubles
        assert client.stats.malformed == 0
        assert client.stats.frames >= 55
        server.untracked = True  # the board's markers unseen: no pose passed on, its last one ages
        before = client.stats.untracked
        stream(server, client, 10, np.array([0.3, 0.1, 0.9]), matrix_to_quat(rot))
        assert client.stats.untracked > before
        assert client.latest() is pose
        samples = client.drain()
        assert [s.seq for s in samples] == sorted(s.seq for s in samples)
        times = np.array([s.t for s in samples])
        assert np.all(np.diff(times) > 0.0)  # stamped by frame number: even, never bunched
    finally:
        client.stop()


def test_a_wrong_body_or_marker_or_a_silent_host_is_named(server: CortexServer) -> None:
    with pytest.raises(DeviceError, match=r"tracks no body 'table' \(it tracks: wand, board\)"):
        client_for(server, body="table").start()
    markers = {k: list(v) for k, v in CORTEX_BOARD_MARKERS.items()}
    markers["corner"] = [0.0, 0.2, 0.015]
    with pytest.raises(DeviceError, match=r"has no marker 'corner' in body 'board'"):
        client_for(server, markers=markers).start()
    silent = CortexClient(
        host="127.0.0.1",
        body="board",
        markers=markers,
        request_port=9,
        multicast_port=server.multicast_port,
        interface="127.0.0.1",
        connect_attempts=2,
        connect_wait_s=0.05,
    )
    with pytest.raises(DeviceError, match=r"did not answer 2 hello requests"):
        silent.start()
    with pytest.raises(DeviceError, match="three markers at least"):
        CortexClient(host="h", body="board", markers={"a": [0, 0, 0], "b": [1, 0, 0]})


def test_a_y_up_stream_in_metres_and_a_sender_packing_float_dofs_are_read() -> None:
    client = CortexClient(
        host="h",
        body="board",
        markers={k: list(v) for k, v in CORTEX_BOARD_MARKERS.items()},
        units="m",
        up_axis="y",
        clock=lambda: 0.0,
    )
    client.feed(
        cortex.body_defs_packet(
            BodyDefs((BodyDef("wand", ("tip",), (), ("a", "b")), BodyDef("board", tuple(CORTEX_BOARD_MARKERS))))
        ),
        0.0,
    )
    assert client._check_defs() is None
    world = PLACES + np.array([0.2, 0.3, 0.8])  # Z-up world, level board
    y_up = world @ np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]).T  # x, z, -y
    for n in range(1, 4):
        client.feed(
            cortex.frame_packet(n, [("wand", np.ones((1, 3)), 0, (1.0, 2.0)), ("board", y_up, 0, ())], dof_bytes=4),
            n / 200.0,
        )
    assert client.dof_bytes == 4
    assert client.stats.malformed == 0
    pose = client.latest()
    assert pose is not None
    np.testing.assert_allclose(pose.position_m, [0.2, 0.3, 0.8], atol=1e-5)
    np.testing.assert_allclose(pose.quaternion_xyzw, [0.0, 0.0, 0.0, 1.0], atol=1e-5)
    swapped = y_up.copy()
    swapped[[0, 3]] = swapped[[3, 0]]
    client.feed(
        cortex.frame_packet(4, [("wand", np.ones((1, 3)), 0, (1.0, 2.0)), ("board", swapped, 0, ())], dof_bytes=4), 0.02
    )
    assert client.stats.poor_fit == 1  # a fit this poor is no pose of the board
    assert client.latest() is pose


def _config(mocap: dict[str, Any]) -> dict[str, Any]:
    netft = {"host": "127.0.0.1"}
    return {"netft": {"left": netft, "right": netft}, "mocap": mocap, "ros": {"url": "ws://127.0.0.1:9090"}}


def test_cortex_is_chosen_and_checked_in_hardware_toml() -> None:
    markers = {k: list(v) for k, v in CORTEX_BOARD_MARKERS.items()}
    cfg = hardware_config(_config({"system": "cortex", "host": "10.0.0.2", "body": "board", "markers": markers}))
    assert cfg.mocap["units"] == "mm"
    assert cfg.mocap["up_axis"] == "z"
    assert cfg.mocap["frame_rate_hz"] == 200.0
    cases: list[tuple[dict[str, Any], str]] = [
        ({"system": "cortex", "host": "h", "body": "board"}, r"hardware.mocap.markers is required"),
        (
            {
                "system": "cortex",
                "host": "h",
                "body": "board",
                "markers": {"a": [0, 0, 0], "b": [1, 0, 0], "c": [2, 0, 0]},
            },
            r"hardware.mocap.markers: the board needs three markers at least",
        ),
        (
            {"system": "cortex", "host": "h", "body": "board", "markers": {**markers, "x": [1, 2]}},
            r"marker 'x' must be \[x, y, z\]",
        ),
        (
            {"system": "cortex", "host": "h", "body": "board", "markers": markers, "rigid_body_id": 1},
            r"unknown key\(s\) rigid_body_id",
        ),
        (
            {"system": "cortex", "host": "h", "body": "board", "markers": markers, "units": "cm"},
            r"units must be 'mm' or 'm'",
        ),
        (
            {"system": "cortex", "host": "h", "body": "board", "markers": markers, "frame_rate_hz": 20},
            r"frame_rate_hz must be Cortex's capture rate",
        ),
        ({"system": "vicon", "host": "h"}, r"unknown 'vicon'; known: natnet, cortex"),
    ]
    for mocap, message in cases:
        with pytest.raises(ConfigError, match=message):
            hardware_config(_config(mocap))
