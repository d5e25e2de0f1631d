"""The running fleet on a Foxglove WebSocket (foxglove-sdk's server): its channels advertised with
their protobuf schemas (Foxglove's own), and the rovers' transforms, decoded with the message
classes of foxglove-schemas-protobuf, at the positions the base heard."""

import base64
import json
import struct

import numpy as np
import pytest

from roverbed.experiments.fleet import free_port
from roverbed.fleet.base import BaseStation
from roverbed.fleet.messages import RoverState
from roverbed.sim.scenario import load_scenario

from fleetprocs import FakeBus, write_mission

pytest.importorskip("foxglove")
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms  # noqa: E402
from google.protobuf import descriptor_pb2  # noqa: E402
ROVERS = [dict(id=3, x=2.0, y=2.0, h=0.0, wp="[[3.0, 2.0]]"), dict(id=8, x=2.0, y=4.0, h=0.0, wp="[[3.0, 4.0]]")]


def test_the_fleet_is_published_as_foxglove_channels_with_the_rovers_transforms(tmp_path):
    import time

    from websockets.sync.client import connect

    from roverbed.view.foxglove_live import FoxgloveLive

    bus = FakeBus()
    bus.reasons = []
    base = BaseStation(bus, load_scenario(str(write_mission(tmp_path / "m.toml", ROVERS))), tmp_path / "out",
                       lead_s=0.0)
    for rid, y in ((3, 2.5), (8, 4.5)):
        bus.handlers["roverbed/t/rover/*/state"](f"roverbed/t/rover/{rid}/state", RoverState(
            rid, time.time(), np.array([2.25, y]), np.zeros(2), 0.0, "running", "ok", 0.01, base.plan_id(rid), 0, 1,
            0.25, 0.0, 0.0))
    live = FoxgloveLive(base, port=free_port())
    try:
        with connect(f"ws://127.0.0.1:{live.port}", subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
            channels = {}
            while not {"/foxglove/scene", "/foxglove/tf"} <= set(channels):
                m = ws.recv(timeout=10)
                if isinstance(m, str) and json.loads(m)["op"] == "advertise":
                    channels.update({c["topic"]: c for c in json.loads(m)["channels"]})
            tf = channels["/foxglove/tf"]
            assert tf["schemaName"] == "foxglove.FrameTransforms" and tf["encoding"] == "protobuf"
            assert tf["schemaEncoding"] == "protobuf"
            names = {f"{f.package}.{m.name}" for f in descriptor_pb2.FileDescriptorSet.FromString(
                base64.b64decode(tf["schema"])).file for m in f.message_type}
            assert {"foxglove.FrameTransforms", "foxglove.FrameTransform"} <= names
            msg = None
            for sub in (1, 2, 3):  # the server may take an instant to know a channel it just advertised
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sub, "channelId": tf["id"]}]}))
                t_end = time.monotonic() + 2.0
                while msg is None and time.monotonic() < t_end:
                    try:
                        m = ws.recv(timeout=0.5)
                    except TimeoutError:
                        continue
                    if isinstance(m, bytes) and m[0] == 1 and struct.unpack_from("<I", m, 1)[0] == sub:
                        msg = FrameTransforms.FromString(m[13:])  # opcode, subscription id, log time, message
                if msg is not None:
                    break
            assert msg is not None, "no transforms on the subscription"
    finally:
        live.stop()
        base.writer.close()
    got = {t.child_frame_id: (t.translation.x, t.translation.y) for t in msg.transforms}
    assert got == {"rover/3": (2.25, 2.5), "rover/8": (2.25, 4.5)}
