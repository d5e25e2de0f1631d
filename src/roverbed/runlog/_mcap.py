"""A lean MCAP writer: the records roverbed's run logs hold, with a message costing one
``struct.pack`` and two list appends.

The ``mcap`` package's writer builds every record field by field into a ``BytesIO`` (a message:
seven calls, a seek back for its length, the data copied in and copied out again), which at
1000 rovers — megabytes of batch columns a simulated second — cost as much as the columns'
encoding. This one keeps a chunk as a list of byte strings, joined once when the chunk is full,
then compressed (LZ4 or ZSTD, as the ``mcap`` package compresses) and written with its message
indexes; at the end the summary: the schemas, the channels, the statistics, the chunk and
metadata indexes, their summary offsets and the footer. The chunks' and the summary's CRCs are
computed, the data section's is not (0, as the ``mcap`` package writes it by default: a CRC of
every byte of the file again, which no reader here checks). The file is byte for byte the one
the ``mcap`` package's writer makes of the same calls (MCAP version 0; the schemas and channels
inside the chunk before their first message, so a file cut short still reads up to its last whole
chunk): ``tests/runlog/test_mcap_writer.py`` holds it to that, and reads it back with that
package's seeking and streaming readers.
"""

from __future__ import annotations

import struct
import zlib
from array import array
from typing import BinaryIO

__all__ = ["McapWriter", "MAGIC"]

MAGIC = b"\x89MCAP0\r\n"
# opcodes
_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _MESSAGE_INDEX, _CHUNK_INDEX = 1, 2, 3, 4, 5, 6, 7, 8
_ATTACHMENT_INDEX, _STATISTICS, _METADATA, _METADATA_INDEX, _SUMMARY_OFFSET, _DATA_END = 0x0A, 0x0B, 0x0C, 0x0D, \
    0x0E, 0x0F
_MSG_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log time, publish time


def _str(s: str) -> bytes:
    b = s.encode()
    return struct.pack("<I", len(b)) + b


def _map(pairs: dict[str, str]) -> bytes:
    body = b"".join(_str(k) + _str(v) for k, v in pairs.items())
    return struct.pack("<I", len(body)) + body


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


class McapWriter:
    """Write an MCAP file into ``stream`` (binary, written from its current position, not closed
    here): :meth:`register_schema`, :meth:`register_channel`, :meth:`add_metadata`,
    :meth:`add_message`, :meth:`flush` (the chunk in progress written out), :meth:`finish`.
    ``compression`` "lz4" or "zstd"; a chunk is closed once it holds ``chunk_size`` bytes."""

    def __init__(self, stream: BinaryIO, *, chunk_size: int = 256 * 1024, compression: str = "zstd",
                 profile: str = "", library: str = ""):
        if compression == "lz4":
            import lz4.frame

            self._compress = lz4.frame.compress
        elif compression == "zstd":
            import zstandard

            self._compress = zstandard.compress
        else:
            raise ValueError(f"compression {compression!r}: lz4 or zstd")
        self._compression = compression
        self._f = stream
        self._chunk_size = chunk_size
        self._pos = 0
        self._schemas: dict[int, bytes] = {}   # id -> its record
        self._channels: dict[int, bytes] = {}
        self._counts: dict[int, int] = {}      # messages per channel, in the order of their first
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._n_messages = 0
        self._t_first = self._t_last = None
        self._reset_chunk()
        self._out(MAGIC + _record(_HEADER, _str(profile) + _str(library)))

    def _reset_chunk(self) -> None:
        self._parts: list[bytes] = []
        self._size = 0
        self._index: dict[int, array] = {}     # channel -> log time, offset, log time, offset, …
        self._c_first = self._c_last = None

    def _out(self, data: bytes) -> None:
        self._f.write(data)
        self._pos += len(data)

    def _in_chunk(self, rec: bytes) -> None:
        self._parts.append(rec)
        self._size += len(rec)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        rec = _record(_SCHEMA, struct.pack("<H", sid) + _str(name) + _str(encoding)
                      + struct.pack("<I", len(data)) + bytes(data))
        self._schemas[sid] = rec
        self._in_chunk(rec)
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        cid = len(self._channels) + 1
        rec = _record(_CHANNEL, struct.pack("<HH", cid, schema_id) + _str(topic) + _str(message_encoding)
                      + _map(metadata or {}))
        self._channels[cid] = rec
        self._in_chunk(rec)
        return cid

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record, outside the chunks (the chunk in progress is written first)."""
        self._finish_chunk()
        rec = _record(_METADATA, _str(name) + _map(data))
        self._metadata_indexes.append(_record(_METADATA_INDEX, struct.pack("<QQ", self._pos, len(rec)) + _str(name)))
        self._out(rec)

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        idx = self._index.get(channel_id)
        if idx is None:
            idx = self._index[channel_id] = array("Q")
        idx.append(log_time)
        idx.append(self._size)
        self._parts.append(_MSG_HEAD.pack(_MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time))
        self._parts.append(data)
        self._size += 31 + len(data)
        self._counts[channel_id] = self._counts.get(channel_id, 0) + 1
        if self._c_first is None:
            self._c_first = self._c_last = log_time
        else:
            self._c_first, self._c_last = min(self._c_first, log_time), max(self._c_last, log_time)
        if self._size > self._chunk_size:
            self._finish_chunk()

    def _finish_chunk(self) -> None:
        if self._c_first is None:              # no message yet: the schemas and channels wait for one
            return
        raw = b"".join(self._parts)
        packed = self._compress(raw)
        start = self._pos
        head = struct.pack("<BQQQQI", _CHUNK, 8 + 8 + 8 + 4 + 4 + len(self._compression) + 8 + len(packed),
                           self._c_first, self._c_last, len(raw), zlib.crc32(raw)) \
            + _str(self._compression) + struct.pack("<Q", len(packed))
        self._out(head)
        self._out(packed)
        chunk_length = self._pos - start
        offsets = []
        index_start = self._pos
        for cid, idx in self._index.items():
            body = idx.tobytes()
            offsets.append(struct.pack("<HQ", cid, self._pos))
            self._out(struct.pack("<BQHI", _MESSAGE_INDEX, 6 + len(body), cid, len(body)) + body)
        offsets = b"".join(offsets)
        self._chunk_indexes.append(_record(_CHUNK_INDEX, struct.pack("<QQQQI", self._c_first, self._c_last, start,
                                                                     chunk_length, len(offsets)) + offsets
                                           + struct.pack("<Q", self._pos - index_start) + _str(self._compression)
                                           + struct.pack("<QQ", len(packed), len(raw))))
        n = sum(len(idx) for idx in self._index.values()) // 2
        self._n_messages += n
        self._t_first = self._c_first if self._t_first is None else min(self._t_first, self._c_first)
        self._t_last = self._c_last if self._t_last is None else max(self._t_last, self._c_last)
        self._reset_chunk()

    def flush(self) -> None:
        """Write out the chunk in progress and flush the stream."""
        self._finish_chunk()
        self._f.flush()

    def finish(self) -> None:
        """The last chunk, the data section's end, the summary and the footer."""
        self._finish_chunk()
        self._out(_record(_DATA_END, struct.pack("<I", 0)))  # the data section's CRC: 0, not computed
        start = self._pos
        summary, offsets = [], []
        counts = b"".join(struct.pack("<HQ", c, n) for c, n in self._counts.items())
        stats = _record(_STATISTICS, struct.pack("<QHIIIIQQI", self._n_messages, len(self._schemas),
                                                 len(self._channels), 0, len(self._metadata_indexes),
                                                 len(self._chunk_indexes), self._t_first or 0, self._t_last or 0,
                                                 len(counts)) + counts)
        at = start
        for opcode, group in ((_SCHEMA, list(self._schemas.values())), (_CHANNEL, list(self._channels.values())),
                              (_STATISTICS, [stats]), (_CHUNK_INDEX, self._chunk_indexes), (_ATTACHMENT_INDEX, []),
                              (_METADATA_INDEX, self._metadata_indexes)):
            n = sum(len(r) for r in group)
            summary += group
            offsets.append(_record(_SUMMARY_OFFSET, struct.pack("<BQQ", opcode, at, n)))
            at += n
        data = b"".join(summary + offsets)
        footer = struct.pack("<BQQQ", _FOOTER, 20, start, at)
        crc = zlib.crc32(footer, zlib.crc32(data))
        self._f.write(data + footer + struct.pack("<I", crc) + MAGIC)
        self._f.flush()
