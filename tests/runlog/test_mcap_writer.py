"""roverbed's MCAP writer (runlog/_mcap.py) against the mcap package's: the same calls make the
same file, byte for byte (the package's writer with its defaults: chunk and summary CRCs, none of
the data section), and the package's seeking and streaming readers read back every message
written (the streaming one checking the chunks' CRCs)."""

import io

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from roverbed.runlog._mcap import McapWriter


def calls(w, seed=1, n=400):
    """A run's kinds of calls: schemas and channels before and after messages, metadata, a flush
    midway, messages of 0 to 9000 bytes (several per chunk, some beyond a chunk), one out of time
    order. Returns what was written: (channel, log time, data, sequence)."""
    rng = np.random.default_rng(seed)
    s1 = w.register_schema("roverbed.rover.truth", "protobuf", rng.bytes(300))
    c1 = w.register_channel("/rover/truth", "protobuf", s1)
    w.add_metadata("roverbed", {"format_version": "2", "scenario": "x"})
    s2 = w.register_schema("roverbed.run", "jsonschema", b'{"type": "object"}')
    c2 = w.register_channel("/run", "json", s2)
    out = []
    for k in range(n):
        if k == 50:
            s3 = w.register_schema("foxglove.FrameTransforms", "protobuf", rng.bytes(1000))
            c3 = w.register_channel("/foxglove/tf", "protobuf", s3)
        ch = c2 if k % 3 == 0 else (c3 if k >= 50 and k % 5 == 0 else c1)
        data = rng.bytes(int(rng.integers(0, 9000)))
        w.add_message(ch, log_time=10_000 * k, data=data, publish_time=10_000 * k, sequence=k + 1)
        out.append((ch, 10_000 * k, data, k + 1))
        if k == 200:
            w.flush()
    w.add_message(c2, log_time=5, data=b"late", publish_time=5, sequence=n + 1)
    out.append((c2, 5, b"late", n + 1))
    return out


@pytest.mark.parametrize("compression", ["lz4", "zstd"])
def test_the_file_is_the_mcap_packages_of_the_same_calls_byte_for_byte(compression):
    theirs = io.BytesIO()
    w = Writer(theirs, chunk_size=64 * 1024, compression=CompressionType[compression.upper()])
    w.start(profile="roverbed", library="roverbed")
    calls(w)
    w.finish()
    ours = io.BytesIO()
    w = McapWriter(ours, chunk_size=64 * 1024, compression=compression, profile="roverbed", library="roverbed")
    calls(w)
    w.finish()
    assert len(ours.getvalue()) > 1_000_000 and ours.getvalue() == theirs.getvalue()


@pytest.mark.parametrize("compression", ["lz4", "zstd"])
def test_the_mcap_packages_readers_read_back_every_message_written(compression):
    buf = io.BytesIO()
    w = McapWriter(buf, chunk_size=32 * 1024, compression=compression)
    written = calls(w, seed=4)
    w.finish()
    reader = make_reader(io.BytesIO(buf.getvalue()))
    got = [(c.id, m.log_time, m.data, m.sequence) for _, c, m in reader.iter_messages(log_time_order=False)]
    assert sorted(got, key=lambda m: m[3]) == written
    summary = reader.get_summary()
    assert summary.statistics.message_count == len(written) and summary.statistics.chunk_count > 10
    assert {c.topic for c in summary.channels.values()} == {"/rover/truth", "/run", "/foxglove/tf"}
    assert reader.get_header().profile == "" and list(reader.iter_metadata())[0].metadata["scenario"] == "x"
    streamed = [r for r in StreamReader(io.BytesIO(buf.getvalue()), validate_crcs=True).records
                if type(r).__name__ == "Message"]
    assert [(m.channel_id, m.log_time, m.data, m.sequence) for m in streamed] == written
