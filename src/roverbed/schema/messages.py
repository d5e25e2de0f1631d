"""The fleet's messages: every field declared once (type, unit, bounds, doc), as msgspec Structs.

:mod:`roverbed.fleet.messages` puts them on the wire (the envelope, the key expressions); the
validation of what arrives is these declarations. Array fields are declared as the JSON they are
(lists of numbers, ``null`` for a missing value) and held as float numpy arrays (``null`` → NaN),
checked for shape once decoded. Times are seconds of the Unix epoch; units SI; heading
counter-clockwise from +x, radians.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import msgspec
import numpy as np

from ._convert import field
from .mission import MAX_WAYPOINTS, OnboardSpec

__all__ = ["MODES", "ACTIONS", "Message", "Plan", "Command", "RoverState", "Heartbeat", "SensorSample",
           "WheelCommand", "Truth", "PositionFix", "NeighbourStates", "MAX_ID", "MAX_SEQ"]

MODES = ("idle", "armed", "running", "finished", "stopped", "estopped")
"""Rover modes: no plan; plan held, waiting for its start; driving; plan done; stopped (by
command or by a safety rule: the state's ``reason`` says which); emergency-stopped (latched
until a release command, or the rover program's restart)."""

ACTIONS = ("start", "stop", "estop", "release")

MAX_ID = 1_000_000
MAX_SEQ = 2 ** 53
_MAX_TEXT = 200

RoverId = Annotated[int, field("rover id", ge=0, le=MAX_ID)]
Epoch = Annotated[float, field("time, epoch seconds", unit="s", ge=0.0)]
Seq = Annotated[int, field("sequence number of the sender", ge=0, le=MAX_SEQ)]
Text = Annotated[str, field("text", max_length=_MAX_TEXT)]
Num = float | None           # a number; null on the wire for a missing value (NaN)
Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]


class Message(msgspec.Struct, forbid_unknown_fields=True):
    """Base of the fleet's messages: unknown fields refused."""


def _array(value, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a float array of ``shape`` (-1: any length), None → NaN."""
    a = np.array(value, dtype=float) if not isinstance(value, np.ndarray) else value.astype(float, copy=False)
    want = tuple(a.shape[i] if s == -1 and i < a.ndim else s for i, s in enumerate(shape))
    if a.shape != want:
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    return a


def _vector(value, name: str, n: int) -> np.ndarray:
    """``value`` (n numbers, None → NaN) as a float array: :func:`_array` of a flat vector, quicker."""
    if isinstance(value, np.ndarray):
        return _array(value, name, (n,))
    if len(value) != n:
        raise ValueError(f"{name}: expected shape ({n},), got ({len(value)},)")
    return np.array([math.nan if x is None else x for x in value], dtype=float)


def _none_to_nan(rows) -> list:
    if isinstance(rows, np.ndarray):
        return rows
    return [(_none_to_nan(r) if isinstance(r, (list, tuple)) else (math.nan if r is None else r)) for r in rows]


class Plan(Message):
    """A rover's plan: ``waypoints`` (N, 2) m driven in order at ``speed`` m/s (0: the controller's),
    from ``start_time`` (epoch s; None: wait for a start command), from ``start`` (3,) x, y (m),
    heading (rad): where the rover stands. ``plan_id`` names it (a rover restarted says which it
    holds); ``first_waypoint`` is where to resume a plan interrupted by a restart; ``onboard`` the
    settings of the rover's onboard software."""

    rover: RoverId
    plan_id: Text
    waypoints: Annotated[tuple[Vec2, ...], field("waypoints (N, 2)", unit="m", min_length=1,
                                                 max_length=MAX_WAYPOINTS)]
    speed: Annotated[float, field("speed V (0: the controller's)", unit="m/s", ge=0.0, le=10.0)]
    start_time: Epoch | None
    start: Annotated[Vec3, field("start pose x, y (m), heading (rad)")]
    first_waypoint: Annotated[int, field("waypoint to resume from", ge=0, le=MAX_WAYPOINTS)] = 0
    onboard: OnboardSpec = OnboardSpec()

    def __post_init__(self):
        self.waypoints = _array(self.waypoints, "waypoints", (-1, 2))
        self.start = _array(self.start, "start", (3,))
        if not (np.isfinite(self.waypoints).all() and np.isfinite(self.start).all()):
            raise ValueError("waypoints: not finite")
        if not 1 <= len(self.waypoints) <= MAX_WAYPOINTS:
            raise ValueError(f"waypoints: expected 1 to {MAX_WAYPOINTS} waypoints, got {len(self.waypoints)}")
        if self.first_waypoint > len(self.waypoints) - 1:
            raise ValueError(f"first_waypoint: {self.first_waypoint} is out of range [0, {len(self.waypoints) - 1}]")


class Command(Message):
    """An order to one rover (``rover``) or to all (``rover`` None): start, stop, estop (latched) or
    release (of an emergency stop: the rover is then stopped, and a start command drives on), sent at ``t``."""

    action: Literal[ACTIONS]
    t: Epoch
    rover: RoverId | None = None
    seq: Seq = 0


class RoverState(Message):
    """What a rover publishes each control step.

    t : time stamp of the estimate (epoch s); position (2,) m, velocity (2,) m/s, heading rad:
    the onboard estimate (a rover without one yet: its newest fix, velocity 0, heading NaN;
    all NaN without a fix in the room's frame); mode : one of MODES, ``reason`` why it stopped; health : estimator
    health (e.g. "ok", "coasting", "lost"); fix_age : s since the last good fix; plan_id, waypoint
    (the waypoint it is driving to) and n_waypoints: plan progress; v, dv : the wheel command
    (m/s); cross_track : m, positive left of the leg; heading_desired : rad, from guidance;
    estop_t : when it received an emergency stop (epoch s), else None; what the robot reports of
    itself (:class:`roverbed.drivers.base.RobotStatus`): battery_v (V, NaN: not reported),
    motors_enabled, stalled (a wheel), bumped (a bumper), robot_fault (None: none) — None for a
    sender that does not report them.
    """

    rover: RoverId
    t: Epoch
    position: tuple[Num, Num]
    velocity: tuple[Num, Num]
    heading: Num
    mode: Literal[MODES]
    health: Text
    fix_age: Annotated[float, field("s since the last good fix", unit="s", ge=0.0)] | None
    plan_id: Text | None
    waypoint: Annotated[int, field("waypoint driven to", ge=0, le=MAX_WAYPOINTS)]
    n_waypoints: Annotated[int, field("waypoints in the plan", ge=0, le=MAX_WAYPOINTS)]
    v: Annotated[float, field("wheel command V", unit="m/s", ge=-10.0, le=10.0)]
    dv: Annotated[float, field("wheel command ΔV", unit="m/s", ge=-20.0, le=20.0)]
    cross_track: Num
    heading_desired: Num = math.nan
    reason: Text | None = None
    estop_t: Epoch | None = None
    boot: Text = ""
    battery_v: Annotated[float, field("robot's battery voltage", unit="V", ge=0.0, le=100.0)] | None = None
    motors_enabled: bool | None = None
    stalled: bool | None = None
    bumped: bool | None = None
    robot_fault: Text | None = None

    def __post_init__(self):
        self.position = _vector(self.position, "position", 2)
        self.velocity = _vector(self.velocity, "velocity", 2)
        if self.heading is None:
            self.heading = math.nan
        if self.fix_age is None:
            self.fix_age = math.nan
        if self.cross_track is None:
            self.cross_track = math.nan
        if self.heading_desired is None:
            self.heading_desired = math.nan
        if self.battery_v is None:
            self.battery_v = math.nan


class Heartbeat(Message):
    """A sign of life: ``sender`` "base" or "rover" (then ``rover`` is its id), sent at ``t``.
    A rover's heartbeat says which plan it holds (``plan_id``, None for none) and its ``boot``
    (a name drawn at start: a new one means the rover was restarted)."""

    sender: Literal["base", "rover"]
    t: Epoch
    rover: RoverId | None = None
    plan_id: Text | None = None
    boot: Text = ""
    seq: Seq = 0

    def __post_init__(self):
        if self.sender == "rover" and self.rover is None:
            raise ValueError("rover: a rover's heartbeat names its rover")
        if self.sender == "base":
            self.rover = None


class SensorSample(Message):
    """One positioning sample: time ``t`` it was taken (epoch s), the fix ``position`` (3,) m
    (NaN without a fix), its ``covariance`` (3, 3) m², the fix ``status`` (FixStatus value; 0 OK, 1
    outlier dropped and 6 unchecked — two transmitters — carry a position) and the raw ``sweep`` angles
    (M, 2) rad (NaN where a transmitter was not seen)."""

    rover: RoverId
    t: Epoch
    position: tuple[Num, Num, Num]
    covariance: tuple[tuple[Num, Num, Num], tuple[Num, Num, Num], tuple[Num, Num, Num]]
    status: Annotated[int, field("fix status", ge=0, le=255)]
    sweep: Annotated[tuple[tuple[Num, Num], ...], field("sweep angles (M, 2)", unit="rad", max_length=1000)]

    def __post_init__(self):
        self.position = _vector(self.position, "position", 3)
        self.covariance = _array(_none_to_nan(self.covariance), "covariance", (3, 3))
        self.sweep = _array(_none_to_nan(self.sweep), "sweep", (-1, 2)) if len(self.sweep) else np.zeros((0, 2))


class PositionFix(Message):
    """A position fix from an external positioning system (an iGPS or motion-capture bridge): taken
    at ``t`` (epoch s), ``position`` (3,) x, y, z m in the room's frame (z null: not measured),
    ``covariance`` (3, 3) m², ``source`` what produced it. A rover checks each before it uses it
    (:func:`roverbed.drivers.external.check_fix`: stale, from the future, off the floor, not
    finite, covariance not positive definite: refused and counted)."""

    t: Epoch
    position: tuple[Num, Num, Num]
    covariance: tuple[tuple[Num, Num, Num], tuple[Num, Num, Num], tuple[Num, Num, Num]]
    source: Text = ""
    seq: Seq = 0

    def __post_init__(self):
        self.position = _array(_none_to_nan(self.position), "position", (3,))
        self.covariance = _array(_none_to_nan(self.covariance), "covariance", (3, 3))


class WheelCommand(Message):
    """A wheel command to a robot: speed ``v`` and differential ``dv`` = right − left (m/s), at ``t``;
    for a vehicle whose command is not the wheels' (a blimp's thrust), ``command`` carries all its
    values (``v``, ``dv`` then 0 and ignored)."""

    rover: RoverId
    t: Epoch
    v: Annotated[float, field("speed V", unit="m/s", ge=-10.0, le=10.0)]
    dv: Annotated[float, field("differential ΔV = right − left", unit="m/s", ge=-20.0, le=20.0)]
    command: Annotated[tuple[float, ...], field("the vehicle's command, when it is not (V, ΔV)", min_length=1,
                                                max_length=16)] | None = None


class NeighbourStates(Message):
    """Every rover's latest state as the base heard it, relayed at ``t`` for the rovers' collision
    avoidance (signed by the base: a rover hears its neighbours without holding their keys):
    ``rovers`` (B,) ids; ``t_state`` (B,) the time stamp of each one's estimate (epoch s);
    ``position`` (B, 2) m and ``velocity`` (B, 2) m/s, the estimates; ``radius`` (B,) m their
    footprints; ``max_speed_mps`` the fastest any of them drives (a stale state's footprint grows by
    it times the state's age); ``done`` (B,) which have finished their plans."""

    t: Epoch
    rovers: Annotated[tuple[RoverId, ...], field("rover ids", max_length=100_000)]
    t_state: Annotated[tuple[Epoch, ...], field("each estimate's time stamp (B,)", max_length=100_000)]
    position: Annotated[tuple[Vec2, ...], field("estimated positions (B, 2)", unit="m", max_length=100_000)]
    velocity: Annotated[tuple[Vec2, ...], field("estimated velocities (B, 2)", unit="m/s", max_length=100_000)]
    radius: Annotated[tuple[Annotated[float, field("footprint radius", unit="m", ge=0.0, le=10.0)], ...],
                      field("footprint radii (B,)", unit="m", max_length=100_000)]
    max_speed_mps: Annotated[float, field("the fastest any rover drives", unit="m/s", ge=0.0, le=10.0)]
    done: Annotated[tuple[bool, ...], field("which have finished their plans (B,): they keep station and make "
                                            "way", max_length=100_000)] | None = None

    def __post_init__(self):
        b = len(self.rovers)
        if self.done is not None:
            self.done = np.asarray(self.done, dtype=bool).reshape(-1)
            if len(self.done) != b:
                raise ValueError(f"done: expected {b} rows, got {len(self.done)}")
        self.rovers = np.asarray(self.rovers, dtype=np.int64)
        if len(set(self.rovers.tolist())) != b:
            raise ValueError("rovers: an id appears twice")
        for name, shape in (("t_state", (b,)), ("position", (b, 2)), ("velocity", (b, 2)), ("radius", (b,))):
            v = getattr(self, name)
            setattr(self, name, _array(v, name, shape) if len(v) else np.zeros(shape))
            if len(getattr(self, name)) != b:
                raise ValueError(f"{name}: expected {b} rows, got {len(getattr(self, name))}")


class Truth(Message):
    """True poses of the simulated rovers at ``t``: ``rovers`` (B,) ids, ``pose`` (B, 3) x, y, heading;
    ``z`` (B,) their altitudes (m) for vehicles that leave the floor (None: planar)."""

    t: Epoch
    rovers: Annotated[tuple[RoverId, ...], field("rover ids", max_length=100_000)]
    pose: Annotated[tuple[Vec3, ...], field("true poses (B, 3)", max_length=100_000)]
    z: Annotated[tuple[Num, ...], field("true altitudes (B,)", unit="m", max_length=100_000)] | None = None

    def __post_init__(self):
        self.rovers = np.asarray(self.rovers, dtype=np.int64)
        self.pose = _array(self.pose, "pose", (len(self.rovers), 3)) if len(self.pose) else np.zeros((0, 3))
        if len(self.pose) != len(self.rovers):
            raise ValueError(f"pose: expected shape ({len(self.rovers)}, 3), got {self.pose.shape}")
        if self.z is not None:
            self.z = _array(_none_to_nan(self.z), "z", (len(self.rovers),))
