"""The Foxglove topics of a run log: read back with the mcap library's own reader, every message
checked against the message definitions foxglove-sdk ships (its protobuf descriptors, in
Foxglove's JSON form: a time is {sec, nsec}, an enum its number), one scene entity per rover, and
the transforms at the true poses the log's own /rover/truth holds."""

import json
import math

import numpy as np
import pytest

from roverbed.runlog import read_log
from roverbed.runlog.foxglove import SCHEMAS, TF_RATE_HZ
from roverbed.sim import simulate
from roverbed.sim.scenario import load_scenario

pytest.importorskip("google.protobuf")
fg = pytest.importorskip("foxglove.messages")
from google.protobuf import descriptor_pb2, descriptor_pool  # noqa: E402
from google.protobuf.descriptor import FieldDescriptor as F  # noqa: E402

MISSION = """
name = "fox"
duration_s = 6.0
seed = 2
room = "default"
[controller]
speed_mps = 0.25
[[rover]]
id = 4
start = [2.0, 2.0, 0.0]
waypoints = [[4.0, 2.0], [4.0, 3.0]]
[[rover]]
id = 9
start = [2.0, 5.0, 0.0]
waypoints = [[4.0, 5.0]]
[[rover]]
id = 11
start = [2.0, 8.0, 0.0]
waypoints = [[4.0, 8.0]]
"""

_INTS = {F.TYPE_INT32, F.TYPE_INT64, F.TYPE_UINT32, F.TYPE_UINT64, F.TYPE_SINT32, F.TYPE_SINT64, F.TYPE_FIXED32,
         F.TYPE_FIXED64, F.TYPE_SFIXED32, F.TYPE_SFIXED64}


def sdk_descriptor(name: str):
    """The message descriptor of ``name`` ("foxglove.SceneUpdate") from the SDK's own schema."""
    schema = getattr(fg, name.split(".")[1]).get_schema()
    assert schema.name == name and schema.encoding == "protobuf"
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(bytes(schema.data)).file:
        pool.Add(f)
    return pool.FindMessageTypeByName(name)


def check(msg, desc, where="") -> None:
    """``msg`` (decoded JSON) is a ``desc`` message with every field given, each of its type."""
    assert isinstance(msg, dict), where
    fields = {f.name: f for f in desc.fields}
    assert set(msg) == set(fields), f"{where}: fields {sorted(set(msg) ^ set(fields))}"
    for name, f in fields.items():
        values = msg[name] if f.is_repeated else [msg[name]]
        assert isinstance(values, list), f"{where}.{name}: expected a list"
        for v in values:
            value(v, f, f"{where}.{name}")


def value(v, f, where: str) -> None:
    if f.message_type is not None:
        if f.message_type.full_name in ("google.protobuf.Timestamp", "google.protobuf.Duration"):
            assert set(v) == {"sec", "nsec"} and all(isinstance(v[k], int) for k in v), where
            assert 0 <= v["nsec"] < 1_000_000_000, where
        else:
            check(v, f.message_type, where)
    elif f.type in (F.TYPE_DOUBLE, F.TYPE_FLOAT):
        assert isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v), where
    elif f.type == F.TYPE_STRING or f.type == F.TYPE_BYTES:
        assert isinstance(v, str), where
    elif f.type == F.TYPE_BOOL:
        assert isinstance(v, bool), where
    elif f.type == F.TYPE_ENUM:
        assert isinstance(v, int) and v in f.enum_type.values_by_number, where
    else:
        assert f.type in _INTS and isinstance(v, int) and not isinstance(v, bool), where


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from mcap.reader import make_reader

    d = tmp_path_factory.mktemp("fox")
    (d / "m.toml").write_text(MISSION)
    simulate(load_scenario(d / "m.toml"), d / "run.mcap")  # what `roverbed run` records
    with open(d / "run.mcap", "rb") as f:
        msgs = [(s, c, m) for s, c, m in make_reader(f).iter_messages() if c.topic.startswith("/foxglove/")]
    return d / "run.mcap", msgs


def test_every_foxglove_message_is_one_the_sdk_defines(run):
    _, msgs = run
    assert {c.topic for _, c, _ in msgs} == {"/foxglove/scene", "/foxglove/tf", "/foxglove/rover/4/trail",
                                             "/foxglove/rover/9/trail", "/foxglove/rover/11/trail"}
    descriptors = {}
    for s, c, m in msgs:
        assert s.encoding == "jsonschema" and c.message_encoding == "json"
        assert json.loads(s.data) == SCHEMAS[s.name]  # the registered schema is roverbed's declaration
        desc = descriptors.setdefault(s.name, sdk_descriptor(s.name))
        check(json.loads(m.data), desc, c.topic)
    assert set(descriptors) == {"foxglove.SceneUpdate", "foxglove.FrameTransforms", "foxglove.PosesInFrame"}


def test_the_scene_has_one_entity_per_rover_and_a_plan_each(run):
    _, msgs = run
    first = json.loads(next(m.data for _, c, m in msgs if c.topic == "/foxglove/scene"))
    ids = [e["id"] for e in first["entities"]]
    assert sorted(i for i in ids if i.startswith("rover/")) == ["rover/11", "rover/4", "rover/9"]
    assert len(ids) == len(set(ids)) and {"room", "transmitters", "plan/4", "plan/9", "plan/11"} <= set(ids)
    plan4 = next(e for e in first["entities"] if e["id"] == "plan/4")
    assert [(p["x"], p["y"]) for p in plan4["lines"][0]["points"]] == [(4.0, 2.0), (4.0, 3.0)]
    rover = next(e for e in first["entities"] if e["id"] == "rover/9")
    assert rover["frame_id"] == "rover/9" and rover["frame_locked"]  # moved by its transform


def test_transforms_are_at_their_rate_at_the_true_poses(run):
    path, msgs = run
    tf = [(m.log_time / 1e9, json.loads(m.data)) for _, c, m in msgs if c.topic == "/foxglove/tf"]
    times = np.array([t for t, _ in tf])
    assert np.diff(times).min() >= 1 / TF_RATE_HZ - 1e-9 and len(tf) == pytest.approx(6.0 * TF_RATE_HZ, abs=2)
    truth = read_log(path).table("/rover/truth")
    for t, m in tf[::7]:
        k = int(np.flatnonzero(np.isclose(truth["t"], t))[0])
        for tr in m["transforms"]:
            j = list(truth["rover"][k]).index(int(tr["child_frame_id"].split("/")[1]))
            assert tr["parent_frame_id"] == "world"
            assert tr["translation"]["x"] == pytest.approx(truth["x"][k, j], abs=5e-4)  # to the mm
            assert tr["translation"]["y"] == pytest.approx(truth["y"][k, j], abs=5e-4)
            yaw = 2 * math.atan2(tr["rotation"]["z"], tr["rotation"]["w"])
            assert math.remainder(yaw - truth["heading"][k, j], 2 * math.pi) == pytest.approx(0.0, abs=5e-5)


def test_the_run_log_reader_leaves_the_foxglove_topics_out(run):
    path, _ = run
    assert not [t for t in read_log(path).topics if t.startswith("/foxglove/")]


def test_the_base_records_the_rovers_estimates_as_foxglove_transforms_through_the_segments_merge(tmp_path):
    from mcap.reader import make_reader

    from roverbed.fleet.base import BaseStation, merge_segments
    from roverbed.fleet.messages import RoverState

    from fleetprocs import FakeBus

    (tmp_path / "m.toml").write_text(MISSION)
    bus = FakeBus()
    bus.reasons = []
    now = [1000.0]
    base = BaseStation(bus, load_scenario(tmp_path / "m.toml"), tmp_path / "out", lead_s=1.0, clock=lambda: now[0])
    on_state = bus.handlers["roverbed/t/rover/*/state"]
    for k in range(3):
        now[0] = 1001.0 + 0.2 * k
        for j, rid in enumerate((4, 9, 11)):
            on_state(f"roverbed/t/rover/{rid}/state", RoverState(
                rid, now[0], np.array([2.0 + 0.1 * k, 2.0 + 3 * j]), np.zeros(2), 0.25 * j, "running", "ok", 0.01,
                base.plan_id(rid), 0, 1, 0.25, 0.0, 0.0))
        base.record()
    base.writer.close()
    merge_segments(tmp_path / "out")
    with open(tmp_path / "out" / "run.mcap", "rb") as f:
        msgs = [(c.topic, m.log_time / 1e9, json.loads(m.data)) for _, c, m in make_reader(f).iter_messages()
                if c.topic.startswith("/foxglove/")]
    scene = next(m for topic, _, m in msgs if topic == "/foxglove/scene")
    check(scene, sdk_descriptor("foxglove.SceneUpdate"), "scene")
    assert sorted(e["id"] for e in scene["entities"] if e["id"].startswith("rover/")) == ["rover/11", "rover/4",
                                                                                          "rover/9"]
    tf = [(t, m) for topic, t, m in msgs if topic == "/foxglove/tf"]
    assert [round(t, 6) for t, _ in tf] == [0.0, 0.2, 0.4]  # s since t0 = 1001, each batch 0.2 s apart
    for k, (_, m) in enumerate(tf):
        check(m, sdk_descriptor("foxglove.FrameTransforms"), "tf")
        got = {tr["child_frame_id"]: (tr["translation"]["x"], tr["translation"]["y"]) for tr in m["transforms"]}
        assert got == {f"rover/{rid}": (pytest.approx(2.0 + 0.1 * k), pytest.approx(2.0 + 3 * j))
                       for j, rid in enumerate((4, 9, 11))}
