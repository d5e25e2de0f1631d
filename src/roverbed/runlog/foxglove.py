"""Foxglove-native topics in a run log: the room, the plans and the rovers as Foxglove's 3D panel
draws them, beside the run log's own topics (which stay as they are: the metrics read them).

Topics (schema and message encoding "protobuf": Foxglove's own message definitions, each
channel's schema the ``FileDescriptorSet`` of the ``foxglove-schemas-protobuf`` package's
``.proto`` files, so Foxglove decodes them as it decodes any protobuf topic; frames: ``world`` the
room's, ``rover/<id>`` each rover's, x forward, z up):

``/foxglove/scene``               ``foxglove.SceneUpdate``. At t = 0: the entity ``room`` (the floor's
                                  outline, a 1 m grid), ``transmitters`` (a sphere and a label each),
                                  ``plan/<id>`` per rover (its waypoints as a line and spheres) and
                                  ``rover/<id>`` per rover (a box of its footprint, an arrow ahead and
                                  its id, locked to its frame ``rover/<id>``: the transforms move it);
                                  a plan update replaces that rover's ``plan/<id>``.
``/foxglove/tf``                  ``foxglove.FrameTransforms``: ``world`` → ``rover/<id>`` for every
                                  rover with a pose, all of them in one message, at most
                                  :data:`TF_RATE_HZ` (simulated time) and at most
                                  :data:`TF_PER_S` transforms a second (a fleet of more than 500
                                  rovers less often: 1000 rovers at 5 Hz), the poses as float64.
``/foxglove/trails``              ``foxglove.SceneUpdate``: every rover's trail, its last
                                  :data:`TRAIL_POSES` positions, one a second, as the entity
                                  ``trail/<id>`` (a line strip in ``world``), all rovers in one
                                  message every :data:`TRAIL_EVERY_S` (logs written before held a
                                  ``foxglove.PosesInFrame`` topic ``/foxglove/rover/<id>/trail`` per
                                  rover: a thousand topics for a thousand rovers, each its own
                                  message).

The simulator writes the true poses (its ``/rover/truth``), the base the rovers' own estimates
(``/rover/estimate``). Times are the run's (s since its start) as Foxglove time stamps.

The messages are encoded here, not through the protobuf library's message classes, and not
entity by entity: the rovers whose records have one layout (a transform, a trail of as many
points, a plan of as many waypoints, a rover's entity of one size — with ids of as many digits)
are the rows of one numpy byte array, the bytes they share written once for all of them, the
ids' digits and the values (as float64 fields of a structured view) put into their columns, and
the groups' rows put in the rovers' order into the message (``bench/bench_recording.py``: the
Foxglove view's share of recording's cost). A field written is written whole (a 0.0 too) but for a time stamp's zero
seconds or nanoseconds and a yaw's quaternion's x and y, left out as protobuf leaves a default
(0); fields roverbed has nothing for (an entity's lifetime, its metadata) are not written. Fields
come in number order within a message but in a rover's entity (its frame, id and label after the
parts every rover's shares) and a transform (translation, rotation, the frames' names, then its
time stamp): protobuf fields may come in any order, and none is written twice. The tests decode
every message with the package's own classes, with the schema the log carries and with
foxglove-sdk's, and hold every message byte for byte equal to what a second encoder, entity by
entity and field by field, writes (``tests/runlog/test_foxglove.py``,
``tests/runlog/foxglove_reference.py``).

:func:`read_log` leaves these topics out (they are views of what the other topics hold);
:func:`foxglove_records` reads them raw (the base's segments are merged with them). Logs written
before held the same topics as JSON (schema encoding "jsonschema"); they still read, and a merge
keeps each message with the schema it was written with.
"""

from __future__ import annotations

import functools
import math
import struct
from pathlib import Path

import numpy as np

__all__ = ["FoxgloveRecorder", "FOXGLOVE_PREFIX", "SCENE", "TF", "TRAILS", "SCHEMA_NAMES", "schema_of",
           "schema_data", "foxglove_records", "TF_RATE_HZ", "TF_PER_S", "TRAIL_EVERY_S", "TRAIL_POSES"]

FOXGLOVE_PREFIX = "/foxglove/"
SCENE = "/foxglove/scene"
TF = "/foxglove/tf"
TRAILS = "/foxglove/trails"
TF_RATE_HZ = 10.0
"""The rovers' transforms are written at most this often (simulated time), Hz (Foxglove
interpolates between them)."""
TF_PER_S = 5000.0
"""At most this many rover transforms a second (simulated time): a huge fleet's transforms come less
often than :data:`TF_RATE_HZ` (1000 rovers: 5 Hz; Foxglove interpolates between them), as their
bytes would otherwise be a sixth of a 1000-rover log's."""
TRAIL_EVERY_S = 5.0
"""A rover's trail is written this often, s."""
TRAIL_POSES = 30
"""How many positions a trail holds (one a second: the last 30 s)."""
_Z_M = 0.15  # the rovers' boxes stand this high above the floor, m
_BOX_RADIUS_M = 0.3  # a rover's box when its footprint is not known (drawing only), m
SCHEMA_NAMES = ("foxglove.SceneUpdate", "foxglove.FrameTransforms")
"""The Foxglove messages roverbed writes, by schema name."""


def schema_of(topic: str) -> str:
    """The Foxglove schema name of a Foxglove topic."""
    if topic in (SCENE, TRAILS):
        return "foxglove.SceneUpdate"
    if topic == TF:
        return "foxglove.FrameTransforms"
    raise ValueError(f"topic {topic}: not a Foxglove topic roverbed writes")


@functools.cache
def schema_data(name: str) -> bytes:
    """The MCAP schema of Foxglove message ``name`` (one of :data:`SCHEMA_NAMES`): the serialized
    ``FileDescriptorSet`` of its ``.proto`` file and every file it imports (imports first), from
    the ``foxglove-schemas-protobuf`` package."""
    import importlib

    from google.protobuf import descriptor_pb2

    if name not in SCHEMA_NAMES:
        raise ValueError(f"{name}: not a Foxglove message roverbed writes")
    short = name.split(".", 1)[1]
    desc = getattr(importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2"), short).DESCRIPTOR
    files, seen = [], set()

    def add(fd) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        proto = descriptor_pb2.FileDescriptorProto()
        fd.CopyToProto(proto)
        files.append(proto)

    add(desc.file)
    return descriptor_pb2.FileDescriptorSet(file=files).SerializeToString(deterministic=True)


# --- protobuf wire format: the few pieces roverbed writes ---------------------------------------

def _varint(n: int) -> bytes:
    if n < 0x4000:
        return _SMALL[n]
    out = bytearray()
    while n > 0x7F:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


_SMALL = tuple(bytes([n]) if n < 0x80 else bytes([(n & 0x7F) | 0x80, n >> 7]) for n in range(0x4000))


def _ld(field: int, payload: bytes) -> bytes:
    """A length-delimited field (a message, a string)."""
    return _varint(field << 3 | 2) + _varint(len(payload)) + payload


def _dbl(field: int, v: float) -> bytes:
    return _varint(field << 3 | 1) + struct.pack("<d", v)


def _vint(field: int, n: int) -> bytes:
    """A varint field (an enum, a bool, a non-negative int)."""
    return _varint(field << 3) + _varint(int(n))


def _str(field: int, s: str) -> bytes:
    return _ld(field, s.encode())


_VEC3 = struct.Struct("<BdBdBd")    # foxglove.Vector3 / Point3: x = 1, y = 2, z = 3 (doubles)
_QUAT = struct.Struct("<BdBdBdBd")  # foxglove.Quaternion: x = 1, y = 2, z = 3, w = 4
_COLOR = _QUAT                      # foxglove.Color: r = 1, g = 2, b = 3, a = 4


def _vec3(x: float, y: float, z: float) -> bytes:
    return _VEC3.pack(0x09, x, 0x11, y, 0x19, z)


def _time_ns(t: float) -> int:
    return max(int(round(t * 1e9)), 0)


def _timestamp(t: float) -> bytes:
    """A google.protobuf.Timestamp's body (seconds = 1, nanos = 2; zeros left out) of run time ``t``."""
    sec, nsec = divmod(_time_ns(t), 1_000_000_000)
    return (_vint(1, sec) if sec else b"") + (_vint(2, nsec) if nsec else b"")


def _pose(x=0.0, y=0.0, z=0.0, yaw=0.0) -> bytes:
    """A foxglove.Pose's body: position = 1, orientation = 2."""
    return _ld(1, _vec3(x, y, z)) + _ld(2, _QUAT.pack(0x09, 0.0, 0x11, 0.0, 0x19, math.sin(yaw / 2), 0x21,
                                                      math.cos(yaw / 2)))


def _colour(r, g, b, a=1.0) -> bytes:
    return _COLOR.pack(0x09, r, 0x11, g, 0x19, b, 0x21, a)


# foxglove.SceneEntity's fields
_E_TIMESTAMP, _E_FRAME, _E_ID, _E_LOCKED, _E_ARROWS, _E_CUBES, _E_SPHERES, _E_LINES, _E_TEXTS = 1, 2, 3, 5, 7, 8, 9, \
    11, 13
_SCENE_ENTITIES = 2  # foxglove.SceneUpdate.entities


def _entity(t: float, eid: str, frame: str = "world", *, frame_locked: bool = False, **prims) -> bytes:
    """A SceneEntity's body; ``prims`` lists of primitives' bodies by the entity's field name."""
    out = [_ld(_E_TIMESTAMP, _timestamp(t)), _str(_E_FRAME, frame), _str(_E_ID, eid)]
    if frame_locked:
        out.append(_vint(_E_LOCKED, 1))
    for name, number in (("arrows", _E_ARROWS), ("cubes", _E_CUBES), ("spheres", _E_SPHERES), ("lines", _E_LINES),
                         ("texts", _E_TEXTS)):
        out += [_ld(number, p) for p in prims.get(name, ())]
    return b"".join(out)


def _line(points, colour: bytes, *, kind: int = 0, thickness: float = 0.02) -> bytes:
    """A LinePrimitive's body (type = 1, pose = 2, thickness = 3, points = 5, color = 6): ``kind``
    0 a strip, 1 a loop, 2 a list of segments."""
    return b"".join([_vint(1, kind), _ld(2, _pose()), _dbl(3, thickness),
                     *(_ld(5, _vec3(float(x), float(y), float(z))) for x, y, z in points), _ld(6, colour)])


def _shape(pose: bytes, size: float | tuple, colour: bytes) -> bytes:
    """A SpherePrimitive's or CubePrimitive's body (pose = 1, size = 2, color = 3)."""
    sx, sy, sz = size if isinstance(size, tuple) else (size, size, size)
    return _ld(1, pose) + _ld(2, _vec3(sx, sy, sz)) + _ld(3, colour)


def _text_common(x, y, z, colour: bytes, size: float) -> bytes:
    """A TextPrimitive's body but its text (pose = 1, billboard = 2, font_size = 3, color = 5)."""
    return _ld(1, _pose(x, y, z)) + _vint(2, 1) + _dbl(3, size) + _ld(5, colour)


def _text(x, y, z, text: str, colour: bytes, size=0.3) -> bytes:
    return _text_common(x, y, z, colour, size) + _str(6, text)


_GREY, _AMBER, _BLUE, _WHITE = _colour(0.6, 0.6, 0.6), _colour(0.95, 0.7, 0.35), _colour(0.35, 0.65, 1.0), \
    _colour(1.0, 1.0, 1.0)
_PLAN = _colour(0.8, 0.8, 0.8, 0.6)
_PLAN_SPHERE_REST = _ld(2, _vec3(0.12, 0.12, 0.12)) + _ld(3, _PLAN)  # a waypoint's sphere but its pose


def _room_entities(room, extent) -> list[bytes]:
    (x0, x1), (y0, y1) = room.floor if room.floor is not None else extent
    outline = _line([(x0, y0, 0), (x1, y0, 0), (x1, y1, 0), (x0, y1, 0)], _GREY, kind=1, thickness=0.04)
    grid = []
    for x in range(math.ceil(x0), math.floor(x1) + 1):
        grid += [(x, y0, 0), (x, y1, 0)]
    for y in range(math.ceil(y0), math.floor(y1) + 1):
        grid += [(x0, y, 0), (x1, y, 0)]
    lines = [outline] + ([_line(grid, _colour(0.5, 0.5, 0.5, 0.25), kind=2, thickness=0.01)] if grid else [])
    tx = [_shape(_pose(*map(float, t.position)), 0.25, _AMBER) for t in room.transmitters]
    labels = [_text(float(t.position[0]), float(t.position[1]), float(t.position[2]) + 0.35, f"T{t.id}", _AMBER)
              for t in room.transmitters]
    return [_entity(0.0, "room", lines=lines), _entity(0.0, "transmitters", spheres=tx, texts=labels)]


_PLAN_LINE_HEAD = _vint(1, 0) + _ld(2, _pose()) + _dbl(3, 0.02)  # a strip, at the origin, 2 cm thick
_PLAN_LINE_TAIL = _ld(6, _PLAN)
_IDENTITY = _ld(2, _QUAT.pack(0x09, 0.0, 0x11, 0.0, 0x19, 0.0, 0x21, 1.0))  # a Pose's orientation
_SPHERE_BODY_HEAD = b"\x0a" + _varint(29 + len(_IDENTITY)) + b"\x0a\x1b"  # a waypoint's sphere up to its x
_SCENE_KEY, _FRAME_KEY, _ID_KEY = (_varint(f << 3 | 2) for f in (_SCENE_ENTITIES, _E_FRAME, _E_ID))


# --- many entities at once: records of one layout as the rows of a byte array -------------------

def _strings(strs) -> np.ndarray:
    """(g, n) bytes: g byte strings of one length n, a row each."""
    return np.frombuffer(b"".join(strs), dtype=np.uint8).reshape(len(strs), len(strs[0]))


def _groups(*keys) -> list:
    """The indices (ascending, int64) of the entities of each distinct combination of ``keys``
    (numbers, (n,) each)."""
    inv = np.zeros(len(keys[0]), dtype=np.int64)
    if not inv.size:
        return []
    for a in keys:   # each combination a number
        u, i = np.unique(np.asarray(a), return_inverse=True)
        inv = inv * u.size + i.reshape(-1)
    if (inv == inv[0]).all():
        return [np.arange(inv.size)]
    order = np.argsort(inv, kind="stable")
    return np.split(order, np.flatnonzero(np.diff(inv[order])) + 1)


def _in_order(n: int, groups) -> bytes:
    """The records of ``n`` entities in index order: each group's ``(idx, parts)`` its entities'
    indices (ascending; every entity in one group) and their records' parts side by side, each
    bytes (the same in every record) or a (G, w) uint8 array (a row each); a group of consecutive
    entities filled in place."""
    groups = [(idx, [np.frombuffer(p, dtype=np.uint8) if isinstance(p, bytes) else p for p in parts])
              for idx, parts in groups]
    length = np.zeros(n, dtype=np.int64)
    for idx, parts in groups:
        length[idx] = sum(p.shape[-1] for p in parts)
    start = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(length, out=start[1:])
    out = np.empty(int(start[-1]), dtype=np.uint8)
    for idx, parts in groups:
        a, b, g, w = int(idx[0]), int(idx[-1]), idx.size, int(length[idx[0]])
        together = b - a + 1 == g
        rows = out[start[a]:start[b + 1]].reshape(g, w) if together else np.empty((g, w), dtype=np.uint8)
        at = 0
        for p in parts:
            rows[:, at:at + p.shape[-1]] = p
            at += p.shape[-1]
        if not together:   # scattered: each byte put in place
            out[(start[idx][:, None] + np.arange(w)).reshape(-1)] = rows.reshape(-1)
    return out.tobytes()


@functools.cache
def _plan_template(n: int) -> tuple[bytes, tuple]:
    """A plan of ``n`` waypoints but its time stamp, frame and id: a sphere on each waypoint and
    (two or more) a line through them (the bytes :func:`_shape` and :func:`_line` write), the
    waypoints' x and y 0; and where each of the spheres' and then the line's points' x's 8 bytes
    start in it (y's 9 bytes after)."""
    zero = _VEC3.pack(0x09, 0.0, 0x11, 0.0, 0x19, 0.01)
    sphere = _ld(_E_SPHERES, _SPHERE_BODY_HEAD + zero + _IDENTITY + _PLAN_SPHERE_REST)
    x_at = [k * len(sphere) + len(sphere) - len(_SPHERE_BODY_HEAD + zero + _IDENTITY + _PLAN_SPHERE_REST)
            + len(_SPHERE_BODY_HEAD) + 1 for k in range(n)]
    tmpl = sphere * n
    if n > 1:
        body = _PLAN_LINE_HEAD + (b"\x2a\x1b" + zero) * n + _PLAN_LINE_TAIL
        line = _ld(_E_LINES, body)
        start = len(tmpl) + len(line) - len(body) + len(_PLAN_LINE_HEAD)
        x_at += [start + 29 * k + 3 for k in range(n)]
        tmpl += line
    return tmpl, tuple(x_at)


def _plan_records(t: float, rovers, waypoints) -> bytes:
    """The SceneUpdate records (``entities`` = 2) of the entities ``plan/<rover>`` of ``rovers``
    (each its ``waypoints`` (N, 2)): a sphere on each waypoint and a line through them (two or
    more); the plans of one length N and ids of one length a template each, filled for all of
    them at once."""
    head = _ld(_E_TIMESTAMP, _timestamp(t)) + _str(_E_FRAME, "world")
    wps = [np.asarray(w, dtype=_F8).reshape(-1, 2) for w in waypoints]
    eids = [f"plan/{int(r)}".encode() for r in rovers]
    groups = []
    for idx in _groups([w.shape[0] for w in wps], [len(e) for e in eids]):
        k0 = int(idx[0])
        n, n_id = wps[k0].shape[0], len(eids[k0])
        tmpl, x_at = _plan_template(n)
        entity = len(head) + len(_ID_KEY) + len(_varint(n_id)) + n_id + len(tmpl)
        pre = _SCENE_KEY + _varint(entity) + head + _ID_KEY + _varint(n_id)
        parts = [pre, _strings([eids[k] for k in idx])]
        if n:
            v = np.stack([wps[k] for k in idx]).view(np.uint8)           # (G, n, 16): x, y of each waypoint
            end = 0
            for c, at in enumerate(x_at):   # the template between the values, the values' bytes
                parts += [tmpl[end:at], v[:, c % n, 0:8], tmpl[at + 8:at + 9], v[:, c % n, 8:16]]
                end = at + 17
            parts.append(tmpl[end:])
        groups.append((idx, parts))
    return _in_order(len(wps), groups)


_ROVER_TEXT = _text_common(0.0, 0.0, 0.45, _WHITE, 0.25)  # a rover's label but its text


def _rover_common(radius: float) -> bytes:
    """A rover's entity but its frame, id and label (a field of each appears only in the rest, so
    the two parts are one message when joined)."""
    side = 2 * radius / math.sqrt(2)  # the box inside the footprint's circle
    arrow = b"".join([_ld(1, _pose(0.0, 0.0, 0.12)), _dbl(2, radius), _dbl(3, 0.04), _dbl(4, 0.12), _dbl(5, 0.1),
                      _ld(6, _WHITE)])
    return (_ld(_E_TIMESTAMP, _timestamp(0.0)) + _vint(_E_LOCKED, 1) + _ld(_E_ARROWS, arrow)
            + _ld(_E_CUBES, _shape(_pose(), (side, side, 0.2), _BLUE)))


def _rover_records(rovers, radius) -> bytes:
    """The SceneUpdate records of the entities ``rover/<rover>`` of ``rovers`` (footprint radii
    ``radius``, m): the parts every rover of a radius shares (:func:`_rover_common`), then its
    frame ``rover/<id>``, its id (the same) and its label (the id's digits); the rovers of one
    radius and ids of one length a template each."""
    frames = [f"rover/{int(r)}".encode() for r in rovers]
    groups = []
    for idx in _groups(radius, [len(f) for f in frames]):
        k0 = int(idx[0])
        common, n_f = _rover_common(radius[k0]), len(frames[k0])
        text = _ROVER_TEXT + b"\x32" + _varint(n_f - 6)                 # the label's key and length, then its digits
        text_head = _varint(_E_TEXTS << 3 | 2) + _varint(len(text) + n_f - 6) + text
        entity = len(common) + 2 * (len(_FRAME_KEY) + len(_varint(n_f)) + n_f) + len(text_head) + n_f - 6
        f = _strings([frames[k] for k in idx])
        groups.append((idx, [_SCENE_KEY + _varint(entity) + common + _FRAME_KEY + _varint(n_f), f,
                             _ID_KEY + _varint(n_f), f, text_head, f[:, 6:]]))
    return _in_order(len(frames), groups)


def _scene(entities) -> bytes:
    return b"".join(_ld(_SCENE_ENTITIES, e) for e in entities)


# --- the per-rover records, as numpy bytes -------------------------------------------------------

_F8 = np.dtype("<f8")
_YAW = struct.Struct("<BdBd")   # a Quaternion of a turn about z: its z = 3 and w = 4 (x and y 0, left out)
_TRANSLATION_ROTATION = np.frombuffer(  # a FrameTransform's translation = 4 and rotation = 5, x y qz qw zero
    _ld(4, _vec3(0.0, 0.0, _Z_M)) + _ld(5, _YAW.pack(0x19, 0.0, 0x21, 0.0)), dtype=np.uint8)
_TR_OFFSETS = (3, 12, 32, 41)   # where x, y, qz, qw's 8 bytes start in it
_POINT_RECORD = np.frombuffer(  # LinePrimitive.points = 5: one Point3, x y zero
    _ld(5, _vec3(0.0, 0.0, _Z_M)), dtype=np.uint8)
_POINT_OFFSETS = (3, 12)        # where x, y's 8 bytes start in it
_TRAIL_LINE_HEAD = _vint(1, 0) + _ld(2, _pose()) + _dbl(3, 0.03)  # a strip, at the origin, 3 cm thick
_TRAIL_LINE_TAIL = _ld(6, _colour(0.35, 0.65, 1.0, 0.7))


def _values(x, y, heading) -> np.ndarray:
    """(…, 4) float64 x, y, qz, qw of poses (a NaN heading: the identity's rotation)."""
    h = np.multiply(heading, 0.5, dtype=_F8)
    h[~np.isfinite(h)] = 0.0
    out = np.empty(h.shape + (4,), dtype=_F8)
    out[..., 0], out[..., 1] = x, y
    np.sin(h, out=out[..., 2])
    np.cos(h, out=out[..., 3])
    return out


def _fields(offsets, itemsize: int) -> np.dtype:
    """A record of ``itemsize`` bytes seen as its float64s at byte ``offsets`` (fields f0, f1, …)."""
    return np.dtype({"names": [f"f{k}" for k in range(len(offsets))], "formats": [_F8] * len(offsets),
                     "offsets": list(offsets), "itemsize": itemsize})


_POINT_FIELDS = _fields(_POINT_OFFSETS, _POINT_RECORD.size)   # a trail point's x and y


class _Transforms:
    """The body of a FrameTransforms message of the rovers ``ids``: a transform each
    (``transforms`` = 1), its fields translation, rotation, timestamp, parent ``world``, child
    ``rover/<id>``: a template per length of the time stamp (a run meets several: 0 s, 0.2 s,
    1 s, 1.2 s … are time stamps of four lengths), the values put into it."""

    def __init__(self, ids):
        child = [_str(3, f"rover/{i}") for i in np.asarray(ids, dtype=np.int64).tolist()]
        fixed = _TRANSLATION_ROTATION.tobytes() + _str(2, "world")
        self._static = np.frombuffer(b"".join([fixed + c for c in child]), dtype=np.uint8)
        self._static_len = np.array([_TRANSLATION_ROTATION.size + 7 + len(c) for c in child], dtype=np.int64)
        self._templates: dict[int, tuple] = {}
        # runs of consecutive rovers whose static parts are as long (ids of as many digits): each
        # run's static parts a (rovers, length) block, a template's rows filled block by block
        cut = np.flatnonzero(np.diff(self._static_len)) + 1
        bounds = np.concatenate([[0], cut, [self._static_len.size]]).astype(np.int64).tolist()
        at = np.concatenate([[0], np.cumsum(self._static_len)]).astype(np.int64)
        self._static_runs = [(a, b, self._static[at[a]:at[b]].reshape(b - a, int(self._static_len[a])))
                             for a, b in zip(bounds[:-1], bounds[1:]) if b > a]

    def _template(self, n_ts: int) -> tuple:
        body = self._static_len + 2 + n_ts  # the static part, then the time stamp (key, length, body)
        if body.size and body.max() > 0x7F:
            raise ValueError("a transform longer than 127 bytes (a rover id of more than 14 digits)")
        rec = body + 2                       # key 0x0a and the one-byte length before it
        if len(self._static_runs) <= 16:     # each run's records a (rovers, length) view, filled column-wise
            buf = np.empty(int(rec.sum()), dtype=np.uint8)
            runs, s0 = [], 0
            for a, b, static in self._static_runs:
                n_static = static.shape[1]
                n = n_static + 4 + n_ts
                rows = buf[s0:s0 + (b - a) * n].reshape(b - a, n)
                rows[:, 0], rows[:, 1] = 0x0A, n_static + 2 + n_ts
                rows[:, 2:2 + n_static] = static
                rows[:, 2 + n_static], rows[:, 3 + n_static] = 0x0A, n_ts   # the time stamp's key, length
                values = buf[s0:s0 + (b - a) * n].view(_fields([2 + at for at in _TR_OFFSETS], n))
                runs.append((a, b, rows[:, 4 + n_static:4 + n_static + n_ts],   # (filled by encode)
                             [values[f"f{k}"] for k in range(4)]))
                s0 += (b - a) * n
            return buf, runs, rec
        start = np.concatenate([[0], np.cumsum(rec)[:-1]]).astype(np.int64)
        buf = np.zeros(int(rec.sum()), dtype=np.uint8)
        buf[start] = 0x0A
        buf[start + 1] = body
        owner = np.repeat(np.arange(rec.size), self._static_len)
        within = np.arange(self._static.size) - np.repeat(np.cumsum(self._static_len) - self._static_len,
                                                          self._static_len)
        buf[start[owner] + 2 + within] = self._static
        ts_at = start + 2 + self._static_len
        buf[ts_at] = 0x0A
        buf[ts_at + 1] = n_ts
        # ids of many lengths in no order: every byte put in place by index
        ts_idx = (ts_at + 2)[:, None] + np.arange(n_ts)
        val_idx = ((start + 2)[:, None] + np.array(_TR_OFFSETS))[:, :, None] + np.arange(8)
        return buf, (ts_idx, val_idx.reshape(rec.size, 32)), rec

    def encode(self, t: float, ok: np.ndarray, values: np.ndarray) -> bytes:
        ts = np.frombuffer(_timestamp(t), dtype=np.uint8)
        tpl = self._templates.get(ts.size)
        if tpl is None:
            tpl = self._templates[ts.size] = self._template(ts.size)
        buf, runs, lengths = tpl   # each rover record's length
        if isinstance(runs, tuple):
            v = values.view(np.uint8).reshape(-1, 32)
            buf[runs[0]] = ts
            buf[runs[1]] = v
        else:   # the template's buffer filled in place (all but the time stamp and the values fixed)
            for a, b, stamp, fields in runs:
                stamp[:] = ts
                for k, f in enumerate(fields):
                    f[:] = values[a:b, k]
        if not ok.all():   # the records of the rovers with a pose only
            buf = buf[np.repeat(ok, lengths)]
        return buf.tobytes()


class FoxgloveRecorder:
    """Writes the Foxglove topics of a run of the rovers ``ids`` into ``writer`` (a
    :class:`~roverbed.runlog.RunLogWriter`, or anything with its ``write_foxglove_raw``):
    :meth:`header` once (the room, the plans, the rovers), :meth:`poses` with every pose batch
    (decimated here), :meth:`plan` for a plan update."""

    def __init__(self, writer, ids, *, tf_rate_hz: float = TF_RATE_HZ):
        self.w = writer
        self.ids = np.asarray(ids, dtype=np.int64)
        self._tf_period = 1.0 / min(tf_rate_hz, TF_PER_S / max(self.ids.size, 1))
        self._next_tf = -math.inf
        self._next_sample = -math.inf
        self._next_trail = TRAIL_EVERY_S
        self._trail: list[np.ndarray] = []  # (R, 2) positions sampled once a second, the last TRAIL_POSES
        self._trail_ids: list[bytes] | None = None  # each trail entity's id
        self._tf = _Transforms(self.ids)

    def header(self, room, waypoints, footprint_radius_m, *, extent=None) -> None:
        """The scene at t = 0: the room (its floor, or ``extent`` [[x0, x1], [y0, y1]] when it
        declares none), its transmitters, every rover's plan (``waypoints``, one (N, 2) per rover)
        and the rovers themselves (footprint radii ``footprint_radius_m`` (R,), m; None: not known)."""
        radius = np.broadcast_to(np.asarray(_BOX_RADIUS_M if footprint_radius_m is None else footprint_radius_m,
                                            dtype=float), self.ids.shape)
        self.w.write_foxglove_raw(SCENE, 0.0, _scene(_room_entities(room, extent))
                                  + _plan_records(0.0, self.ids.tolist(), waypoints)
                                  + _rover_records(self.ids.tolist(), radius.tolist()))

    def plan(self, t: float, rover: int, waypoints) -> None:
        """Rover ``rover``'s new plan from ``t``."""
        self.w.write_foxglove_raw(SCENE, t, _plan_records(t, [rover], [waypoints]))

    def poses(self, t: float, x, y, heading) -> None:
        """The rovers' poses at ``t`` (R,) each (NaN: a rover without one): written as transforms at
        most every 1/``tf_rate_hz`` s (and at most :data:`TF_PER_S` transforms a second), sampled
        into the trails once a second."""
        if t >= self._next_tf - 1e-9:
            self._next_tf = t + self._tf_period
            x, y, h = (np.asarray(a, dtype=float) for a in (x, y, heading))
            ok = np.isfinite(x) & np.isfinite(y)
            self.w.write_foxglove_raw(TF, t, self._tf.encode(t, ok, _values(x, y, h)))
            if t >= self._next_sample - 1e-9:
                self._next_sample = t + 1.0
                self._trail.append(np.stack([x, y], axis=1))
                del self._trail[:-TRAIL_POSES]
            if t >= self._next_trail - 1e-9:
                self._next_trail = t + TRAIL_EVERY_S
                self.trails(t)

    def trails(self, t: float) -> None:
        """Every rover's trail (:data:`TRAIL_POSES` positions, one a second; a position without x or
        y left out) at ``t``: one SceneUpdate, an entity ``trail/<id>`` per rover holding a line
        strip, its points records of one layout filled for all rovers at once."""
        if not self._trail:
            return
        p = np.stack(self._trail, axis=1)  # (R, K, 2)
        ok = np.isfinite(p[:, :, 0]) & np.isfinite(p[:, :, 1])
        rec = np.empty(p.shape[:2] + (_POINT_RECORD.size,), dtype=np.uint8)
        rec[:] = _POINT_RECORD
        xy = rec.view(_POINT_FIELDS)[..., 0]   # (R, K) records: their x and y
        xy["f0"], xy["f1"] = p[:, :, 0], p[:, :, 1]
        head = _ld(_E_TIMESTAMP, _timestamp(t)) + _str(_E_FRAME, "world")
        if self._trail_ids is None:
            self._trail_ids = [f"trail/{rid}".encode() for rid in self.ids.tolist()]
            self._trail_id_len = np.array([len(e) for e in self._trail_ids])
        count = ok.sum(axis=1)
        groups = []   # the rovers of as many points and ids as long: a template each
        for idx in _groups(count, self._trail_id_len):
            k0 = int(idx[0])
            m, n_id = int(count[k0]), len(self._trail_ids[k0])
            eid = _ID_KEY + _varint(n_id)
            if m:
                a, b = int(idx[0]), int(idx[-1]) + 1
                mine = rec[a:b] if b - a == idx.size else rec[idx]
                points = (mine if m == p.shape[1] else mine[ok[idx]]).reshape(idx.size, -1)
                line = len(_TRAIL_LINE_HEAD) + points.shape[1] + len(_TRAIL_LINE_TAIL)
                pre = _varint(_E_LINES << 3 | 2) + _varint(line) + _TRAIL_LINE_HEAD
                body = len(head) + len(eid) + n_id + len(pre) + points.shape[1] + len(_TRAIL_LINE_TAIL)
                parts = [_SCENE_KEY + _varint(body) + head + eid, None, pre, points, _TRAIL_LINE_TAIL]
            else:   # no position: an entity without a line
                parts = [_SCENE_KEY + _varint(len(head) + len(eid) + n_id) + head + eid, None]
            parts[1] = _strings([self._trail_ids[k] for k in idx])
            groups.append((idx, parts))
        self.w.write_foxglove_raw(TRAILS, t, _in_order(len(count), groups))

    def close(self, t: float) -> None:
        """The last trails, at the run's end ``t``."""
        self.trails(t)


def foxglove_records(path: str | Path) -> list[tuple[str, int, bytes, tuple[str, str, bytes, str]]]:
    """The Foxglove messages of the run log ``path``, raw: (topic, log time ns, data, schema) in
    file order, ``schema`` (name, schema encoding, schema data, message encoding) as the log holds
    it (a log written before: JSON); a log cut short: up to its last complete record."""
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, Schema] = {}
    channels: dict[int, tuple[str, tuple]] = {}
    out = []
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, validate_crcs=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel) and rec.topic.startswith(FOXGLOVE_PREFIX):
                    s = schemas.get(rec.schema_id)
                    channels[rec.id] = (rec.topic, (s.name, s.encoding, bytes(s.data), rec.message_encoding)
                                        if s is not None else ("", "", b"", rec.message_encoding))
                elif isinstance(rec, Message) and rec.channel_id in channels:
                    topic, schema = channels[rec.channel_id]
                    out.append((topic, rec.log_time, rec.data, schema))
        except Exception:  # noqa: BLE001 — a file cut short may end inside any record, with any error
            pass
    return out
