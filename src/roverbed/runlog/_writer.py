"""The run-log writer: messages checked against their topic's declaration, streamed into MCAP."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .._json import encode
from .._validate import InputError
from . import _proto
from .schema import SchemaError, Topic, topic

__all__ = ["RunLogWriter", "FORMAT_VERSION", "ENCODINGS", "COMPRESSIONS"]

FORMAT_VERSION = 3
"""3: the protobuf batch topics hold float32 columns (:attr:`roverbed.runlog.schema.Topic.single`)
and the Foxglove trails are one topic; 2: the batch topics may be protobuf (float64 columns); 1:
every topic JSON. All three read."""
_PROFILE = "roverbed"


ENCODINGS = ("protobuf", "json")
"""How the batch topics are written: "protobuf" (binary columns, :mod:`roverbed.runlog._proto`) or
"json" (as every other topic)."""
COMPRESSIONS = ("zstd", "lz4")
"""How the MCAP chunks are compressed: "zstd" (smaller) or "lz4" (several times faster, logs of
binary columns about 30 % larger: LZ4's acceleration 4, :data:`roverbed.runlog._mcap.LZ4_FAST_LEVEL`)."""


class RunLogWriter:
    """Stream messages into an MCAP file (compressed chunks). Use as a context manager, or call :meth:`close`.

    ``encoding``: the batch topics' (the columnar ones of the declaration: ``/rover/truth``,
    ``/rover/sensor``, ``/rover/fix``, ``/rover/estimate``, ``/rover/command``), one of
    :data:`ENCODINGS`; every other topic is JSON, for people to read. ``compression``: the chunks',
    one of :data:`COMPRESSIONS`; ``chunk_crc``: each chunk's CRC-32 (False: written as 0, "not
    computed", :class:`roverbed.runlog._mcap.McapWriter`).

    Every message is checked against its topic's declaration (:data:`roverbed.runlog.schema.TOPICS`):
    an unknown topic, a field that is not declared, a required field left out, or a per-rover field
    without one value per rover raises :class:`~roverbed.runlog.schema.SchemaError` naming the topic
    and the field, and nothing is written."""

    def __init__(self, path: str | Path, *, metadata: Mapping[str, str] | None = None, chunk_size: int = 256 * 1024,
                 encoding: str = "protobuf", compression: str = "zstd", chunk_crc: bool = True):
        from ._mcap import McapWriter

        if encoding not in ENCODINGS:
            raise ValueError(f"`encoding` must be one of {', '.join(ENCODINGS)}, got {encoding!r}")
        if compression not in COMPRESSIONS:
            raise ValueError(f"`compression` must be one of {', '.join(COMPRESSIONS)}, got {compression!r}")
        self.encoding = encoding

        self.path = Path(path)
        try:
            self._file = open(self.path, "wb")
        except OSError as e:
            raise InputError(f"{self.path}: cannot write run log ({e.strerror})") from None
        self._writer = McapWriter(self._file, chunk_size=chunk_size, compression=compression, lz4_fast=True,
                                  chunk_crc=chunk_crc)
        self._writer.start(profile=_PROFILE, library="roverbed")
        self._channels: dict[str, int] = {}
        self._layouts: dict[str, _proto.Layout] = {}  # the columnar topics written so far
        self._schemas: dict[tuple, int] = {}  # the Foxglove schemas: (name, encoding, data) -> id
        self._seq = 0
        self._closed = False
        meta = {"format_version": str(FORMAT_VERSION)}
        meta.update({str(k): str(v) for k, v in (metadata or {}).items()})
        self._writer.add_metadata("roverbed", meta)

    def write(self, topic_name: str | Topic, t: float, **fields: Any) -> None:
        """One message on a declared topic at time ``t`` (s): the topic's fields, the optional ones
        when the producer has them (and ``rover``, the ids, on a per-rover topic); values are
        numbers, strings, None or arrays."""
        if self._closed:
            raise ValueError("the run log is closed")
        tp = topic(topic_name)
        tp.check(fields)
        if tp.per_rover:
            _check_rover_axis(tp, fields)
        binary = tp.columnar and self.encoding == "protobuf"
        ch = self._channel(tp, binary)
        if binary:
            data = _proto.encode(tp, self._layouts[tp.name], float(t), fields)
        else:
            data = {"t": float(t)}
            data.update(fields)
            data = encode(data)
        self._add(ch, t, data)

    def encode_block(self, topic_name: str | Topic, t, **fields: Any) -> np.ndarray:
        """``W`` messages of a columnar topic, encoded (protobuf) but not written: ``t`` (W,) their
        times, ``rover`` (R,) the ids, every other field (W, R). Returns (W, L) bytes, each row the
        message :meth:`write` would write at that time with that row's values; write them with
        :meth:`write_encoded`."""
        if self._closed:
            raise ValueError("the run log is closed")
        tp = topic(topic_name)
        if not (tp.columnar and tp.per_rover and self.encoding == "protobuf"):
            raise ValueError(f"topic {tp.name}: only a per-rover columnar topic of a protobuf log is encoded in blocks")
        tp.check(fields)
        rover = fields["rover"]
        _check_rover_axis(tp, {k: (rover if k == "rover" else v[0]) for k, v in fields.items()})
        return _proto.encode_block(tp, self._layout(tp), t, fields)

    def write_encoded(self, topic_name: str | Topic, t: float, data) -> None:
        """One message of :meth:`encode_block` (a row of its bytes, kept as it is until its chunk is
        written: not to be changed) at time ``t`` (s)."""
        if self._closed:
            raise ValueError("the run log is closed")
        tp = topic(topic_name)
        self._add(self._channel(tp, True), t, data)

    def _layout(self, tp: Topic) -> _proto.Layout:
        lay = self._layouts.get(tp.name)
        if lay is None:
            lay = self._layouts[tp.name] = _proto.Layout.of_topic(tp)
        return lay

    def _channel(self, tp: Topic, binary: bool) -> int:
        """Topic ``tp``'s channel, registered (with its schema) the first time it is written."""
        ch = self._channels.get(tp.name)
        if ch is None:
            if binary:
                self._layout(tp)
                schema = self._writer.register_schema(_proto.message_name(tp), "protobuf",
                                                      _proto.file_descriptor_set(tp))
            else:
                schema = self._writer.register_schema(f"roverbed{tp.name.replace('/', '.')}", "jsonschema",
                                                      tp.json_schema().encode())
            ch = self._writer.register_channel(tp.name, "protobuf" if binary else "json", schema)
            self._channels[tp.name] = ch
        return ch

    def _add(self, ch: int, t: float, data) -> None:
        ns = max(int(round(float(t) * 1e9)), 0)
        self._seq += 1
        self._writer.add_message(ch, ns, data, ns, self._seq)

    def write_foxglove_raw(self, topic: str, t: float, data: bytes, schema: tuple | None = None) -> None:
        """One message of a Foxglove topic (:mod:`roverbed.runlog.foxglove`), already encoded
        (``data``), at time ``t`` (s): protobuf of the topic's Foxglove schema, or as ``schema``
        (name, schema encoding, schema data, message encoding) says (a message copied from another
        log: :func:`~roverbed.runlog.foxglove.foxglove_records`)."""
        if self._closed:
            raise ValueError("the run log is closed")
        key = topic if schema is None else (topic, schema)
        ch = self._channels.get(key)
        if ch is None:
            from .foxglove import schema_data, schema_of

            if schema is None:
                name = schema_of(topic)
                schema = (name, "protobuf", schema_data(name), "protobuf")
            sid = self._schemas.get(schema[:3])
            if sid is None:
                sid = self._schemas[schema[:3]] = self._writer.register_schema(*schema[:3])
            ch = self._channels[key] = self._writer.register_channel(topic, schema[3], sid)
        self._add(ch, t, data)

    def flush(self) -> None:
        """Close the chunk in progress and flush the file: everything so far survives a crash."""
        if not self._closed:
            self._writer.flush()

    def close(self) -> None:
        if not self._closed:
            self._writer.finish()
            self._file.close()
            self._closed = True

    def __enter__(self) -> "RunLogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _check_rover_axis(tp: Topic, fields: Mapping[str, Any]) -> None:
    """Every field of a per-rover message has the rover axis first, as long as ``rover``."""
    rover = fields["rover"]
    if np.ndim(rover) != 1:
        raise SchemaError(f"topic {tp.name}: field 'rover' must be a list of ids, got shape {np.shape(rover)}")
    n = len(rover)
    for k, v in fields.items():
        if isinstance(v, np.ndarray):
            count = v.shape[0] if v.ndim else None
        else:
            count = len(v) if isinstance(v, (list, tuple)) else None
        if count != n:
            raise SchemaError(f"topic {tp.name}: field '{k}' must have one value per rover ({n}), got "
                              f"{'a scalar' if count is None else f'{count} values'}")
