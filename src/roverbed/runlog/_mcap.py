"""The MCAP file writer of the run logs: the `mcap` package's ``Writer``, record for record, with the
messages' path written in a few lines of Python.

The `mcap` package's writer spends some 10 µs of Python on each message (a record object, six
small writes into a ``BytesIO``, a seek back for the length) and copies each chunk four times
(into its buffer, out of it, the compressed bytes into another buffer and out of that). Here a
message is one ``struct`` header and its bytes appended to the chunk's list, the chunk joined once,
compressed and written straight to the file, and a chunk's message indexes packed with numpy. The
file is the one ``mcap.writer.Writer`` writes for the same calls, byte for byte (the same records
in the same order, the same chunking, LZ4 and ZSTD as it calls them; ``tests/runlog/
test_runlog.py`` holds the two equal), and the rare records — header, schemas, channels,
metadata, the summary and the footer — are written by the package's own record classes. The run
logs' LZ4 is faster (``lz4_fast``: LZ4's acceleration 4 and independent blocks, still standard
LZ4 frames). Their chunks carry a CRC unless the scenario's ``[record] crc`` is false
(``chunk_crc`` False: 0, "not computed" in the MCAP specification): computing it is one more pass
over every byte of the messages, and no reader of the run logs validates it by default (neither
the `mcap` package's nor roverbed's; the package's validating readers skip a CRC of 0). The CRC is
zlib-ng's (the same CRC-32 as zlib's, with the processor's carry-less multiply: a 36-MB log's
chunks in about 2 ms against zlib's 11 ms).
"""

from __future__ import annotations

import struct
from collections import defaultdict

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Channel, ChunkIndex, DataEnd, Footer, Header, Metadata, MetadataIndex, Schema, Statistics,
                          SummaryOffset)
from mcap.writer import MCAP0_MAGIC
from zlib_ng.zlib_ng import crc32

__all__ = ["McapWriter", "LZ4_FAST_LEVEL"]

LZ4_FAST_LEVEL = -4
"""The LZ4 frames' level with ``lz4_fast``: LZ4's acceleration 4, blocks compressed independently
(faster than the package writer's LZ4 frames, a little larger)."""

_MESSAGE = struct.Struct("<BQHIQQ")   # opcode, record length, channel id, sequence, log time, publish time
_CHUNK = struct.Struct("<BQQQQI")     # opcode, record length, start, end, uncompressed size, its CRC
_INDEX = struct.Struct("<BQHI")       # opcode, record length, channel id, the entries' byte count


def _compressor(compression: str, lz4_fast: bool):
    if compression == "lz4":
        import lz4.frame

        if lz4_fast:
            return lambda raw: lz4.frame.compress(raw, compression_level=LZ4_FAST_LEVEL, block_linked=False)
        return lz4.frame.compress
    if compression == "zstd":
        import zstandard

        return zstandard.compress
    if compression == "":
        return None
    raise ValueError(f"compression {compression!r}: not lz4, zstd or none")


class McapWriter:
    """An MCAP file written to the binary stream ``stream`` in chunks of about ``chunk_size`` bytes,
    compressed ``compression`` ("lz4", "zstd" or "" for none), with every index and the summary
    (as ``mcap.writer.Writer`` with its defaults). The calls are that writer's: :meth:`start`,
    :meth:`register_schema`, :meth:`register_channel`, :meth:`add_metadata`, :meth:`add_message`,
    :meth:`flush`, :meth:`finish`. ``lz4_fast``: LZ4 chunks compressed faster (:data:`LZ4_FAST_LEVEL`;
    standard LZ4 frames, read as any); otherwise as that writer compresses them. ``chunk_crc``
    False: the chunks' CRC of their uncompressed records is written as 0, which the MCAP
    specification defines as "not computed" (readers validating CRCs skip such a chunk: the `mcap`
    package's, with ``validate_crcs=True``, as a test holds); otherwise computed, as that writer
    does."""

    def __init__(self, stream, *, chunk_size: int = 1024 * 1024, compression: str = "zstd", lz4_fast: bool = False,
                 chunk_crc: bool = True):
        self._f = stream
        self._chunk_crc = bool(chunk_crc)
        self._chunk_size = int(chunk_size)
        self._compression = compression
        self._compress = _compressor(compression, lz4_fast)
        self._rb = RecordBuilder()
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._stats = Statistics(attachment_count=0, channel_count=0, channel_message_counts=defaultdict(int),
                                 chunk_count=0, message_count=0, metadata_count=0, message_start_time=0,
                                 message_end_time=0, schema_count=0)
        self._counts = self._stats.channel_message_counts
        self._reset_chunk()

    def _reset_chunk(self) -> None:
        self._parts: list = []       # the chunk's records, bytes
        self._size = 0               # their length
        self._messages = 0
        self._index: dict[int, list[int]] = {}   # channel -> its messages' (log time, offset), flat
        self._c0 = self._c1 = 0      # the chunk's first and last log times

    def _write_records(self) -> None:
        self._f.write(self._rb.end())

    def start(self, profile: str = "", library: str = "") -> None:
        self._f.write(MCAP0_MAGIC)
        Header(profile, library).write(self._rb)
        self._write_records()

    def add_metadata(self, name: str, data: dict) -> None:
        self._write_records()
        offset = self._f.tell()
        self._stats.metadata_count += 1
        Metadata(name=name, metadata=data).write(self._rb)
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=self._rb.count, name=name))
        self._write_records()

    def _add_record(self, record) -> None:
        rb = RecordBuilder()
        record.write(rb)
        data = rb.end()
        self._parts.append(data)
        self._size += len(data)
        if self._size > self._chunk_size:
            self._finish_chunk()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        self._schemas[sid] = schema = Schema(id=sid, data=data, encoding=encoding, name=name)
        self._stats.schema_count += 1
        self._add_record(schema)
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        cid = len(self._channels) + 1
        self._channels[cid] = channel = Channel(id=cid, topic=topic, message_encoding=message_encoding,
                                                schema_id=schema_id, metadata={})
        self._stats.channel_count += 1
        self._add_record(channel)
        return cid

    def add_message(self, channel_id: int, log_time: int, data, publish_time: int, sequence: int = 0) -> None:
        """A message of ``data`` (bytes, or anything of the buffer protocol: a contiguous byte row)."""
        st = self._stats
        if st.message_count == 0:
            st.message_start_time = log_time
        elif log_time < st.message_start_time:
            st.message_start_time = log_time
        if log_time > st.message_end_time:
            st.message_end_time = log_time
        self._counts[channel_id] += 1
        st.message_count += 1
        if self._messages == 0:
            self._c0 = self._c1 = log_time
        else:
            self._c0 = min(self._c0, log_time)
            self._c1 = max(self._c1, log_time)
        n = len(data) if isinstance(data, bytes) else memoryview(data).nbytes
        idx = self._index.get(channel_id)
        if idx is None:
            idx = self._index[channel_id] = []
        idx += (log_time, self._size)
        self._messages += 1
        self._parts += (_MESSAGE.pack(Opcode.MESSAGE, 22 + n, channel_id, sequence, log_time, publish_time), data)
        self._size += 31 + n
        if self._size > self._chunk_size:
            self._finish_chunk()

    def _finish_chunk(self) -> None:
        if self._messages == 0:
            return
        self._stats.chunk_count += 1
        raw = b"".join(self._parts)
        packed = raw if self._compress is None else self._compress(raw)
        crc = crc32(raw) if self._chunk_crc else 0
        name = self._compression.encode()
        f = self._f
        self._write_records()
        start = f.tell()
        head = _CHUNK.pack(Opcode.CHUNK, 8 + 8 + 8 + 4 + 4 + len(name) + 8 + len(packed), self._c0, self._c1,
                           len(raw), crc) + struct.pack("<I", len(name)) + name + struct.pack("<Q", len(packed))
        f.write(head)
        f.write(packed)
        index = ChunkIndex(message_start_time=self._c0, message_end_time=self._c1, chunk_start_offset=start,
                           chunk_length=len(head) + len(packed), message_index_offsets={}, message_index_length=0,
                           compression=self._compression, compressed_size=len(packed), uncompressed_size=len(raw))
        at = start + len(head) + len(packed)
        pieces = []
        for cid, entries in self._index.items():
            index.message_index_offsets[cid] = at
            body = np.array(entries, dtype="<u8").tobytes()
            piece = _INDEX.pack(Opcode.MESSAGE_INDEX, 6 + len(body), cid, len(body)) + body
            pieces.append(piece)
            at += len(piece)
        index.message_index_length = at - (start + len(head) + len(packed))
        f.write(b"".join(pieces))
        self._chunk_indexes.append(index)
        self._reset_chunk()

    def flush(self) -> None:
        """Close the chunk in progress (if it holds a message) and flush the stream."""
        self._finish_chunk()
        self._write_records()
        self._f.flush()

    def finish(self) -> None:
        """The last chunk, the data's end, the summary and the footer (the stream left open)."""
        self._finish_chunk()
        DataEnd(0).write(self._rb)
        self._write_records()
        f = self._f
        summary_start = f.tell()
        sb = RecordBuilder()
        offsets = []

        def group(opcode, records) -> None:
            g0 = sb.count
            for r in records:
                r.write(sb)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + g0,
                                         group_length=sb.count - g0))

        group(Opcode.SCHEMA, self._schemas.values())
        group(Opcode.CHANNEL, self._channels.values())
        group(Opcode.STATISTICS, [self._stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, [])
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offset_start = summary_start + sb.count
        for o in offsets:
            o.write(sb)
        summary = sb.end()
        crc = crc32(summary)
        crc = crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, 0 if not summary else summary_start,
                                offset_start), crc)
        f.write(summary)
        Footer(summary_start=0 if not summary else summary_start, summary_offset_start=offset_start,
               summary_crc=crc).write(self._rb)
        self._write_records()
        f.write(MCAP0_MAGIC)
