"""The Foxglove topics of a run log: read back with the mcap library's own reader, every message
decoded three ways — with the message classes of foxglove-schemas-protobuf, with the schema the
log itself carries (as Foxglove decodes it) and with the descriptors foxglove-sdk ships — to the
same message and no field any of them does not know; one scene entity per rover, the transforms
and the trails at the true poses the log's own /rover/truth holds; and logs written before (their
Foxglove topics JSON) still read and merge as they were."""

import json
import math

import numpy as np
import pytest

from roverbed.runlog import RunLogWriter, read_log
from roverbed.runlog.foxglove import TF_RATE_HZ, TRAIL_EVERY_S, foxglove_records
from roverbed.sim import simulate
from roverbed.sim.scenario import load_scenario

pytest.importorskip("google.protobuf")
fg = pytest.importorskip("foxglove.messages")
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms  # noqa: E402
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate  # noqa: E402
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory  # noqa: E402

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

CLASSES = {"foxglove.SceneUpdate": SceneUpdate, "foxglove.FrameTransforms": FrameTransforms}


def pool_class(data: bytes, name: str):
    """The message class of ``name`` in the serialized FileDescriptorSet ``data``, a pool of its own."""
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(bytes(data)).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def sdk_class(name: str):
    """The message class of ``name`` ("foxglove.SceneUpdate") from the SDK's own schema."""
    schema = getattr(fg, name.split(".")[1]).get_schema()
    assert schema.name == name and schema.encoding == "protobuf"
    return pool_class(schema.data, name)


def decode(cls, data: bytes):
    """``data`` as a ``cls`` message, every field of it one ``cls`` knows (none left unknown)."""
    msg = cls.FromString(data)
    size = msg.ByteSize()
    msg.DiscardUnknownFields()
    assert msg.ByteSize() == size, "fields the schema does not define"
    return msg


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from mcap.reader import make_reader

    d = tmp_path_factory.mktemp("fox")
    (d / "m.toml").write_text(MISSION)
    simulate(load_scenario(d / "m.toml"), d / "run.mcap")  # what `roverbed run` records
    with open(d / "run.mcap", "rb") as f:
        msgs = [(s, c, m) for s, c, m in make_reader(f).iter_messages() if c.topic.startswith("/foxglove/")]
    return d / "run.mcap", msgs


def test_every_foxglove_message_decodes_alike_with_the_package_classes_the_log_schema_and_the_sdk(run):
    _, msgs = run
    assert {c.topic for _, c, _ in msgs} == {"/foxglove/scene", "/foxglove/tf", "/foxglove/trails"}
    sdk, own = {}, {}
    for s, c, m in msgs:
        assert s.encoding == "protobuf" and c.message_encoding == "protobuf"
        a = decode(CLASSES[s.name], m.data)
        b = decode(own.setdefault(s.id, pool_class(s.data, s.name)), m.data)
        d = decode(sdk.setdefault(s.name, sdk_class(s.name)), m.data)
        assert a.SerializeToString(deterministic=True) == b.SerializeToString(deterministic=True) \
            == d.SerializeToString(deterministic=True), c.topic
    assert set(sdk) == {"foxglove.SceneUpdate", "foxglove.FrameTransforms"}


def scene0(msgs):
    return decode(SceneUpdate, next(m.data for _, c, m in msgs if c.topic == "/foxglove/scene"))


def test_the_scene_has_one_entity_per_rover_and_a_plan_each(run):
    path, msgs = run
    first = scene0(msgs)
    ids = [e.id for e in first.entities]
    assert sorted(i for i in ids if i.startswith("rover/")) == ["rover/11", "rover/4", "rover/9"]
    assert len(ids) == len(set(ids)) and {"room", "transmitters", "plan/4", "plan/9", "plan/11"} <= set(ids)
    plan4 = next(e for e in first.entities if e.id == "plan/4")
    assert [(p.x, p.y) for p in plan4.lines[0].points] == [(4.0, 2.0), (4.0, 3.0)]  # the mission's waypoints
    assert [(s.pose.position.x, s.pose.position.y) for s in plan4.spheres] == [(4.0, 2.0), (4.0, 3.0)]
    assert plan4 == plan_entity("plan/4", [(4.0, 2.0), (4.0, 3.0)])
    rover = next(e for e in first.entities if e.id == "rover/9")
    assert rover.frame_id == "rover/9" and rover.frame_locked  # moved by its transform
    assert [t.text for t in rover.texts] == ["9"] and len(rover.cubes) == 1 and len(rover.arrows) == 1
    room = next(e for e in first.entities if e.id == "transmitters")
    tx = sorted(tuple(float(v) for v in t.position) for t in load_scenario(path.parent / "m.toml").room.transmitters)
    assert sorted((s.pose.position.x, s.pose.position.y, s.pose.position.z) for s in room.spheres) == tx


def plan_entity(eid, waypoints):
    """A plan's entity as the protobuf classes build it: a line through the waypoints, a sphere on each."""
    from foxglove_schemas_protobuf.Color_pb2 import Color
    from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
    from foxglove_schemas_protobuf.Point3_pb2 import Point3
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
    from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
    from google.protobuf.timestamp_pb2 import Timestamp

    grey = Color(r=0.8, g=0.8, b=0.8, a=0.6)
    still = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
    return SceneEntity(
        timestamp=Timestamp(), frame_id="world", id=eid,
        lines=[LinePrimitive(type=LinePrimitive.LINE_STRIP, pose=Pose(position=Vector3(), orientation=still),
                             thickness=0.02, points=[Point3(x=x, y=y, z=0.01) for x, y in waypoints], color=grey)],
        spheres=[SpherePrimitive(pose=Pose(position=Vector3(x=x, y=y, z=0.01), orientation=still),
                                 size=Vector3(x=0.12, y=0.12, z=0.12), color=grey) for x, y in waypoints])


def truth_row(truth, t):
    return int(np.flatnonzero(np.isclose(truth["t"], t, atol=1e-9))[0])


def test_transforms_are_at_their_rate_at_the_true_poses(run):
    path, msgs = run
    tf = [(m.log_time / 1e9, decode(FrameTransforms, m.data)) for _, c, m in msgs if c.topic == "/foxglove/tf"]
    times = np.array([t for t, _ in tf])
    assert np.diff(times).min() >= 1 / TF_RATE_HZ - 1e-9 and len(tf) == pytest.approx(6.0 * TF_RATE_HZ, abs=2)
    truth = read_log(path).table("/rover/truth")
    for t, m in tf:
        k = truth_row(truth, t)
        assert [tr.child_frame_id for tr in m.transforms] == [f"rover/{r}" for r in truth["rover"][k]]
        for j, tr in enumerate(m.transforms):
            assert tr.parent_frame_id == "world"
            assert tr.timestamp.seconds * 10 ** 9 + tr.timestamp.nanos == round(t * 1e9)
            assert (tr.translation.x, tr.translation.y) == (truth["x"][k, j], truth["y"][k, j])  # float64 as is
            yaw = 2 * math.atan2(tr.rotation.z, tr.rotation.w)   # the log's heading is float32: 0.12 µrad at π
            assert math.remainder(yaw - truth["heading"][k, j], 2 * math.pi) == pytest.approx(0.0, abs=2e-7)
            assert (tr.rotation.x, tr.rotation.y) == (0.0, 0.0)


def test_the_trails_are_one_message_a_period_each_rover_a_line_through_its_true_positions_once_a_second(run):
    path, msgs = run
    truth = read_log(path).table("/rover/truth")
    trails = [(m.log_time / 1e9, decode(SceneUpdate, m.data)) for _, c, m in msgs if c.topic == "/foxglove/trails"]
    assert len(trails) == 2  # at 5 s and at the run's end
    for t, m in trails:
        assert sorted(e.id for e in m.entities) == ["trail/11", "trail/4", "trail/9"]
        for e in m.entities:
            rover = int(e.id.split("/")[1])
            assert e.frame_id == "world" and e.timestamp.seconds + e.timestamp.nanos / 1e9 == pytest.approx(t)
            (line,) = e.lines
            assert line.type == line.LINE_STRIP and len(line.points) == int(t + 1e-9) + 1  # at 0, 1, 2, … s
            for sec, p in enumerate(line.points):
                k = truth_row(truth, float(sec))
                j = list(truth["rover"][k]).index(rover)
                assert abs(p.x - truth["x"][k, j]) <= 1e-6 and abs(p.y - truth["y"][k, j]) <= 1e-6
    assert trails[0][0] == pytest.approx(TRAIL_EVERY_S)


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
        msgs = [(c.topic, m.log_time / 1e9, decode(CLASSES[s.name], m.data))
                for s, c, m in make_reader(f).iter_messages() if c.topic.startswith("/foxglove/")]
    scene = next(m for topic, _, m in msgs if topic == "/foxglove/scene")
    assert sorted(e.id for e in scene.entities if e.id.startswith("rover/")) == ["rover/11", "rover/4", "rover/9"]
    tf = [(t, m) for topic, t, m in msgs if topic == "/foxglove/tf"]
    assert [round(t, 6) for t, _ in tf] == [0.0, 0.2, 0.4]  # s since t0 = 1001, each batch 0.2 s apart
    for k, (_, m) in enumerate(tf):
        got = {tr.child_frame_id: (tr.translation.x, tr.translation.y) for tr in m.transforms}
        assert got == {f"rover/{rid}": (pytest.approx(2.0 + 0.1 * k), pytest.approx(2.0 + 3 * j))
                       for j, rid in enumerate((4, 9, 11))}


OLD_TF = {"transforms": [{"timestamp": {"sec": 0, "nsec": 0}, "parent_frame_id": "world", "child_frame_id": "rover/4",
                          "translation": {"x": 1.0, "y": 2.0, "z": 0.15},
                          "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}]}


def write_old_log(path):
    """A log as roverbed wrote it before: the Foxglove topics JSON, with a JSON schema."""
    schema = ("foxglove.FrameTransforms", "jsonschema", b'{"type": "object"}', "json")
    with RunLogWriter(path) as w:
        w.write("/rover/truth", 0.0, rover=[4], time=[0.0], x=[1.0], y=[2.0], heading=[0.0])
        w.write_foxglove_raw("/foxglove/tf", 0.0, json.dumps(OLD_TF).encode(), schema)
    return schema


def test_a_log_with_json_foxglove_topics_still_reads_and_its_messages_keep_their_schema(tmp_path):
    schema = write_old_log(tmp_path / "old.mcap")
    lg = read_log(tmp_path / "old.mcap")
    assert list(lg.topics) == ["/rover/truth"] and lg.table("/rover/truth")["x"].tolist() == [[1.0]]
    (topic, ns, data, got), = foxglove_records(tmp_path / "old.mcap")
    assert (topic, ns, json.loads(data), got) == ("/foxglove/tf", 0, OLD_TF, schema)


def test_a_merge_of_segments_written_before_keeps_their_json_foxglove_messages(tmp_path):
    from roverbed.fleet.base import merge_segments

    (tmp_path / "out").mkdir()
    schema = write_old_log(tmp_path / "out" / "base-000.mcap")
    merged = merge_segments(tmp_path / "out")
    (topic, _, data, got), = foxglove_records(merged)
    assert (topic, json.loads(data), got) == ("/foxglove/tf", OLD_TF, schema)


class Collect:
    """A writer that keeps what the recorder writes."""

    def __init__(self):
        self.msgs = []

    def write_foxglove_raw(self, topic, t, data, schema=None):
        self.msgs.append((topic, t, data))


@pytest.mark.parametrize("t", [0.0, 0.25, 3.0, 1.7e9 + 0.123456789])  # seconds, nanos: none, one, both
def test_a_transform_batch_leaves_out_the_rovers_without_a_pose_and_holds_the_others_exactly(t):
    from roverbed.runlog.foxglove import FoxgloveRecorder

    rng = np.random.default_rng(3)
    ids = np.array([1, 22, 333, 4444, 55555, 999999])
    x, y, h = rng.normal(size=(3, ids.size)) * 10
    x[2], y[4], h[5] = np.nan, np.nan, np.nan   # 333 and 55555 without a position, 999999 without a heading
    w = Collect()
    FoxgloveRecorder(w, ids).poses(t, x, y, h)
    (data,) = [d for topic, _, d in w.msgs if topic == "/foxglove/tf"]
    m = decode(FrameTransforms, data)
    assert [tr.child_frame_id for tr in m.transforms] == ["rover/1", "rover/22", "rover/4444", "rover/999999"]
    ns = round(t * 1e9)
    for tr, j in zip(m.transforms, [0, 1, 3, 5]):
        assert (tr.timestamp.seconds, tr.timestamp.nanos) == divmod(ns, 10 ** 9)
        assert (tr.translation.x, tr.translation.y, tr.translation.z) == (x[j], y[j], 0.15)
        yaw = 0.0 if j == 5 else h[j]
        assert (tr.rotation.z, tr.rotation.w) == (math.sin(yaw / 2), math.cos(yaw / 2))


def test_a_thousand_rovers_transforms_come_at_most_tf_per_s_a_second_and_a_trail_leaves_out_an_unseen_rover():
    from roverbed.runlog.foxglove import TF_PER_S, FoxgloveRecorder

    ids = np.arange(1000)
    w = Collect()
    rec = FoxgloveRecorder(w, ids)
    x = np.linspace(0.0, 9.0, 1000)
    for k in range(101):   # 20 Hz pose batches for 5 s
        y = np.full(1000, 0.01 * k)
        y[7] = np.nan if k == 40 else y[7]   # rover 7 unseen at 2 s
        rec.poses(0.05 * k, x, y, np.zeros(1000))
    tf = [t for topic, t, _ in w.msgs if topic == "/foxglove/tf"]
    assert TF_PER_S / 1000 == 5.0 and np.allclose(tf, np.arange(26) * 0.2)
    (t, data), = [(t, d) for topic, t, d in w.msgs if topic == "/foxglove/trails"]
    ents = {e.id: e for e in decode(SceneUpdate, data).entities}
    assert t == pytest.approx(5.0) and len(ents) == 1000
    assert [(p.x, p.y) for p in ents["trail/3"].lines[0].points] == [(x[3], 0.01 * k) for k in range(0, 101, 20)]
    assert [p.y for p in ents["trail/7"].lines[0].points] == [0.01 * k for k in (0, 20, 60, 80, 100)]


def _reference():
    """tests/runlog/foxglove_reference.py: the messages put together entity by entity (the suite
    imports test files by path)."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("foxglove_reference", Path(__file__).parent / "foxglove_reference.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


ref = _reference()
# fleets of ids in no order and of many lengths (a template per length, the groups scattered or
# consecutive), plans of 0 to 3 waypoints, rovers of two sizes or of none known
MIXED_IDS = [7, 123, 4, 99999, 12, 0, 31, 5, 2 ** 40, 8]
FLEETS = {"mixed": MIXED_IDS, "thousand": list(range(1000)), "alternating": [3, 300] * 20 + [-4]}


def fleet_inputs(name):
    ids = np.array(FLEETS[name])
    rng = np.random.default_rng(len(ids))
    wps = [rng.uniform(0, 9, size=(int(n), 2)) for n in rng.integers(0, 4, ids.size)] if name != "thousand" \
        else [rng.uniform(0, 9, size=(2, 2)) for _ in ids]   # every plan of one length: consecutive groups
    radius = None if name == "thousand" else rng.choice([0.1, 0.25], size=ids.size)
    return ids, wps, radius


ROOM = type("Room", (), {"floor": ((0.0, 3.0), (0.0, 2.0)), "transmitters": []})()


@pytest.mark.parametrize("name", FLEETS)
def test_the_header_scene_is_byte_for_byte_the_entity_by_entity_encoders(name):
    from roverbed.runlog import foxglove as fx

    ids, wps, radius = fleet_inputs(name)
    w = Collect()
    fx.FoxgloveRecorder(w, ids).header(ROOM, wps, radius)
    (topic, t, data), = w.msgs
    room = fx._scene(fx._room_entities(ROOM, None))   # (the room's entities as before: decoded above)
    assert (topic, t) == ("/foxglove/scene", 0.0) and data == room + ref.header_rovers(ids, wps, radius)


@pytest.mark.parametrize("t", [0.0, 2.5, 1.7e9 + 0.123456789])
def test_a_plan_update_is_byte_for_byte_the_entity_by_entity_encoders(t):
    from roverbed.runlog.foxglove import FoxgloveRecorder

    w = Collect()
    rec = FoxgloveRecorder(w, [5, 77])
    for n in range(4):
        rec.plan(t, 77, np.arange(2.0 * n).reshape(n, 2) + 0.5)
    assert [d for _, _, d in w.msgs] == [ref.scene([ref.plan_entity(t, 77, np.arange(2.0 * n).reshape(n, 2) + 0.5)])
                                         for n in range(4)]


@pytest.mark.parametrize("name", FLEETS)
def test_the_transforms_and_trails_are_byte_for_byte_the_entity_by_entity_encoders(name):
    """Poses every 1.25 s for 45 s (1000 rovers: 10 s; every one a transform and a trail sample; time stamps of no,
    whole and part seconds), some rovers without a position or a heading in some of them, one
    never seen: every transform batch and every trail (every 5 s, the last 30 positions) as the
    reference encodes them."""
    from roverbed.runlog.foxglove import TRAIL_EVERY_S, TRAIL_POSES, FoxgloveRecorder

    ids = np.array(FLEETS[name])
    rng = np.random.default_rng(2)
    w = Collect()
    rec = FoxgloveRecorder(w, ids)
    samples, want = [], []
    steps = 9 if name == "thousand" else 37   # (the small fleets' trails up to their length)
    for k in range(steps):
        t = 1.25 * k
        x, y, h = rng.normal(size=(3, ids.size)) * 5
        x[rng.random(ids.size) < 0.1] = np.nan
        y[rng.random(ids.size) < 0.1] = np.nan
        h[rng.random(ids.size) < 0.1] = np.nan
        x[ids.size // 2] = np.nan   # never seen
        rec.poses(t, x, y, h)
        samples = (samples + [np.stack([x, y], axis=1)])[-TRAIL_POSES:]
        want.append(("/foxglove/tf", ref.transforms(t, ids, x, y, h)))
        if t and t % TRAIL_EVERY_S == 0:
            want.append(("/foxglove/trails", ref.trails(t, ids, samples)))
    got = [(topic, d) for topic, _, d in w.msgs]
    assert len(samples) == min(steps, TRAIL_POSES) and [g[0] for g in got] == [x[0] for x in want] and got == want
