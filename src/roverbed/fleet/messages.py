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
    roverbed/<fleet>/batch/<kind>/<block>  the messages of one step on ``rover/<id>/<kind>`` keys, as
                                           one: a batch (:func:`pack_batch`)

Batches: the streams a simulated fleet sends per rover and per step — samples, wheel commands,
states, heartbeats (:data:`BATCHED`) — go, from a program that sends several at once (the world;
a rover program of several rovers), as one Zenoh message per block of :data:`BATCH_BLOCK` rover
ids (:func:`batch_key`: block ``k`` holds rovers ``(k − 1)·10 + 1 … k·10``, block 0 rover 0), each
entry still the message it would have been on its own key, encoded and — on an authenticated
fleet — sealed for that key (:mod:`roverbed.fleet.auth`). A batch is a container, not a message:
its receiver checks every entry as it checks a message on that key (its key of the batch's kind
and block, its proof, its schema) and refuses, and counts, each bad entry alone; the others are
delivered. So 100 rovers in programs of 10 make 10 sample, 10 wheel and 10 state messages a step,
not 100 of each, and a program reads only the blocks of its own rovers.

Times are seconds of the Unix epoch (``time.time()``): processes on one machine share it; on
several, keep their clocks synchronised (NTP/chrony). Units SI; heading counter-clockwise
from +x, radians.
"""

from __future__ import annotations

from typing import Any

import msgspec
import numpy as np

from .._json import encode as json_bytes
from ..schema import translate
from ..schema._convert import _short
from ..schema.messages import (ACTIONS, MAX_ID, MODES, Command, Heartbeat, NeighbourStates, Plan, PositionFix,
                               RoverState, SensorSample, Truth, WheelCommand)

__all__ = ["BATCHED", "BATCH_BLOCK", "MAX_BATCH_ENTRIES", "batch_key", "batch_of", "pack_batch", "unpack_batch",
           "MessageError", "Plan", "Command", "RoverState", "Heartbeat", "SensorSample", "WheelCommand",
           "Truth", "PositionFix", "NeighbourStates", "MODES", "ACTIONS", "encode", "encode_rows", "decode", "key",
           "rover_id_from_key", "SCHEMA_VERSION", "MAX_MESSAGE_BYTES"]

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


_ROW = msgspec.json.Encoder()


def encode_rows(cls, rows: dict, same: dict | None = None) -> list[bytes]:
    """The messages of kind ``cls`` whose fields are the rows of ``rows`` (field name → a sequence,
    or an array, of one value per message) and ``same`` (field name → the value of every
    message), each encoded as :func:`encode` encodes ``cls(**fields)`` — byte for byte — without
    making the messages (no per-message conversion of arrays): for a program that sends one per
    rover each step. Arrays are turned into lists once for all rows; NaN and ±inf become null."""
    head = _ENVELOPE.get(cls)
    if head is None:
        raise TypeError(f"`cls` must be one of {', '.join(c.__name__ for c in _KINDS.values())}, got {cls!r}")
    same = same or {}
    names = cls.__struct_fields__
    if set(names) != set(rows) | set(same) or set(rows) & set(same):
        raise ValueError(f"give each field of {cls.__name__} once, in `rows` or `same`: {', '.join(names)}")
    cols = [rows[f].tolist() if isinstance(rows[f], np.ndarray) else list(rows[f]) for f in names if f in rows]
    n = len(cols[0]) if cols else 0
    if any(len(c) != n for c in cols):
        raise ValueError(f"the columns of `rows` differ in length: {[len(c) for c in cols]}")
    fixed = {f: (v.tolist() if isinstance(v, (np.ndarray, np.generic)) else v) for f, v in same.items()}
    order = [f for f in names if f in rows]
    out = []
    for vals in zip(*cols):
        d = dict(zip(order, vals))
        d.update(fixed)
        out.append(head + _ROW.encode({f: d[f] for f in names})[1:])
    return out


def _wire(cls):
    """A decoder of ``cls``'s messages as they are on the wire (the envelope's ``schema`` and
    ``version`` beside the fields, every field's declaration as ``cls``'s)."""
    fields = [("schema", str), ("version", int)]
    for f in msgspec.structs.fields(cls):
        default = f.default if f.default is not msgspec.NODEFAULT else (
            msgspec.field(default_factory=f.default_factory) if f.default_factory is not msgspec.NODEFAULT else None)
        fields.append((f.name, f.type) if default is None and f.required else (f.name, f.type, default))
    wire = msgspec.defstruct(f"_{cls.__name__}OnTheWire", fields, forbid_unknown_fields=True)
    return msgspec.json.Decoder(wire), tuple(f.name for f in msgspec.structs.fields(cls))


_FAST_KINDS = ("state", "sensor", "wheels", "heartbeat", "neighbours", "truth")
_FAST = {k: _wire(_KINDS[k]) for k in _FAST_KINDS}


def decode(payload: bytes, expect: str | None = None):
    """The message in ``payload``; MessageError naming the reason if it is malformed, of an
    unknown schema or version, or not of the kind ``expect`` ("plan", "command", ...).

    The streams (states, samples, wheel commands, heartbeats, relayed states, truth: many a step)
    are decoded straight into their declared types; whatever that refuses goes the general way,
    which checks the same declarations and names the reason."""
    if len(payload) > MAX_MESSAGE_BYTES:
        raise MessageError(f"message of {len(payload)} bytes is too large")
    fast = _FAST.get(expect)
    if fast is not None:
        try:
            w = fast[0].decode(payload)
            if w.schema == f"roverbed.{expect}" and w.version == SCHEMA_VERSION and type(w.version) is int:
                return _KINDS[expect](*msgspec.structs.astuple(w)[2:])
        except (msgspec.DecodeError, ValueError, TypeError, RecursionError):
            pass  # refused: the general way says why
    return _decode(payload, expect)


def _decode(payload: bytes, expect: str | None):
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


# --- batches ---------------------------------------------------------------------------------------

BATCHED = ("sensor", "wheels", "state", "heartbeat")
"""The kinds of ``rover/<id>/<kind>`` message that travel in batches when a program sends several."""
BATCH_BLOCK = 10
"""Rover ids per batch: block ``k`` holds rovers ``(k − 1)·BATCH_BLOCK + 1 … k·BATCH_BLOCK``."""
MAX_BATCH_ENTRIES = 8 * BATCH_BLOCK
"""The most entries a batch may hold (a few messages per rover of its block)."""
_BATCH_MAGIC = b"roverbed.batch/1\n"
_MAX_KEY_BYTES = 300


def _block(rid: int) -> int:
    return (rid + BATCH_BLOCK - 1) // BATCH_BLOCK


def batch_of(key_expr: str) -> tuple[str, str, int] | None:
    """(fleet, kind, rover id) of a key ``roverbed/<fleet>/rover/<id>/<kind>`` whose kind travels in
    batches (:data:`BATCHED`); None for any other key."""
    p = key_expr.split("/")
    if len(p) != 5 or p[0] != "roverbed" or p[2] != "rover" or p[4] not in BATCHED:
        return None
    if not (p[3].isascii() and p[3].isdigit() and p[3] == str(int(p[3])) and int(p[3]) <= _MAX_ID):
        return None
    return p[1], p[4], int(p[3])


_BATCH_KEYS: dict[str, str | None] = {}


def batch_key(key_expr: str) -> str | None:
    """The key of the batch a message on ``key_expr`` goes in (module doc), or None for a key whose
    messages do not travel in batches.

    >>> batch_key("roverbed/lab/rover/13/state")
    'roverbed/lab/batch/state/2'
    """
    bk = _BATCH_KEYS.get(key_expr, False)
    if bk is False:
        b = batch_of(key_expr)
        bk = None if b is None else f"roverbed/{b[0]}/batch/{b[1]}/{_block(b[2])}"
        if len(_BATCH_KEYS) < 100_000:  # the keys a program sends and hears: its rovers' (any key heard is bounded)
            _BATCH_KEYS[key_expr] = bk
    return bk


def pack_batch(entries) -> bytes:
    """One batch of ``entries`` ((key, payload bytes) pairs, each the whole message as it would be
    sent on its key): a header line, then per entry the key's and the payload's lengths (4 bytes
    each, big-endian), the key (UTF-8) and the payload."""
    parts = [_BATCH_MAGIC]
    for k, payload in entries:
        kb = k.encode()
        parts += [len(kb).to_bytes(4, "big"), len(payload).to_bytes(4, "big"), kb, payload]
    return b"".join(parts)


def unpack_batch(payload: bytes, batch_key_expr: str) -> list[tuple[str, bytes]]:
    """The (key, payload) entries of a batch received on ``batch_key_expr``; MessageError if the
    batch is malformed (its framing), too large, or has more than :data:`MAX_BATCH_ENTRIES`
    entries. The entries are not checked here: their receiver checks each as a message on its key
    (and refuses one whose key is not of the batch's kind and block, :func:`batch_key`)."""
    if len(payload) > MAX_MESSAGE_BYTES:
        raise MessageError(f"batch of {len(payload)} bytes is too large")
    if not payload.startswith(_BATCH_MAGIC):
        raise MessageError("not a roverbed batch")
    p = batch_key_expr.split("/")
    if len(p) != 5 or p[2] != "batch":
        raise MessageError(f"key '{batch_key_expr}' is not a batch's")
    out, i, n = [], len(_BATCH_MAGIC), len(payload)
    while i < n:
        if len(out) >= MAX_BATCH_ENTRIES:
            raise MessageError(f"batch of more than {MAX_BATCH_ENTRIES} entries")
        if n - i < 8:
            raise MessageError("batch cut short (an entry's header)")
        lk, lp = int.from_bytes(payload[i:i + 4], "big"), int.from_bytes(payload[i + 4:i + 8], "big")
        i += 8
        if lk > _MAX_KEY_BYTES or lk + lp > n - i:
            raise MessageError("batch cut short (an entry longer than what is left)")
        try:
            k = payload[i:i + lk].decode()
        except UnicodeDecodeError:
            raise MessageError("batch entry's key is not UTF-8") from None
        out.append((k, payload[i + lk:i + lk + lp]))
        i += lk + lp
    return out
