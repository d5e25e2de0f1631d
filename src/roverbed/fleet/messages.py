"""Fleet messages: versioned schemas and their key expressions (thesis 3.1.2).

Every message is a JSON object ``{"schema": "roverbed.<kind>", "version": <n>, ...fields}``.
:func:`encode` writes one; :func:`decode` checks the schema name, the version and every field,
and raises :class:`MessageError` with the reason for anything else — a process logs the reason
and drops the message, it never crashes on one.

Key expressions (``<fleet>`` names one testbed; several share a network without mixing)::

    roverbed/<fleet>/rover/<id>/plan       base → rover   Plan
    roverbed/<fleet>/rover/<id>/command    base → rover   Command (start, stop, estop) for one rover
    roverbed/<fleet>/command               base → all     Command for every rover (the emergency stop)
    roverbed/<fleet>/rover/<id>/state      rover → base   RoverState
    roverbed/<fleet>/rover/<id>/heartbeat  rover → base   Heartbeat (which plan it holds)
    roverbed/<fleet>/base/heartbeat        base → rovers  Heartbeat (the link to the base)
    roverbed/<fleet>/rover/<id>/sensor     world → rover  SensorSample (a simulated iGPS sample)
    roverbed/<fleet>/rover/<id>/wheels     rover → world  WheelCommand (a simulated robot's wheels)
    roverbed/<fleet>/world/truth           world → base   Truth (true poses of simulated rovers)

Times are seconds of the Unix epoch (``time.time()``): processes on one machine share it; on
several, keep their clocks synchronised (NTP/chrony). Units SI; heading counter-clockwise
from +x, radians.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields
from typing import Any

import msgspec
import numpy as np

from .._validate import InputError
from ..schema import convert
from ..schema.mission import MAX_WAYPOINTS, OnboardSpec

__all__ = ["MessageError", "Plan", "Command", "RoverState", "Heartbeat", "SensorSample", "WheelCommand",
           "Truth", "MODES", "ACTIONS", "encode", "decode", "key", "rover_id_from_key", "SCHEMA_VERSION"]

SCHEMA_VERSION = 1

MODES = ("idle", "armed", "running", "finished", "stopped", "estopped")
"""Rover modes: no plan; plan held, waiting for its start; driving; plan done; stopped (by
command or by a safety rule: the state's ``reason`` says which); emergency-stopped (latched
until the rover is restarted or a new plan arrives)."""

ACTIONS = ("start", "stop", "estop")

_MAX_WAYPOINTS = MAX_WAYPOINTS
_MAX_ID = 1_000_000


class MessageError(ValueError):
    """A message that cannot be accepted; the text is the reason."""


def key(fleet: str, *parts: Any) -> str:
    """The key expression ``roverbed/<fleet>/<parts...>``.

    >>> key("lab", "rover", 3, "state")
    'roverbed/lab/rover/3/state'
    """
    if not isinstance(fleet, str) or not fleet or any(c in fleet for c in "/*$?#"):
        raise ValueError(f"`fleet` must be a non-empty name without '/', '*', '$', '?', '#', got {fleet!r}")
    return "/".join(["roverbed", fleet, *(str(p) for p in parts)])


def rover_id_from_key(key_expr: str) -> int:
    """The rover id in ``roverbed/<fleet>/rover/<id>/...``; MessageError if there is none."""
    parts = str(key_expr).split("/")
    try:
        i = parts.index("rover")
        rid = int(parts[i + 1])
    except (ValueError, IndexError):
        raise MessageError(f"key '{key_expr}' names no rover") from None
    return rid


# --- field checks -----------------------------------------------------------------------------

def _num(d: dict, name: str, *, low: float = -math.inf, high: float = math.inf, null: bool = False) -> float:
    v = d.get(name)
    if v is None and null:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise MessageError(f"field '{name}': expected a number, got {type(v).__name__}")
    v = float(v)
    if not math.isfinite(v):
        raise MessageError(f"field '{name}': not finite")
    if not low <= v <= high:
        raise MessageError(f"field '{name}': {v:g} out of range [{low:g}, {high:g}]")
    return v


def _opt_num(d: dict, name: str, **kw) -> float | None:
    return None if d.get(name) is None else _num(d, name, **kw)


def _int(d: dict, name: str, *, low: int = 0, high: int = _MAX_ID) -> int:
    v = d.get(name)
    if isinstance(v, bool) or not isinstance(v, int):
        raise MessageError(f"field '{name}': expected an integer, got {type(v).__name__}")
    if not low <= v <= high:
        raise MessageError(f"field '{name}': {v} out of range [{low}, {high}]")
    return v


def _str(d: dict, name: str, choices: tuple[str, ...] | None = None, *, null: bool = False,
         max_len: int = 200) -> str | None:
    v = d.get(name)
    if v is None and null:
        return None
    if not isinstance(v, str) or len(v) > max_len:
        raise MessageError(f"field '{name}': expected a string of at most {max_len} characters")
    if choices is not None and v not in choices:
        raise MessageError(f"field '{name}': '{v}' is not one of {', '.join(choices)}")
    return v


def _vec(d: dict, name: str, shape: tuple[int, ...], *, null_ok: bool = False) -> np.ndarray:
    v = d.get(name)
    try:
        a = np.array([[math.nan if x is None else x for x in row] if isinstance(row, list) else
                      (math.nan if row is None else row) for row in v], dtype=float) \
            if isinstance(v, list) else None
    except (TypeError, ValueError):
        a = None
    if a is None:
        raise MessageError(f"field '{name}': expected an array of numbers")
    want = tuple(a.shape[i] if s == -1 else s for i, s in enumerate(shape)) if a.ndim == len(shape) else shape
    if a.shape != want:
        raise MessageError(f"field '{name}': expected shape {shape}, got {a.shape}")
    bad = ~np.isfinite(a)
    if bad.any() and not null_ok:
        raise MessageError(f"field '{name}': not finite")
    return a


def _plain(a: np.ndarray | list) -> list:
    a = np.asarray(a, dtype=float)
    return [_plain(x) for x in a] if a.ndim > 1 else [float(x) if math.isfinite(x) else None for x in a]


# --- the schemas ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Plan:
    """A rover's plan: waypoints (N, 2) m driven in order at ``speed`` m/s, from ``start_time``
    (epoch s; None: wait for a start command), from ``start`` (3,) x, y (m), heading (rad): where the
    rover stands. ``plan_id`` names it (a rover restarted says which it holds); ``first_waypoint``
    is where to resume a plan interrupted by a restart; ``onboard`` the settings of the rover's
    onboard software (the mission's ``estimator``, ``controller`` and ``sensor`` tables,
    :class:`roverbed.schema.mission.OnboardSpec`)."""

    rover: int
    plan_id: str
    waypoints: np.ndarray
    speed: float
    start_time: float | None
    start: np.ndarray
    first_waypoint: int = 0
    onboard: OnboardSpec = OnboardSpec()

    def to_dict(self) -> dict:
        return {"rover": self.rover, "plan_id": self.plan_id, "waypoints": _plain(self.waypoints),
                "speed": self.speed, "start_time": self.start_time, "start": _plain(self.start),
                "first_waypoint": self.first_waypoint, "onboard": msgspec.to_builtins(self.onboard)}

    @classmethod
    def from_dict(cls, d: dict) -> "Plan":
        wp = _vec(d, "waypoints", (-1, 2))
        if not 1 <= len(wp) <= _MAX_WAYPOINTS:
            raise MessageError(f"field 'waypoints': expected 1 to {_MAX_WAYPOINTS} waypoints, got {len(wp)}")
        first = _int(d, "first_waypoint", high=len(wp) - 1)
        try:
            onboard = convert(d.get("onboard"), OnboardSpec, "field 'onboard'")
        except InputError as e:
            raise MessageError(str(e)) from None
        return cls(_int(d, "rover"), _str(d, "plan_id"), wp, _num(d, "speed", low=0.0, high=10.0),
                   _opt_num(d, "start_time", low=0.0), _vec(d, "start", (3,)), first, onboard)


@dataclass(frozen=True)
class Command:
    """An order to one rover (``rover``) or to all (``rover`` None): start, stop or estop, sent at ``t``."""

    action: str
    t: float
    rover: int | None = None
    seq: int = 0

    def to_dict(self) -> dict:
        return {"action": self.action, "t": self.t, "rover": self.rover, "seq": self.seq}

    @classmethod
    def from_dict(cls, d: dict) -> "Command":
        return cls(_str(d, "action", ACTIONS), _num(d, "t", low=0.0),
                   None if d.get("rover") is None else _int(d, "rover"), _int(d, "seq", high=2 ** 53))


@dataclass(frozen=True)
class RoverState:
    """What a rover publishes each control step.

    t : time stamp of the estimate (epoch s); position (2,) m, velocity (2,) m/s, heading rad:
    the onboard estimate; mode : one of MODES, ``reason`` why it stopped; health : estimator
    health (e.g. "ok", "coasting", "lost"); fix_age : s since the last good fix; plan_id, waypoint
    (the waypoint it is driving to) and n_waypoints: plan progress; v, dv : the wheel command
    (m/s); cross_track : m, positive left of the leg; heading_desired : rad, from guidance; estop_t : when it received an emergency
    stop (epoch s), else None.
    """

    rover: int
    t: float
    position: np.ndarray
    velocity: np.ndarray
    heading: float
    mode: str
    health: str
    fix_age: float
    plan_id: str | None
    waypoint: int
    n_waypoints: int
    v: float
    dv: float
    cross_track: float
    heading_desired: float = math.nan
    reason: str | None = None
    estop_t: float | None = None
    boot: str = ""

    def to_dict(self) -> dict:
        return {"rover": self.rover, "t": self.t, "position": _plain(self.position),
                "velocity": _plain(self.velocity), "heading": _f(self.heading), "mode": self.mode,
                "health": self.health, "fix_age": _f(self.fix_age), "plan_id": self.plan_id,
                "waypoint": self.waypoint, "n_waypoints": self.n_waypoints, "v": self.v, "dv": self.dv,
                "cross_track": _f(self.cross_track),
                "heading_desired": _f(self.heading_desired), "reason": self.reason, "estop_t": self.estop_t,
                "boot": self.boot}

    @classmethod
    def from_dict(cls, d: dict) -> "RoverState":
        return cls(_int(d, "rover"), _num(d, "t", low=0.0), _vec(d, "position", (2,), null_ok=True),
                   _vec(d, "velocity", (2,), null_ok=True), _num(d, "heading", null=True),
                   _str(d, "mode", MODES), _str(d, "health"), _num(d, "fix_age", low=0.0, null=True),
                   _str(d, "plan_id", null=True), _int(d, "waypoint", high=_MAX_WAYPOINTS),
                   _int(d, "n_waypoints", high=_MAX_WAYPOINTS), _num(d, "v", low=-10, high=10),
                   _num(d, "dv", low=-20, high=20), _num(d, "cross_track", null=True),
                   _num(d, "heading_desired", null=True), _str(d, "reason", null=True), _opt_num(d, "estop_t", low=0.0), _str(d, "boot"))


@dataclass(frozen=True)
class Heartbeat:
    """A sign of life: ``sender`` "base" or "rover" (then ``rover`` is its id), sent at ``t``.
    A rover's heartbeat says which plan it holds (``plan_id``, None for none) and its ``boot``
    (a name drawn at start: a new one means the rover was restarted)."""

    sender: str
    t: float
    rover: int | None = None
    plan_id: str | None = None
    boot: str = ""
    seq: int = 0

    def to_dict(self) -> dict:
        return {"sender": self.sender, "t": self.t, "rover": self.rover, "plan_id": self.plan_id,
                "boot": self.boot, "seq": self.seq}

    @classmethod
    def from_dict(cls, d: dict) -> "Heartbeat":
        sender = _str(d, "sender", ("base", "rover"))
        rover = _int(d, "rover") if sender == "rover" else None
        return cls(sender, _num(d, "t", low=0.0), rover, _str(d, "plan_id", null=True), _str(d, "boot"),
                   _int(d, "seq", high=2 ** 53))


@dataclass(frozen=True)
class SensorSample:
    """One positioning sample: time ``t`` it was taken (epoch s), the fix ``position`` (3,) m
    (NaN without a fix), its ``covariance`` (3, 3) m², the fix ``status`` (FixStatus value, 0 or 1
    usable) and the raw ``sweep`` angles (M, 2) rad (NaN where a transmitter was not seen)."""

    rover: int
    t: float
    position: np.ndarray
    covariance: np.ndarray
    status: int
    sweep: np.ndarray

    def to_dict(self) -> dict:
        return {"rover": self.rover, "t": self.t, "position": _plain(self.position),
                "covariance": _plain(self.covariance), "status": self.status, "sweep": _plain(self.sweep)}

    @classmethod
    def from_dict(cls, d: dict) -> "SensorSample":
        return cls(_int(d, "rover"), _num(d, "t", low=0.0), _vec(d, "position", (3,), null_ok=True),
                   _vec(d, "covariance", (3, 3), null_ok=True), _int(d, "status", high=255),
                   _vec(d, "sweep", (-1, 2), null_ok=True))


@dataclass(frozen=True)
class WheelCommand:
    """A wheel command to a robot: speed ``v`` and differential ``dv`` = right − left (m/s), at ``t``."""

    rover: int
    t: float
    v: float
    dv: float

    def to_dict(self) -> dict:
        return {"rover": self.rover, "t": self.t, "v": self.v, "dv": self.dv}

    @classmethod
    def from_dict(cls, d: dict) -> "WheelCommand":
        return cls(_int(d, "rover"), _num(d, "t", low=0.0), _num(d, "v", low=-10, high=10),
                   _num(d, "dv", low=-20, high=20))


@dataclass(frozen=True)
class Truth:
    """True poses of the simulated rovers at ``t``: ``rovers`` (B,) ids, ``pose`` (B, 3) x, y, heading."""

    t: float
    rovers: np.ndarray
    pose: np.ndarray

    def to_dict(self) -> dict:
        return {"t": self.t, "rovers": [int(r) for r in self.rovers], "pose": _plain(self.pose)}

    @classmethod
    def from_dict(cls, d: dict) -> "Truth":
        r = d.get("rovers")
        if not isinstance(r, list) or not all(isinstance(x, int) and not isinstance(x, bool) for x in r):
            raise MessageError("field 'rovers': expected a list of integers")
        return cls(_num(d, "t", low=0.0), np.array(r, dtype=np.int64), _vec(d, "pose", (len(r), 3)))


def _f(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


_KINDS: dict[str, type] = {"plan": Plan, "command": Command, "state": RoverState, "heartbeat": Heartbeat,
                           "sensor": SensorSample, "wheels": WheelCommand, "truth": Truth}
_NAME = {cls: k for k, cls in _KINDS.items()}


def encode(message) -> bytes:
    """The message as JSON bytes with its schema name and version."""
    kind = _NAME.get(type(message))
    if kind is None:
        raise TypeError(f"`message` must be one of {', '.join(c.__name__ for c in _KINDS.values())}, "
                        f"got {type(message).__name__}")
    d = {"schema": f"roverbed.{kind}", "version": SCHEMA_VERSION}
    d.update(message.to_dict())
    return json.dumps(d, separators=(",", ":"), allow_nan=False).encode()


def decode(payload: bytes, expect: str | None = None):
    """The message in ``payload``; MessageError naming the reason if it is malformed, of an
    unknown schema or version, or not of the kind ``expect`` ("plan", "command", ...)."""
    if len(payload) > 1_000_000:
        raise MessageError(f"message of {len(payload)} bytes is too large")
    try:
        d = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise MessageError(f"not JSON ({e.__class__.__name__}: {e})") from None
    if not isinstance(d, dict):
        raise MessageError("not a JSON object")
    schema = d.get("schema")
    if not isinstance(schema, str) or not schema.startswith("roverbed.") or schema[9:] not in _KINDS:
        raise MessageError(f"unknown schema {schema!r}")
    kind = schema[9:]
    version = d.get("version")
    if isinstance(version, bool) or version != SCHEMA_VERSION:
        raise MessageError(f"{schema}: unsupported version {version!r} (this program reads version {SCHEMA_VERSION})")
    if expect is not None and kind != expect:
        raise MessageError(f"expected a roverbed.{expect} message, got {schema}")
    cls = _KINDS[kind]
    known = {f.name for f in fields(cls)} | {"schema", "version"}
    extra = sorted(set(d) - known)
    if extra:
        raise MessageError(f"{schema}: unknown field '{extra[0]}'")
    return cls.from_dict(d)
