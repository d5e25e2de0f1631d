"""Foxglove-native topics in a run log: the room, the plans and the rovers as Foxglove's 3D panel
draws them, beside the run log's own topics (which stay as they are: the metrics read them).

Topics (schema encoding "jsonschema", message encoding "json"; frames: ``world`` the room's,
``rover/<id>`` each rover's, x forward, z up):

``/foxglove/scene``               ``foxglove.SceneUpdate``. At t = 0: the entity ``room`` (the floor's
                                  outline, a 1 m grid), ``transmitters`` (a sphere and a label each),
                                  ``plan/<id>`` per rover (its waypoints as a line and spheres) and
                                  ``rover/<id>`` per rover (a box of its footprint, an arrow ahead and
                                  its id, locked to its frame ``rover/<id>``: the transforms move it);
                                  a plan update replaces that rover's ``plan/<id>``.
``/foxglove/tf``                  ``foxglove.FrameTransforms``: ``world`` → ``rover/<id>`` for every
                                  rover with a pose, at most :data:`TF_RATE_HZ` (simulated time), to
                                  1 mm and 1e-5 of the quaternion (a drawing's precision: the log's
                                  own topics keep the µm).
``/foxglove/rover/<id>/trail``    ``foxglove.PosesInFrame``: the rover's last :data:`TRAIL_POSES`
                                  poses, one a second, written every :data:`TRAIL_EVERY_S`.

The simulator writes the true poses (its ``/rover/truth``), the base the rovers' own estimates
(``/rover/estimate``). Times are the run's (s since its start) as Foxglove time stamps.
:func:`read_log` leaves these topics out (they are views of what the other topics hold);
:func:`foxglove_records` reads them raw (the base's segments are merged with them).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

__all__ = ["FoxgloveRecorder", "FOXGLOVE_PREFIX", "SCENE", "TF", "trail_topic", "SCHEMAS", "schema_of",
           "foxglove_records", "TF_RATE_HZ", "TRAIL_EVERY_S", "TRAIL_POSES"]

FOXGLOVE_PREFIX = "/foxglove/"
SCENE = "/foxglove/scene"
TF = "/foxglove/tf"
TF_RATE_HZ = 10.0
"""The rovers' transforms are written at most this often (simulated time), Hz (Foxglove
interpolates between them)."""
TRAIL_EVERY_S = 5.0
"""A rover's trail is written this often, s."""
TRAIL_POSES = 30
"""How many poses a trail holds (one a second: the last 30 s)."""
_Z_M = 0.15  # the rovers' boxes stand this high above the floor, m
_BOX_RADIUS_M = 0.3  # a rover's box when its footprint is not known (drawing only), m
_ID = 987654321987  # a rover id no mission has (MAX_ID is 1e6), filled in with each rover's


def trail_topic(rover: int) -> str:
    return f"/foxglove/rover/{int(rover)}/trail"


# --- JSON schemas (the fields roverbed writes; Foxglove's JSON conventions: a time is {sec, nsec}) ---

def _obj(**props) -> dict:
    return {"type": "object", "properties": props, "required": list(props)}


def _arr(items: dict) -> dict:
    return {"type": "array", "items": items}


_NUM, _STR, _BOOL, _INT = {"type": "number"}, {"type": "string"}, {"type": "boolean"}, {"type": "integer"}
_TIME = _obj(sec=_INT, nsec=_INT)
_VEC3 = _obj(x=_NUM, y=_NUM, z=_NUM)
_QUAT = _obj(x=_NUM, y=_NUM, z=_NUM, w=_NUM)
_POSE = _obj(position=_VEC3, orientation=_QUAT)
_COLOR = _obj(r=_NUM, g=_NUM, b=_NUM, a=_NUM)
_ENTITY = _obj(
    timestamp=_TIME, frame_id=_STR, id=_STR, lifetime=_TIME, frame_locked=_BOOL,
    metadata=_arr(_obj(key=_STR, value=_STR)),
    arrows=_arr(_obj(pose=_POSE, shaft_length=_NUM, shaft_diameter=_NUM, head_length=_NUM, head_diameter=_NUM,
                     color=_COLOR)),
    cubes=_arr(_obj(pose=_POSE, size=_VEC3, color=_COLOR)),
    spheres=_arr(_obj(pose=_POSE, size=_VEC3, color=_COLOR)),
    cylinders=_arr(_obj(pose=_POSE, size=_VEC3, bottom_scale=_NUM, top_scale=_NUM, color=_COLOR)),
    lines=_arr(_obj(type=_INT, pose=_POSE, thickness=_NUM, scale_invariant=_BOOL, points=_arr(_VEC3),
                    color=_COLOR, colors=_arr(_COLOR), indices=_arr(_INT))),
    triangles=_arr(_obj(pose=_POSE, points=_arr(_VEC3), color=_COLOR, colors=_arr(_COLOR), indices=_arr(_INT))),
    texts=_arr(_obj(pose=_POSE, billboard=_BOOL, font_size=_NUM, scale_invariant=_BOOL, color=_COLOR, text=_STR)),
    models=_arr(_obj(pose=_POSE, scale=_VEC3, color=_COLOR, override_color=_BOOL, url=_STR, media_type=_STR,
                     data=_STR)))
SCHEMAS = {
    "foxglove.SceneUpdate": _obj(deletions=_arr(_obj(timestamp=_TIME, type=_INT, id=_STR)), entities=_arr(_ENTITY)),
    "foxglove.FrameTransforms": _obj(transforms=_arr(_obj(timestamp=_TIME, parent_frame_id=_STR, child_frame_id=_STR,
                                                           translation=_VEC3, rotation=_QUAT))),
    "foxglove.PosesInFrame": _obj(timestamp=_TIME, frame_id=_STR, poses=_arr(_POSE)),
}
"""The JSON schema of each Foxglove message roverbed writes, by schema name."""


def schema_of(topic: str) -> str:
    """The Foxglove schema name of a Foxglove topic."""
    if topic == SCENE:
        return "foxglove.SceneUpdate"
    if topic == TF:
        return "foxglove.FrameTransforms"
    if topic.startswith("/foxglove/rover/") and topic.endswith("/trail"):
        return "foxglove.PosesInFrame"
    raise ValueError(f"topic {topic}: not a Foxglove topic roverbed writes")


# --- messages ---------------------------------------------------------------------------------

def _time(t: float) -> dict:
    ns = max(int(round(t * 1e9)), 0)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _pose(x=0.0, y=0.0, z=0.0, yaw=0.0) -> dict:
    return {"position": {"x": x, "y": y, "z": z},
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}}


def _colour(r, g, b, a=1.0) -> dict:
    return {"r": r, "g": g, "b": b, "a": a}


def _entity(t: float, eid: str, frame: str = "world", *, frame_locked: bool = False, **prims) -> dict:
    e = {"timestamp": _time(t), "frame_id": frame, "id": eid, "lifetime": {"sec": 0, "nsec": 0},
         "frame_locked": frame_locked, "metadata": []}
    for k in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        e[k] = prims.get(k, [])
    return e


def _line(points, colour, *, kind: int = 0, thickness: float = 0.02) -> dict:
    """A LinePrimitive: ``kind`` 0 a strip, 1 a loop, 2 a list of segments."""
    return {"type": kind, "pose": _pose(), "thickness": thickness, "scale_invariant": False,
            "points": [{"x": float(x), "y": float(y), "z": float(z)} for x, y, z in points], "color": colour,
            "colors": [], "indices": []}


def _text(x, y, z, text, colour, size=0.3) -> dict:
    return {"pose": _pose(x, y, z), "billboard": True, "font_size": size, "scale_invariant": False, "color": colour,
            "text": text}


_GREY, _AMBER, _BLUE, _WHITE = _colour(0.6, 0.6, 0.6), _colour(0.95, 0.7, 0.35), _colour(0.35, 0.65, 1.0), \
    _colour(1.0, 1.0, 1.0)
_PLAN = _colour(0.8, 0.8, 0.8, 0.6)


def _room_entities(room, extent) -> list[dict]:
    (x0, x1), (y0, y1) = room.floor if room.floor is not None else extent
    outline = _line([(x0, y0, 0), (x1, y0, 0), (x1, y1, 0), (x0, y1, 0)], _GREY, kind=1, thickness=0.04)
    grid = []
    for x in range(math.ceil(x0), math.floor(x1) + 1):
        grid += [(x, y0, 0), (x, y1, 0)]
    for y in range(math.ceil(y0), math.floor(y1) + 1):
        grid += [(x0, y, 0), (x1, y, 0)]
    lines = [outline] + ([_line(grid, _colour(0.5, 0.5, 0.5, 0.25), kind=2, thickness=0.01)] if grid else [])
    tx = [{"pose": _pose(*t.position), "size": {"x": 0.25, "y": 0.25, "z": 0.25}, "color": _AMBER}
          for t in room.transmitters]
    labels = [_text(t.position[0], t.position[1], t.position[2] + 0.35, f"T{t.id}", _AMBER) for t in room.transmitters]
    return [_entity(0.0, "room", lines=lines), _entity(0.0, "transmitters", spheres=tx, texts=labels)]


def _plan_entity(t: float, rover: int, waypoints) -> dict:
    wp = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    pts = [(x, y, 0.01) for x, y in wp]
    return _entity(t, f"plan/{int(rover)}", lines=[_line(pts, _PLAN)] if len(pts) > 1 else [],
                   spheres=[{"pose": _pose(x, y, 0.01), "size": {"x": 0.12, "y": 0.12, "z": 0.12}, "color": _PLAN}
                            for x, y, _ in pts])


def _rover_entity(rover: int, radius: float) -> dict:
    side = 2 * radius / math.sqrt(2)  # the box inside the footprint's circle
    return _entity(0.0, f"rover/{int(rover)}", f"rover/{int(rover)}", frame_locked=True,
                   cubes=[{"pose": _pose(), "size": {"x": side, "y": side, "z": 0.2}, "color": _BLUE}],
                   arrows=[{"pose": _pose(0.0, 0.0, 0.12), "shaft_length": radius, "shaft_diameter": 0.04,
                            "head_length": 0.12, "head_diameter": 0.1, "color": _WHITE}],
                   texts=[_text(0.0, 0.0, 0.45, str(int(rover)), _WHITE, 0.25)])


_TF_HEAD = '{"timestamp":{"sec":%d,"nsec":%d},"parent_frame_id":"world","child_frame_id":"rover/'


def _fixed(a, digits: int) -> list:
    """``a`` in units of 10^-digits, as ints (NaN: 0): written ``<int>e-<digits>`` (a JSON number),
    the cheapest way to print 1000 poses several times a simulated second."""
    a = np.asarray(a, dtype=float)
    return np.rint(np.where(np.isfinite(a), a, 0.0) * 10.0 ** digits).astype(np.int64).tolist()


class FoxgloveRecorder:
    """Writes the Foxglove topics of a run of the rovers ``ids`` into ``writer`` (a
    :class:`~roverbed.runlog.RunLogWriter`): :meth:`header` once (the room, the plans, the rovers),
    :meth:`poses` with every pose batch (decimated here), :meth:`plan` for a plan update."""

    def __init__(self, writer, ids, *, tf_rate_hz: float = TF_RATE_HZ):
        self.w = writer
        self.ids = np.asarray(ids, dtype=np.int64)
        self._tf_period = 1.0 / tf_rate_hz
        self._next_tf = -math.inf
        self._next_sample = -math.inf
        self._next_trail = TRAIL_EVERY_S
        self._trail: list[np.ndarray] = []  # (R, 3) poses sampled once a second, the last TRAIL_POSES

    def header(self, room, waypoints, footprint_radius_m, *, extent=None) -> None:
        """The scene at t = 0: the room (its floor, or ``extent`` [[x0, x1], [y0, y1]] when it
        declares none), its transmitters, every rover's plan (``waypoints``, one (N, 2) per rover)
        and the rovers themselves (footprint radii ``footprint_radius_m`` (R,), m; None: not known)."""
        radius = np.broadcast_to(np.asarray(_BOX_RADIUS_M if footprint_radius_m is None else footprint_radius_m,
                                            dtype=float), self.ids.shape)
        parts = [_encode(e).decode() for e in _room_entities(room, extent)]
        parts += [_encode(_plan_entity(0.0, rid, wp)).decode() for rid, wp in zip(self.ids, waypoints)]
        shapes: dict[float, str] = {}  # a rover's entity, its id left to fill in (the same for every rover
        for rid, r in zip(self.ids.tolist(), radius.tolist()):  # of a size: 1000 rovers, one encoding)
            if r not in shapes:
                shapes[r] = _encode(_rover_entity(_ID, r)).decode()
            parts.append(shapes[r].replace(f'"rover/{_ID}"', f'"rover/{rid}"').replace(f'"{_ID}"', f'"{rid}"'))
        self.w.write_foxglove_raw(SCENE, 0.0, ('{"deletions":[],"entities":[' + ",".join(parts) + "]}").encode())

    def plan(self, t: float, rover: int, waypoints) -> None:
        """Rover ``rover``'s new plan from ``t``."""
        self.w.write_foxglove(SCENE, t, {"deletions": [], "entities": [_plan_entity(t, rover, waypoints)]})

    def poses(self, t: float, x, y, heading) -> None:
        """The rovers' poses at ``t`` (R,) each (NaN: a rover without one): written as transforms at
        most every 1/``tf_rate_hz`` s, sampled into the trails once a second."""
        if t >= self._next_tf - 1e-9:
            self._next_tf = t + self._tf_period
            x, y, h = (np.asarray(a, dtype=float) for a in (x, y, heading))
            ok = np.flatnonzero(np.isfinite(x) & np.isfinite(y))
            hh = np.where(np.isfinite(h[ok]), h[ok], 0.0)
            ns = max(int(round(t * 1e9)), 0)
            head = _TF_HEAD % (ns // 1_000_000_000, ns % 1_000_000_000)
            z = f'{_Z_M}}},"rotation":{{"x":0.0,"y":0.0,"z":'
            body = ",".join(f'{head}{rid}","translation":{{"x":{xi}e-3,"y":{yi}e-3,"z":{z}{qz}e-5,"w":{qw}e-5}}}}'
                            for rid, xi, yi, qz, qw in zip(self.ids[ok].tolist(), _fixed(x[ok], 3), _fixed(y[ok], 3),
                                                           _fixed(np.sin(hh / 2), 5), _fixed(np.cos(hh / 2), 5)))
            self.w.write_foxglove_raw(TF, t, ('{"transforms":[' + body + "]}").encode())
            if t >= self._next_sample - 1e-9:
                self._next_sample = t + 1.0
                self._trail.append(np.stack([x, y, h], axis=1))
                del self._trail[:-TRAIL_POSES]
            if t >= self._next_trail - 1e-9:
                self._next_trail = t + TRAIL_EVERY_S
                self.trails(t)

    def trails(self, t: float) -> None:
        """Every rover's trail (:data:`TRAIL_POSES` poses, one a second) at ``t``."""
        if not self._trail:
            return
        p = np.stack(self._trail)  # (K, R, 3)
        ok = np.isfinite(p[:, :, 0]) & np.isfinite(p[:, :, 1])
        h = np.where(np.isfinite(p[:, :, 2]), p[:, :, 2], 0.0)
        x, y, qz, qw = _fixed(p[:, :, 0], 3), _fixed(p[:, :, 1], 3), _fixed(np.sin(h / 2), 5), _fixed(np.cos(h / 2), 5)
        ts = _time(t)
        head = '{"timestamp":{"sec":%d,"nsec":%d},"frame_id":"world","poses":[' % (ts["sec"], ts["nsec"])
        z = f'{_Z_M}}},"orientation":{{"x":0.0,"y":0.0,"z":'
        for j, rid in enumerate(self.ids.tolist()):
            poses = ",".join(f'{{"position":{{"x":{x[k][j]}e-3,"y":{y[k][j]}e-3,"z":{z}{qz[k][j]}e-5,'
                             f'"w":{qw[k][j]}e-5}}}}' for k in range(len(x)) if ok[k, j])
            self.w.write_foxglove_raw(trail_topic(rid), t, (head + poses + "]}").encode())

    def close(self, t: float) -> None:
        """The last trails, at the run's end ``t``."""
        self.trails(t)


def foxglove_records(path: str | Path) -> list[tuple[str, int, bytes]]:
    """The Foxglove messages of the run log ``path``, raw: (topic, log time ns, data) in file order
    (a log cut short: up to its last complete record)."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    topics: dict[int, str] = {}
    out = []
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, validate_crcs=False).records:
                if isinstance(rec, Channel):
                    topics[rec.id] = rec.topic
                elif isinstance(rec, Message) and topics.get(rec.channel_id, "").startswith(FOXGLOVE_PREFIX):
                    out.append((topics[rec.channel_id], rec.log_time, rec.data))
        except Exception:  # noqa: BLE001 — a file cut short may end inside any record, with any error
            pass
    return out


def _encode(msg: dict) -> bytes:
    return json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()
