"""The batch topics' binary encoding: one protobuf message per batch, one packed column per field.

A columnar topic (:attr:`roverbed.runlog.schema.Topic.columnar`: ``/rover/truth``,
``/rover/sensor``, ``/rover/fix``, ``/rover/estimate``, ``/rover/command``) is written with MCAP
schema encoding ``protobuf`` (its schema a ``FileDescriptorSet``, so Foxglove and the mcap tools
decode it and plot ``.x[3]`` by its path) and message encoding ``protobuf``. Its message, named
``roverbed.<topic's path>`` (``roverbed.rover.truth``), has the fields, in this order of numbers:

    1            t         double             the message's time, s
    2            rover     repeated sfixed32  the rovers' ids
    3, 4, …      <field>   repeated double    a float field (NaN: a rover without a value)
                           repeated float     a float field the declaration writes as float32
                                              (:attr:`~roverbed.runlog.schema.Topic.single`; read
                                              back as float64 of the float32 value)
                           repeated sfixed32  an int field (the values must fit in 32 bits)
                           repeated bool      a bool field
    after them   <field>_shape  repeated fixed32  for a field with axes after the rover axis
                           (``shape`` "M, 2"): their lengths; the field's values are row-major

so a packed field is its key, the varint byte count and the little-endian bytes of the column: the
columns are written from numpy without per-element Python, and read back the same way
(:func:`decode`, also checking every length against the buffer: a log is untrusted). The reader
takes the field numbers and types from the log's own schema, so a log written by another version
of the declaration reads as it was written.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from typing import Any

import numpy as np

from .schema import SchemaError, Topic

__all__ = ["message_name", "file_descriptor_set", "Layout", "encode", "encode_block", "decode", "decode_many",
           "ProtoError"]

_ELEMENT = {"float": np.dtype("<f8"), "float32": np.dtype("<f4"), "int": np.dtype("<i4"), "bool": np.dtype("u1"),
            "shape": np.dtype("<u4")}
_I32 = np.iinfo(np.int32)
_DOUBLE = struct.Struct("<d")
_FLOAT = _ELEMENT["float"]
# descriptor.proto's FieldDescriptorProto.Type numbers
_TYPE_DOUBLE, _TYPE_FLOAT, _TYPE_BOOL, _TYPE_FIXED32, _TYPE_SFIXED32 = 1, 2, 8, 7, 15
_KIND_OF_TYPE = {_TYPE_DOUBLE: "float", _TYPE_FLOAT: "float32", _TYPE_SFIXED32: "int", _TYPE_BOOL: "bool",
                 _TYPE_FIXED32: "shape"}
_TYPE_OF_KIND = {v: k for k, v in _KIND_OF_TYPE.items()}


class ProtoError(ValueError):
    """A protobuf message or schema that is not one roverbed writes."""


def message_name(tp: Topic) -> str:
    """The protobuf message's full name for topic ``tp``: ``roverbed.rover.truth``."""
    return "roverbed" + tp.name.replace("/", ".")


def _varint(n: int) -> bytes:
    v = _VARINTS.get(n)
    if v is not None:
        return v
    out = bytearray()
    m = n
    while m > 0x7F:
        out.append((m & 0x7F) | 0x80)
        m >>= 7
    out.append(m)
    if len(_VARINTS) < 4096:    # a run's columns have a few lengths: each encoded once
        _VARINTS[n] = bytes(out)
    return bytes(out)


_VARINTS = {n: bytes([n]) for n in range(0x80)}


def _key(number: int, wire: int) -> bytes:
    return _varint(number << 3 | wire)


class Layout:
    """A columnar message's fields: ``fields`` (number, name, kind, trailing dims or None), kind one
    of "float", "float32", "int", "bool", "shape"; ``of_name`` by name. From a topic's declaration
    (:meth:`of_topic`) or from a log's schema (:meth:`from_schema`)."""

    def __init__(self, name: str, fields: list[tuple[int, str, str, tuple[str, ...] | None]]):
        self.name = name
        self.fields = fields
        self.of_number = {f[0]: f for f in fields}
        self.of_name = {f[1]: f for f in fields}
        # the keys of the packed fields, ready to write
        self.key = {f[1]: _key(f[0], 2) for f in fields}

    @classmethod
    def of_topic(cls, tp: Topic) -> "Layout":
        fields = [(1, "t", "time", None), (2, "rover", "int", None)]
        shaped = []
        for f in tp.fields:
            dims = tuple(d.strip() for d in f.shape.split(",") if d.strip())
            fields.append((len(fields) + 1, f.name, "float32" if f.name in tp.single else f.dtype, dims))
            if dims:
                shaped.append(f.name)
        fields += [(len(fields) + 1 + k, f"{name}_shape", "shape", None) for k, name in enumerate(shaped)]
        return cls(message_name(tp), fields)

    @classmethod
    def from_schema(cls, name: str, data: bytes) -> "Layout":
        """The layout of message ``name`` in the serialized ``FileDescriptorSet`` ``data`` (a log's
        schema); :class:`ProtoError` if it is not one roverbed writes (a field of another type)."""
        from google.protobuf import descriptor_pb2
        from google.protobuf.message import DecodeError

        fds = descriptor_pb2.FileDescriptorSet()
        try:
            fds.ParseFromString(data)
        except (DecodeError, RecursionError, ValueError) as e:
            raise ProtoError(f"schema {name}: not a FileDescriptorSet ({e})") from None
        msg = None
        for fd in fds.file:
            for m in fd.message_type:
                if (f"{fd.package}.{m.name}" if fd.package else m.name) == name:
                    msg = m
        if msg is None:
            raise ProtoError(f"schema {name}: the FileDescriptorSet has no message {name}")
        fields = []
        for f in msg.field:
            if f.number == 1:
                if f.name != "t" or f.type != _TYPE_DOUBLE or f.label == f.LABEL_REPEATED:
                    raise ProtoError(f"schema {name}: field 1 must be `double t`")
                fields.append((1, "t", "time", None))
                continue
            kind = _KIND_OF_TYPE.get(f.type)
            if kind is None or f.label != f.LABEL_REPEATED:
                raise ProtoError(f"schema {name}: field {f.name!r} is not a repeated double, float, sfixed32, "
                                 "fixed32 or bool")
            fields.append((f.number, f.name, kind, None))
        if not any(f[0] == 1 for f in fields):
            raise ProtoError(f"schema {name}: no field 1 `double t`")
        return cls(name, fields)

    def descriptor(self):
        """This layout as a ``DescriptorProto`` (the protobuf library's)."""
        from google.protobuf import descriptor_pb2

        fdp = descriptor_pb2.FieldDescriptorProto
        msg = descriptor_pb2.DescriptorProto(name=self.name.rsplit(".", 1)[1])
        for number, name, kind, _ in self.fields:
            if kind == "time":
                msg.field.add(name=name, number=number, type=fdp.TYPE_DOUBLE, label=fdp.LABEL_OPTIONAL)
            else:
                msg.field.add(name=name, number=number, type=_TYPE_OF_KIND[kind], label=fdp.LABEL_REPEATED)
        return msg


def file_descriptor_set(tp: Topic) -> bytes:
    """The MCAP schema of topic ``tp``'s messages: a serialized ``FileDescriptorSet`` of one proto3
    file holding its message (:func:`message_name`)."""
    from google.protobuf import descriptor_pb2

    layout = Layout.of_topic(tp)
    package, _ = layout.name.rsplit(".", 1)
    fd = descriptor_pb2.FileDescriptorProto(name=layout.name.replace(".", "/") + ".proto", package=package,
                                            syntax="proto3")
    fd.message_type.append(layout.descriptor())
    return descriptor_pb2.FileDescriptorSet(file=[fd]).SerializeToString(deterministic=True)


def _column(tp: Topic, name: str, kind: str, value: Any) -> np.ndarray:
    """``value`` as the little-endian column of a field of ``kind`` (SchemaError if it is not)."""
    if kind in ("float", "float32"):
        dt = _ELEMENT[kind]
        if type(value) is np.ndarray and value.dtype == dt:
            return value
        try:
            return np.asarray(value, dtype=dt)
        except (TypeError, ValueError):
            raise SchemaError(f"topic {tp.name}: field '{name}' must be numbers") from None
    a = np.asarray(value)
    if kind == "bool":
        if a.dtype.kind != "b":
            raise SchemaError(f"topic {tp.name}: field '{name}' must be booleans, got {a.dtype}")
        return a.astype(_ELEMENT["bool"])
    if a.dtype.kind not in "iu" and a.size:
        raise SchemaError(f"topic {tp.name}: field '{name}' must be integers, got {a.dtype}")
    if a.size and (int(a.min()) < _I32.min or int(a.max()) > _I32.max):
        raise SchemaError(f"topic {tp.name}: field '{name}' has values beyond 32 bits")
    return a.astype(_ELEMENT["int"])


def encode(tp: Topic, layout: Layout, t: float, fields: Mapping[str, Any]) -> bytes:
    """One message of columnar topic ``tp`` (fields already checked against its declaration, the
    rover axis first): its protobuf bytes."""
    parts = [b"\x09", _DOUBLE.pack(t)]
    shapes = []
    for name, value in fields.items():
        number, _, kind, dims = layout.of_name[name]
        col = _column(tp, name, kind, value)
        if dims:
            if col.ndim != 1 + len(dims) or any(d.isdigit() and int(d) != n for d, n in zip(dims, col.shape[1:])):
                raise SchemaError(f"topic {tp.name}: field '{name}' must have shape (rovers, {', '.join(dims)}), "
                                  f"got {col.shape}")
            shapes.append((name, np.asarray(col.shape[1:], dtype=_ELEMENT["shape"])))
        elif col.ndim != 1:
            raise SchemaError(f"topic {tp.name}: field '{name}' must have one value per rover, got shape {col.shape}")
        raw = memoryview(np.ascontiguousarray(col)).cast("B")  # joined below: the one copy
        parts += [layout.key[name], _varint(raw.nbytes), raw]
    for name, dims in shapes:
        raw = dims.tobytes()
        parts += [layout.key[f"{name}_shape"], _varint(len(raw)), raw]
    return b"".join(parts)


def encode_block(tp: Topic, layout: Layout, t: np.ndarray, fields: Mapping[str, Any]) -> np.ndarray:
    """``W`` messages of columnar topic ``tp`` at once, each the bytes :func:`encode` gives for
    its row: ``t`` (W,) their times, ``fields`` (checked against the declaration, ``rover`` (R,)
    the same in every message, the others (W, R) — no field with axes after the rover's). Returns
    (W, L) bytes, a message a row: as they all have the same length, each field's key and
    length are written once for all rows and its columns copied in one slice."""
    t = np.ascontiguousarray(t, dtype=_FLOAT)
    w = t.shape[0]
    pieces = []   # (prefix, (W, n) bytes and None, or (W, R) values and their element type)
    for name, value in fields.items():
        number, _, kind, dims = layout.of_name[name]
        if dims:
            raise SchemaError(f"topic {tp.name}: field '{name}' has axes after the rover's: write it message by "
                              "message")
        if name == "rover":
            col = _column(tp, name, kind, value)
            raw = np.frombuffer(np.ascontiguousarray(col).tobytes(), dtype=np.uint8)
            pieces.append((layout.key[name] + _varint(raw.size), np.broadcast_to(raw, (w, raw.size)), None))
            continue
        if kind in ("float", "float32") and type(value) is np.ndarray and value.dtype.kind == "f":
            col = value     # converted as it is copied into place (the one pass over it)
        else:
            col = _column(tp, name, kind, value)
        if col.ndim != 2 or col.shape[0] != w:
            raise SchemaError(f"topic {tp.name}: field '{name}' must have shape ({w}, rovers), got {col.shape}")
        dt = _ELEMENT[kind]
        pieces.append((layout.key[name] + _varint(col.shape[1] * dt.itemsize), col, dt))
    size = 9 + sum(len(pre) + (col.shape[1] if dt is None else col.shape[1] * dt.itemsize) for pre, col, dt in pieces)
    out = np.empty((w, size), dtype=np.uint8)
    out[:, 0] = 0x09
    out[:, 1:9] = t.view(np.uint8).reshape(w, 8)
    at = 9
    for pre, col, dt in pieces:
        out[:, at:at + len(pre)] = np.frombuffer(pre, dtype=np.uint8)
        at += len(pre)
        if dt is None:   # bytes already (the ids)
            out[:, at:at + col.shape[1]] = col
            at += col.shape[1]
        else:            # the values cast into their place, little-endian, in one pass
            n = col.shape[1] * dt.itemsize
            out[:, at:at + n].view(dt)[...] = col
            at += n
    return out


def _read_varint(data: bytes, pos: int) -> tuple[int, int]:
    n = shift = 0
    for k in range(10):
        if pos >= len(data):
            raise ProtoError("cut short inside a varint")
        b = data[pos]
        pos += 1
        n |= (b & 0x7F) << shift
        if not b & 0x80:
            return n, pos
        shift += 7
    raise ProtoError("a varint longer than 10 bytes")


def decode(data: bytes, layout: Layout, tp: Topic | None) -> dict:
    """A columnar message back as ``{"t": float, "rover": [ids…], <field>: ndarray (R, …)}``, the
    fields in their number order; ``tp`` its topic's declaration (None: a topic not declared, its
    fields read as they are). :class:`ProtoError` says what is wrong with a message roverbed never
    writes: a length beyond the buffer, a column of the wrong size, a declared field of another
    type, a field not packed."""
    cols: dict[int, list[np.ndarray]] = {}
    t = None
    pos, end = 0, len(data)
    while pos < end:
        key, pos = _read_varint(data, pos)
        number, wire = key >> 3, key & 7
        f = layout.of_number.get(number)
        if wire == 2:
            size, pos = _read_varint(data, pos)
            if size > end - pos:
                raise ProtoError(f"field {number}: {size} bytes, beyond the message's end")
            if f is not None and f[2] != "time":
                dt = _ELEMENT[f[2]]
                if size % dt.itemsize:
                    raise ProtoError(f"field '{f[1]}': {size} bytes, not a whole number of values")
                col = np.frombuffer(data, dtype=dt, count=size // dt.itemsize, offset=pos)
                if f[2] == "bool" and col.size and col.max() > 1:
                    raise ProtoError(f"field '{f[1]}': a boolean that is not 0 or 1")
                cols.setdefault(number, []).append(col)
            elif f is not None:
                raise ProtoError("field 't' is not a double")
            pos += size
        elif wire == 1:
            if end - pos < 8:
                raise ProtoError(f"field {number}: cut short")
            if f is not None and f[2] == "time":
                t = float(np.frombuffer(data, dtype="<f8", count=1, offset=pos)[0])
            elif f is not None:
                raise ProtoError(f"field '{f[1]}' is not packed")
            pos += 8
        elif wire == 5:
            if f is not None:
                raise ProtoError(f"field '{f[1]}' is not packed")
            pos += 4
        elif wire == 0:
            if f is not None:
                raise ProtoError(f"field '{f[1]}' is not packed")
            _, pos = _read_varint(data, pos)
        else:
            raise ProtoError(f"field {number}: wire type {wire}, which roverbed does not write")
    if t is None or not math.isfinite(t):
        raise ProtoError("no finite time 't'")
    out: dict[str, Any] = {"t": t}
    rover_col = layout.of_name.get("rover")
    if rover_col is None or rover_col[0] not in cols:
        if tp is not None and tp.per_rover:
            raise ProtoError("no field 'rover'")
        r = None
    else:
        rover = _joined(cols.pop(rover_col[0])).astype(np.int64)
        out["rover"] = rover.tolist()
        r = rover.size
    shapes = {}
    for number, name, kind, _ in layout.fields:
        if kind == "shape" and number in cols:
            shapes[name[:-len("_shape")]] = tuple(int(n) for n in _joined(cols.pop(number)))
    for number, name, kind, _ in sorted(layout.fields):
        if number not in cols or name == "rover":
            continue
        col = _joined(cols[number])
        declared = None
        if tp is not None and name in tp.names:
            declared = tp.field(name)
            if declared.dtype != ("float" if kind == "float32" else kind):
                raise ProtoError(f"field '{name}': {kind} values, declared {declared.dtype}")
        dims = tuple(d.strip() for d in declared.shape.split(",") if d.strip()) if declared is not None else ()
        trailing = shapes.get(name, ())
        if dims and (len(trailing) != len(dims)
                     or any(d.isdigit() and int(d) != n for d, n in zip(dims, trailing))):
            raise ProtoError(f"field '{name}': its shape {trailing} is not ({', '.join(dims)})")
        if r is not None:
            if col.size != r * math.prod(trailing):
                raise ProtoError(f"field '{name}': {col.size} values for {r} rovers of shape {trailing}")
            col = col.reshape((r, *trailing))
        out[name] = col.astype(bool) if kind == "bool" else col.astype(np.int64 if kind == "int" else float)
    return out


_MANY_MAX_BYTES = 8192   # a larger message's own values cost more than reading it alone adds


def decode_many(datas: list[bytes], layout: Layout, tp: Topic | None) -> list[dict]:
    """:func:`decode` of each of ``datas`` (messages of one channel), the same dicts: the messages of
    one length whose every byte but the values' — the fields' keys and lengths, the rovers' ids and
    the shape fields — equals the first's of that length share its structure, which :func:`decode`
    checks on that first one, and are read as one array, each field's column cut from all of them at
    once (a time that is not finite, or a boolean not 0 or 1, sends its message back to
    :func:`decode`, which refuses it); any other message, and one of more than 8 KiB, is decoded
    alone."""
    out: list[dict | None] = [None] * len(datas)
    groups: dict[int, list[int]] = {}
    for i, d in enumerate(datas):
        groups.setdefault(len(d), []).append(i)
    for size, idx in groups.items():
        plan = _plan(datas[idx[0]], layout) if len(idx) > 2 and size <= _MANY_MAX_BYTES else None
        if plan is None:
            for i in idx:
                out[i] = decode(datas[i], layout, tp)
            continue
        template = decode(datas[idx[0]], layout, tp)   # the structure, checked
        fixed, t_at, values = plan
        rows = np.frombuffer(b"".join(datas[i] for i in idx), dtype=np.uint8).reshape(len(idx), size)
        ok = (rows[:, fixed] == rows[0, fixed]).all(axis=1)
        t = rows[:, t_at:t_at + 8].copy().view("<f8")[:, 0]
        ok &= np.isfinite(t)
        cols = {}
        for name, kind, at, n in values:
            raw = rows[:, at:at + n].copy().view(_ELEMENT[kind])
            if kind == "bool":
                ok &= (raw <= 1).all(axis=1)
            shape = np.shape(template[name])
            cols[name] = (raw.astype(bool) if kind == "bool" else raw.astype(np.int64 if kind == "int" else float)
                          ).reshape((len(idx), *shape))
        rover = template.get("rover")
        for k, i in enumerate(idx):
            if not ok[k]:
                out[i] = decode(datas[i], layout, tp)
                continue
            m = {"t": float(t[k])}
            if rover is not None:
                m["rover"] = rover
            for name in template:
                if name not in ("t", "rover"):
                    m[name] = cols[name][k]
            out[i] = m
    return out


def _plan(data: bytes, layout: Layout):
    """Where message ``data``'s values lie, for :func:`decode_many`: (the positions of every byte
    that must equal this message's in another of its structure, the time's position, (name, kind,
    position, bytes) of each value field), or None for a message whose structure it does not
    follow (a field in several pieces, a varint or a field it does not read, a malformed one: left
    to :func:`decode`)."""
    pos, end = 0, len(data)
    fixed = np.ones(end, dtype=bool)
    t_at, values, seen = None, [], set()
    try:
        while pos < end:
            key, pos = _read_varint(data, pos)
            number, wire = key >> 3, key & 7
            f = layout.of_number.get(number)
            if f is None or number in seen:
                return None
            seen.add(number)
            if wire == 1 and f[2] == "time":
                t_at = pos
                fixed[pos:pos + 8] = False
                pos += 8
            elif wire == 2 and f[2] != "time":
                n, pos = _read_varint(data, pos)
                if f[2] not in ("shape",) and f[1] != "rover":
                    values.append((f[1], f[2], pos, n))
                    fixed[pos:pos + n] = False
                pos += n
            else:
                return None
    except ProtoError:
        return None
    if t_at is None or pos != end:
        return None
    return np.flatnonzero(fixed), t_at, values


def _joined(chunks: list[np.ndarray]) -> np.ndarray:
    return chunks[0] if len(chunks) == 1 else np.concatenate(chunks)
