"""A second implementation of the Foxglove view's messages, for the tests: every message put
together entity by entity and field by field from the protobuf wire format's few pieces (as
``roverbed.runlog.foxglove`` encoded them before it filled numpy templates), the same field
order. ``tests/runlog/test_foxglove.py`` holds the module's messages equal to these, byte for
byte."""

import math
import struct

Z_M = 0.15          # the rovers' boxes and trails stand this high, m
BOX_RADIUS_M = 0.3  # a rover's box when its footprint is not known, m


def varint(n: int) -> bytes:
    out = bytearray()
    while n > 0x7F:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def ld(field: int, payload: bytes) -> bytes:
    return varint(field << 3 | 2) + varint(len(payload)) + payload


def dbl(field: int, v: float) -> bytes:
    return varint(field << 3 | 1) + struct.pack("<d", v)


def vint(field: int, n: int) -> bytes:
    return varint(field << 3) + varint(int(n))


def string(field: int, s: str) -> bytes:
    return ld(field, s.encode())


def vec3(x, y, z) -> bytes:   # Vector3 / Point3
    return dbl(1, x) + dbl(2, y) + dbl(3, z)


def quat(x, y, z, w) -> bytes:  # Quaternion (Color: r, g, b, a alike)
    return dbl(1, x) + dbl(2, y) + dbl(3, z) + dbl(4, w)


def timestamp(t: float) -> bytes:   # seconds = 1, nanos = 2, zeros left out
    sec, nsec = divmod(max(int(round(t * 1e9)), 0), 10 ** 9)
    return (vint(1, sec) if sec else b"") + (vint(2, nsec) if nsec else b"")


def pose(x=0.0, y=0.0, z=0.0, yaw=0.0) -> bytes:
    return ld(1, vec3(x, y, z)) + ld(2, quat(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))


def line(points, colour, kind=0, thickness=0.02) -> bytes:   # LinePrimitive
    return (vint(1, kind) + ld(2, pose()) + dbl(3, thickness) + b"".join(ld(5, vec3(*p)) for p in points)
            + ld(6, colour))


def shape(p: bytes, size, colour) -> bytes:   # SpherePrimitive, CubePrimitive
    return ld(1, p) + ld(2, vec3(*size)) + ld(3, colour)


WHITE, BLUE, PLAN = quat(1.0, 1.0, 1.0, 1.0), quat(0.35, 0.65, 1.0, 1.0), quat(0.8, 0.8, 0.8, 0.6)
TRAIL = quat(0.35, 0.65, 1.0, 0.7)


def plan_entity(t: float, rover: int, waypoints) -> bytes:
    """SceneEntity ``plan/<rover>``: timestamp, frame, id, a sphere per waypoint, the line through them."""
    pts = [(float(x), float(y), 0.01) for x, y in waypoints]
    spheres = b"".join(ld(9, shape(pose(*p), (0.12, 0.12, 0.12), PLAN)) for p in pts)
    lines = ld(11, line(pts, PLAN)) if len(pts) > 1 else b""
    return ld(1, timestamp(t)) + string(2, "world") + string(3, f"plan/{rover}") + spheres + lines


def rover_entity(rover: int, radius: float) -> bytes:
    """SceneEntity ``rover/<rover>``: timestamp, frame-locked, its arrow and box; then frame, id, label."""
    side = 2 * radius / math.sqrt(2)
    arrow = ld(1, pose(0.0, 0.0, 0.12)) + dbl(2, radius) + dbl(3, 0.04) + dbl(4, 0.12) + dbl(5, 0.1) + ld(6, WHITE)
    label = ld(1, pose(0.0, 0.0, 0.45)) + vint(2, 1) + dbl(3, 0.25) + ld(5, WHITE) + string(6, str(rover))
    return (ld(1, timestamp(0.0)) + vint(5, 1) + ld(7, arrow) + ld(8, shape(pose(), (side, side, 0.2), BLUE))
            + string(2, f"rover/{rover}") + string(3, f"rover/{rover}") + ld(13, label))


def trail_entity(t: float, rover: int, points) -> bytes:
    """SceneEntity ``trail/<rover>``: a line strip through ``points`` (x, y), none: no line."""
    pts = [(float(x), float(y), Z_M) for x, y in points]
    return (ld(1, timestamp(t)) + string(2, "world") + string(3, f"trail/{rover}")
            + (ld(11, line(pts, TRAIL, thickness=0.03)) if pts else b""))


def transform(t: float, rover: int, x, y, heading) -> bytes:
    """FrameTransform world -> rover/<rover>: translation, rotation (its x, y left out), parent, child, timestamp."""
    h = heading if math.isfinite(heading) else 0.0
    rot = dbl(3, math.sin(h / 2)) + dbl(4, math.cos(h / 2))
    return (ld(4, vec3(float(x), float(y), Z_M)) + ld(5, rot) + string(2, "world") + string(3, f"rover/{rover}")
            + ld(1, timestamp(t)))


def scene(entities) -> bytes:   # SceneUpdate.entities = 2
    return b"".join(ld(2, e) for e in entities)


def transforms(t: float, ids, x, y, heading) -> bytes:   # FrameTransforms.transforms = 1, rovers with a position
    return b"".join(ld(1, transform(t, int(r), a, b, h)) for r, a, b, h in zip(ids, x, y, heading)
                    if math.isfinite(a) and math.isfinite(b))


def trails(t: float, ids, samples) -> bytes:
    """``samples`` a list of (R, 2) positions, oldest first; a position without x or y left out."""
    return scene(trail_entity(t, int(r), [p[j] for p in samples if math.isfinite(p[j][0]) and math.isfinite(p[j][1])])
                 for j, r in enumerate(ids))


def header_rovers(ids, waypoints, radius) -> bytes:
    """The t = 0 scene's plans and rovers (after the room's entities)."""
    radius = [BOX_RADIUS_M] * len(ids) if radius is None else list(radius)
    return scene([plan_entity(0.0, int(r), w) for r, w in zip(ids, waypoints)]
                 + [rover_entity(int(r), float(a)) for r, a in zip(ids, radius)])
