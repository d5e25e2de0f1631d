"""Fleet messages: versioned schemas and their key expressions (thesis 3.1.2).

Every message is a JSON object ``{"schema": "roverbed.<kind>", "version": <n>, ...fields}``;
its fields are declared once, in :mod:`roverbed.schema.messages`. :func:`encode` writes one;
:func:`decode` checks the schema name, the version and every field against the declaration, and
raises :class:`MessageError` with the reason for anything else — a process logs the reason and
drops the message, it never crashes on one.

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
    roverbed/<fleet>/neighbours            base → rovers  NeighbourStates (every rover's latest state, for
                                                          collision avoidance)
    any key the rover is told              bridge → rover PositionFix (an external positioning system)

Times are seconds of the Unix epoch (``time.time()``): processes on one machine share it; on
several, keep their clocks synchronised (NTP/chrony). Units SI; heading counter-clockwise
from +x, radians.
"""

from __future__ import annotations

from typing import Any

import msgspec

from .._json import encode as json_bytes
from ..schema import translate
from ..schema._convert import _short
from ..schema.messages import (ACTIONS, MAX_ID, MODES, Command, Heartbeat, NeighbourStates, Plan, PositionFix,
                               RoverState, SensorSample, Truth, WheelCommand)

__all__ = ["MessageError", "Plan", "Command", "RoverState", "Heartbeat", "SensorSample", "WheelCommand",
           "Truth", "PositionFix", "NeighbourStates", "MODES", "ACTIONS", "encode", "decode", "key", "rover_id_from_key", "SCHEMA_VERSION",
           "MAX_MESSAGE_BYTES"]

SCHEMA_VERSION = 1
MAX_MESSAGE_BYTES = 1_000_000
_MAX_ID = MAX_ID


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


_KINDS: dict[str, type] = {"plan": Plan, "command": Command, "state": RoverState, "heartbeat": Heartbeat,
                           "sensor": SensorSample, "wheels": WheelCommand, "truth": Truth,
                           "fix": PositionFix, "neighbours": NeighbourStates}
_NAME = {cls: k for k, cls in _KINDS.items()}


_DECODER = msgspec.json.Decoder()
_ENVELOPE = {cls: f'{{"schema":"roverbed.{k}","version":{SCHEMA_VERSION},'.encode() for k, cls in _KINDS.items()}


def encode(message) -> bytes:
    """The message as JSON bytes with its schema name and version."""
    head = _ENVELOPE.get(type(message))
    if head is None:
        raise TypeError(f"`message` must be one of {', '.join(c.__name__ for c in _KINDS.values())}, "
                        f"got {type(message).__name__}")
    return head + json_bytes(message)[1:]


def decode(payload: bytes, expect: str | None = None):
    """The message in ``payload``; MessageError naming the reason if it is malformed, of an
    unknown schema or version, or not of the kind ``expect`` ("plan", "command", ...)."""
    if len(payload) > MAX_MESSAGE_BYTES:
        raise MessageError(f"message of {len(payload)} bytes is too large")
    try:
        d = _DECODER.decode(payload)
    except msgspec.DecodeError as e:
        raise MessageError(f"not JSON ({e})") from None
    except RecursionError:
        raise MessageError("not JSON this program reads (arrays or objects nested too deeply)") from None
    if not isinstance(d, dict):
        raise MessageError("not a JSON object")
    schema = d.pop("schema", None)
    if not isinstance(schema, str) or not schema.startswith("roverbed.") or schema[9:] not in _KINDS:
        raise MessageError(f"unknown schema {_short(schema)}")
    kind = schema[9:]
    version = d.pop("version", None)
    if isinstance(version, bool) or version != SCHEMA_VERSION:
        raise MessageError(f"{schema}: unsupported version {_short(version)} (this program reads version "
                           f"{SCHEMA_VERSION})")
    if expect is not None and kind != expect:
        raise MessageError(f"expected a roverbed.{expect} message, got {schema}")
    cls = _KINDS[kind]
    try:
        return msgspec.convert(d, cls, strict=True)
    except RecursionError:
        raise MessageError(f"{schema}: nested too deeply") from None
    except msgspec.ValidationError as e:
        where, what = translate(str(e), d, cls)
        raise MessageError(f"{schema}: {f'field {where!r}: ' if where else ''}{what}") from None
