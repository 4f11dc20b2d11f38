"""A recorded trial as an MCAP file, for Foxglove and the ROS tools (``mcap``, Foxglove's
well-known schemas, protobuf-encoded; what has no well-known schema is JSON with a JSON Schema).

Topics:

- ``/tf``: ``foxglove.FrameTransform``, ``world`` to ``board`` at each motion-capture sample and
  ``world`` to ``base`` at each base pose (the base on the floor, turned by its yaw): Foxglove's
  3D panel draws both frames.
- ``/board/pose``: ``foxglove.PoseInFrame`` in ``world`` (the same samples, for plots).
- ``/ft/left/force``, ``/ft/left/torque``, ``/ft/right/...``: ``foxglove.Vector3``, N and N·m, each
  sensor's reading as the trial file records it.
- ``/robot/joint_states``: ``foxglove.JointStates``, Baxter's 14 joints (rad, rad/s, N·m).
- ``/controller/mode`` and ``/safety``: ``foxglove.Log`` (INFO and WARNING): the controller's
  modes as they changed, the safety layer's events.
- Every other channel (the controller's and the base's commanded twists, Baxter's joint commands
  on hardware, the simulated leader's state): ``/comanip/<channel>``, JSON, one object a sample
  with the downloads' column names and units (``vx_mps``, ``cmd_left_s0_nm_or_rad``, ...).

A message's log time is the trial's start plus its sample time (``start_ns``: the attempt's
start in UTC where the server knows it, else 0, the trial's own clock). The trial's description
is the MCAP metadata record ``comanip.trial`` (each value as JSON text).

    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory
    with open("P-1234-t03-a1.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(topics=["/tf"]):
            ...
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.JointState_pb2 import JointState
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.message import Message
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from control.runtime.channels import JOINT_NAMES, unit_name
from server.analysis.series import AnalysisError
from server.analysis.trialfile import load_recorded

MEDIA_TYPE = "application/x-mcap"
PROFILE = ""  # neither ros1 nor ros2: Foxglove's own schemas
WORLD, BOARD, BASE = "world", "board", "base"


def _stamp(ns: int) -> Timestamp:
    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


class _Out:
    """The MCAP writer with one schema and channel per message type and topic."""

    def __init__(self, stream: io.BytesIO) -> None:
        self.writer = Writer(stream, compression=CompressionType.ZSTD)
        self.writer.start(profile=PROFILE, library="comanip")
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}

    def _channel(self, topic: str, encoding: str, schema_id: int) -> int:
        if topic not in self.channels:
            self.channels[topic] = self.writer.register_channel(
                topic=topic, message_encoding=encoding, schema_id=schema_id
            )
        return self.channels[topic]

    def proto(self, topic: str, message: Message, ns: int) -> None:
        name = message.DESCRIPTOR.full_name
        if name not in self.schemas:
            self.schemas[name] = register_schema(self.writer, type(message))
        channel = self._channel(topic, "protobuf", self.schemas[name])
        self.writer.add_message(channel, log_time=ns, publish_time=ns, data=message.SerializeToString())

    def json(self, topic: str, columns: list[str], values: dict[str, Any], ns: int) -> None:
        key = "json:" + topic
        if key not in self.schemas:
            schema = {
                "title": f"comanip {topic}",
                "type": "object",
                "properties": {c: {"type": ["number", "null"]} for c in columns},
            }
            self.schemas[key] = self.writer.register_schema(
                name=topic.strip("/").replace("/", "."), encoding="jsonschema", data=json.dumps(schema).encode()
            )
        channel = self._channel(topic, "json", self.schemas[key])
        self.writer.add_message(channel, log_time=ns, publish_time=ns, data=json.dumps(values).encode())


def _times(t: np.ndarray, start_ns: int) -> Iterator[int]:
    for value in np.asarray(t, dtype=float):
        yield start_ns + max(0, round(float(value) * 1e9))


def _number(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None  # NaN travels as null in JSON


def encode_mcap(path: str | Path, *, start_ns: int = 0) -> bytes:
    """The trial file at ``path`` as MCAP bytes (see the module docstring).

    Raises:
        AnalysisError: no trial file there, or one that cannot be read.
    """
    trial = load_recorded(path)
    stream = io.BytesIO()
    out = _Out(stream)
    channels = trial.channels
    if "mocap" in channels:
        m = channels["mocap"]
        for i, ns in enumerate(_times(m["t"], start_ns)):
            position = Vector3(x=float(m["x"][i]), y=float(m["y"][i]), z=float(m["z"][i]))
            rotation = Quaternion(x=float(m["qx"][i]), y=float(m["qy"][i]), z=float(m["qz"][i]), w=float(m["qw"][i]))
            out.proto(
                "/tf",
                FrameTransform(
                    timestamp=_stamp(ns),
                    parent_frame_id=WORLD,
                    child_frame_id=BOARD,
                    translation=position,
                    rotation=rotation,
                ),
                ns,
            )
            out.proto(
                "/board/pose",
                PoseInFrame(
                    timestamp=_stamp(ns),
                    frame_id=WORLD,
                    pose=Pose(position=Vector3(x=position.x, y=position.y, z=position.z), orientation=rotation),
                ),
                ns,
            )
    if "base_pose" in channels:
        b = channels["base_pose"]
        for i, ns in enumerate(_times(b["t"], start_ns)):
            half = float(b["yaw"][i]) / 2.0
            out.proto(
                "/tf",
                FrameTransform(
                    timestamp=_stamp(ns),
                    parent_frame_id=WORLD,
                    child_frame_id=BASE,
                    translation=Vector3(x=float(b["x"][i]), y=float(b["y"][i]), z=0.0),
                    rotation=Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half)),
                ),
                ns,
            )
    for side in ("left", "right"):
        ft = channels.get(f"ft_{side}")
        if ft is None:
            continue
        for i, ns in enumerate(_times(ft["t"], start_ns)):
            out.proto(
                f"/ft/{side}/force", Vector3(x=float(ft["fx"][i]), y=float(ft["fy"][i]), z=float(ft["fz"][i])), ns
            )
            out.proto(
                f"/ft/{side}/torque", Vector3(x=float(ft["tx"][i]), y=float(ft["ty"][i]), z=float(ft["tz"][i])), ns
            )
    if "joints" in channels:
        j = channels["joints"]
        columns = [(n, j[f"q_{n}"], j[f"qd_{n}"], j[f"tau_{n}"]) for n in JOINT_NAMES]
        for i, ns in enumerate(_times(j["t"], start_ns)):
            joints = [
                JointState(name=n, position=float(q[i]), velocity=float(qd[i]), effort=float(tau[i]))
                for n, q, qd, tau in columns
            ]
            out.proto("/robot/joint_states", JointStates(timestamp=_stamp(ns), joints=joints), ns)
    for name, cols in channels.items():
        if name in ("mocap", "base_pose", "ft_left", "ft_right", "joints"):
            continue
        names = [c for c in cols if c not in ("t", "seq")]
        labels = [unit_name(c) for c in names]
        for i, ns in enumerate(_times(cols["t"], start_ns)):
            values = {label: _number(float(cols[c][i])) for c, label in zip(names, labels, strict=True)}
            out.json(f"/comanip/{name}", labels, values, ns)
    for name, rows in trial.texts.items():
        topic, level = ("/safety", Log.WARNING) if name == "safety" else ("/controller/mode", Log.INFO)
        topic = topic if name in ("safety", "mode") else f"/comanip/{name}"
        for t_s, text in rows:
            ns = start_ns + max(0, round(float(t_s) * 1e9))
            out.proto(topic, Log(timestamp=_stamp(ns), level=level, message=text, name=name), ns)
    out.writer.add_metadata("comanip.trial", {str(k): json.dumps(v, default=str) for k, v in trial.metadata.items()})
    out.writer.finish()
    return stream.getvalue()


__all__ = ["MEDIA_TYPE", "AnalysisError", "encode_mcap"]
