"""The run-log reader: a log read back, and its topics stacked into arrays by the declared names."""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._validate import InputError
from ..schema._convert import _short
from . import _proto
from .foxglove import FOXGLOVE_PREFIX as _FOXGLOVE
from .schema import TOPICS, Topic

__all__ = ["RunLog", "read_log"]


@dataclass
class RunLog:
    """A run log read back: ``messages[topic]`` is the list of decoded messages in log order
    (``{"t": s, "rover": [ids…], <field>: value, …}``; a batch topic written as protobuf has its
    fields as arrays, rover axis first, NaN for a missing value where JSON has ``null``);
    ``complete`` is False for a log cut short (a killed run)."""

    path: Path
    metadata: dict[str, str]
    messages: dict[str, list[dict]] = field(default_factory=dict)
    complete: bool = True

    @property
    def topics(self) -> list[str]:
        return sorted(self.messages)

    def table(self, topic: str | Topic, fields: list[str] | None = None) -> dict[str, np.ndarray]:
        """Stack a topic's messages: ``t`` (K,), ``rover`` (K, R) and each field (K, R, …).

        ``fields``: the fields wanted (default: all the first message has); on a declared topic
        each must be one of its declared fields (or ``rover``), else
        :class:`~roverbed.runlog.schema.SchemaError` names it. Messages must carry the same rovers
        (the case for every roverbed producer); missing values (``null``) become NaN.
        """
        name = topic.name if isinstance(topic, Topic) else topic
        declared = TOPICS.get(name)
        if declared is not None and fields is not None:
            for k in fields:
                if k != "rover":
                    declared.field(k)
        msgs = self.messages.get(name, [])
        if not msgs:
            raise InputError(f"{self.path}: no messages on {name}")
        if declared is not None and declared.per_rover and any(m["rover"] != msgs[0]["rover"] for m in msgs):
            raise InputError(f"{self.path}: topic {name}: its messages carry different rovers")
        keys = fields or [k for k in msgs[0] if k != "t"]
        out = {"t": np.array([m["t"] for m in msgs], dtype=float)}
        for k in keys:
            try:
                values = [_none_to_nan(m[k]) for m in msgs]
            except KeyError:
                raise InputError(f"{self.path}: topic {name}: field '{k}' is missing in some messages") from None
            try:
                out[k] = np.array(values, dtype=np.int64 if k == "rover" else float)
            except (TypeError, ValueError):
                try:
                    out[k] = np.array(values, dtype=object)
                except ValueError as e:
                    raise InputError(f"{self.path}: topic {name}: field '{k}' is ragged ({e})") from None
        return out


def _none_to_nan(v: Any) -> Any:
    if v is None:
        return math.nan
    if isinstance(v, list):
        return [_none_to_nan(x) for x in v]
    return v


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


_SCALAR = {"float": lambda v: v is None or _number(v), "int": lambda v: isinstance(v, int) and not isinstance(v, bool),
           "bool": lambda v: isinstance(v, bool), "str": lambda v: v is None or isinstance(v, str)}


def _shaped(v: Any, dims: list[str], ok) -> bool:
    """``v`` is an array of ``dims`` (a number: that length; a name: any length, the same across
    the array) of elements that satisfy ``ok``."""
    if not dims:
        return ok(v)
    if not isinstance(v, list) or (dims[0].isdigit() and len(v) != int(dims[0])):
        return False
    if len(dims) > 1 and v:
        first = v[0]
        if not isinstance(first, list) or any(not isinstance(x, list) or len(x) != len(first) for x in v):
            return False
    return all(_shaped(x, dims[1:], ok) for x in v)


def _refusal(m: Any, topic: str) -> str | None:
    """Why message ``m`` (decoded JSON) on ``topic`` is not one roverbed wrote, or None: a message
    is an object with a finite time ``t``; on a declared topic its declared fields have their
    declared type and shape (per rover: one value per id of ``rover``). Fields the declaration does
    not name (a log from an older roverbed) are not checked."""
    if not isinstance(m, dict):
        return "not a JSON object"
    t = m.get("t")
    if not _number(t) or not math.isfinite(t):
        return "no finite time 't'"
    tp = TOPICS.get(topic)
    if tp is None:
        return None
    dims0: list[str] = []
    if tp.per_rover:
        rover = m.get("rover")
        if not (isinstance(rover, list) and all(_SCALAR["int"](r) for r in rover)):
            return "field 'rover': expected a list of rover ids"
        dims0 = [str(len(rover))]
    for f in tp.fields:
        if f.name in m:
            dims = dims0 + [d.strip() for d in f.shape.split(",") if d.strip()]
            if not _shaped(m[f.name], dims, _SCALAR[f.dtype]):
                shape = ", ".join(dims)
                return f"field '{f.name}': expected {f.dtype} values{f' of shape ({shape})' if shape else ''}"
    return None


def read_log(path: str | Path) -> RunLog:
    """Read a run log, also one cut short by a crash (up to its last complete record), without its
    Foxglove topics (:mod:`roverbed.runlog.foxglove`: views of the other topics). A message
    that is not one roverbed writes (not JSON, no time, a declared field of the wrong type or
    shape, on a channel never declared) is refused: InputError naming the file, the topic and the
    message's place."""
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    path = Path(path)
    try:
        f = open(path, "rb")
    except FileNotFoundError:
        raise InputError(f"{path}: no such run log") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read run log ({e.strerror})") from None
    log = RunLog(path, {})
    topics: dict[int, str] = {}
    encodings: dict[int, tuple[str, int]] = {}  # channel: message encoding, schema id
    schemas: dict[int, Schema] = {}
    views: set[int] = set()  # the Foxglove topics' channels: views of the others, not read here
    raw: list[tuple[int, bytes]] = []
    with f:
        try:
            for rec in StreamReader(f, validate_crcs=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    topics[rec.id] = rec.topic
                    encodings[rec.id] = (rec.message_encoding, rec.schema_id)
                    if rec.topic.startswith(_FOXGLOVE):
                        views.add(rec.id)
                elif isinstance(rec, Message):
                    if rec.channel_id not in views:
                        raw.append((rec.channel_id, rec.data))
                elif isinstance(rec, Metadata) and rec.name == "roverbed":
                    log.metadata = dict(rec.metadata)
        except Exception:  # noqa: BLE001 — a file cut short may end inside any record, with any error
            log.complete = False
    if not log.metadata:
        raise InputError(f"{path}: not a roverbed run log (no roverbed metadata)")
    messages: dict[str, list[dict]] = defaultdict(list)
    layouts: dict[int, _proto.Layout] = {}  # the protobuf channels' message layouts, from their schemas
    binary: dict[int, list[int]] = defaultdict(list)  # each protobuf channel's messages, by number
    for n, (channel, data) in enumerate(raw):
        if channel not in topics:
            raise InputError(f"{path}: message {n}: on channel {channel}, which the log never declares")
        topic = topics[channel]
        encoding, schema_id = encodings[channel]
        if encoding == "protobuf" and channel not in layouts:
            schema = schemas.get(schema_id)
            if schema is None or schema.encoding != "protobuf":
                raise InputError(f"{path}: topic {_short(topic)}: protobuf messages without a protobuf schema")
            try:
                layouts[channel] = _proto.Layout.from_schema(schema.name, schema.data)
            except _proto.ProtoError as e:
                raise InputError(f"{path}: topic {_short(topic)}: {e}") from None
        if encoding == "protobuf":
            binary[channel].append(n)
    decoded: dict[int, dict] = {}   # the protobuf messages, each channel's read together
    for channel, numbers in binary.items():
        topic, layout = topics[channel], layouts[channel]
        try:
            decoded.update(zip(numbers, _proto.decode_many([raw[n][1] for n in numbers], layout, TOPICS.get(topic))))
        except _proto.ProtoError:
            for n in numbers:   # the first message refused, named
                try:
                    _proto.decode(raw[n][1], layout, TOPICS.get(topic))
                except _proto.ProtoError as e:
                    raise InputError(f"{path}: message {n} (topic {_short(topic)}): {e}") from None
            raise
    for n, (channel, data) in enumerate(raw):
        topic = topics[channel]
        encoding = encodings[channel][0]
        if encoding == "protobuf":
            messages[topic].append(decoded[n])
            continue
        if encoding != "json":
            raise InputError(f"{path}: topic {_short(topic)}: message encoding {_short(encoding)}, not json or "
                             "protobuf")
        try:
            m = json.loads(data)
        except (ValueError, RecursionError):  # not UTF-8, not JSON, nested beyond the parser
            m = _NOT_JSON
        why = "not JSON" if m is _NOT_JSON else _refusal(m, topic)
        if why is not None:
            raise InputError(f"{path}: message {n} (topic {_short(topic)}): {why}")
        messages[topic].append(m)
    log.messages = dict(messages)
    return log


_NOT_JSON = object()
