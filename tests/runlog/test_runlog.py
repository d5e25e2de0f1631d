import numpy as np
import pytest

from roverbed._validate import InputError
from roverbed.runlog import RunLogWriter, read_log


RUN = dict(name="test", description="", scenario="x = 1", seed=1, mode="thesis", duration_s=25.0,
           sensor_rate_hz=20.0, loop_period_s=0.2, law="ground_track", kv=4.8, tau_s=2.0, max_intercept_rad=0.785,
           vehicle="slip", designed_for_width_m=None, live=False, t0_epoch_s=None, fleet=None)


def _write(path, n=500, flush_every=50, **kw):
    rng = np.random.default_rng(0)
    truth = rng.normal(size=(n, 3, 2))
    with RunLogWriter(path, metadata={"scenario": "test"}, **kw) as w:
        w.write("/run", 0.0, **RUN)
        for k in range(n):
            w.write("/rover/truth", 0.05 * k, rover=[1, 2, 3], time=np.full(3, 0.05 * k), x=truth[k, :, 0],
                    y=truth[k, :, 1], heading=np.array([0.5, np.nan, -1.0]))
            if k % flush_every == flush_every - 1:
                w.flush()
    return truth


def test_round_trip(tmp_path):
    path = tmp_path / "run.mcap"
    truth = _write(path)
    log = read_log(path)
    assert log.complete and log.metadata["scenario"] == "test" and log.metadata["format_version"] == "3"
    assert log.topics == ["/rover/truth", "/run"]
    t = log.table("/rover/truth")
    np.testing.assert_array_equal(np.stack([t["x"], t["y"]], axis=-1), truth)
    np.testing.assert_allclose(t["t"], 0.05 * np.arange(500))
    np.testing.assert_array_equal(t["time"], np.repeat(t["t"][:, None], 3, axis=1))
    np.testing.assert_array_equal(t["rover"][0], [1, 2, 3])
    assert np.isnan(t["heading"][:, 1]).all() and t["heading"][0, 0] == 0.5
    assert log.messages["/run"][0]["scenario"] == "x = 1"


def test_mcap_library_reads_it_with_its_own_indexed_reader(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "run.mcap"
    _write(path, n=20)
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary().statistics.message_count == 21
        topics = {ch.topic for ch in reader.get_summary().channels.values()}
    assert topics == {"/run", "/rover/truth"}


@pytest.mark.parametrize("crc", [True, False])
def test_a_run_logs_chunk_crcs_are_zlibs_or_not_computed_and_the_validating_readers_read_every_message(tmp_path,
                                                                                                       crc):
    # each chunk's CRC is CRC-32 of its decompressed records (MCAP specification), or 0 with
    # chunk_crc=False ("not computed"); the mcap package's stream and indexed readers, validating
    # CRCs, read the whole log either way, as roverbed's reader does
    import zlib

    import lz4.frame
    from mcap.reader import make_reader
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader

    path = tmp_path / "run.mcap"
    truth = _write(path, compression="lz4", chunk_crc=crc)
    with open(path, "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) > 1
    for c in chunks:
        assert c.uncompressed_crc == (zlib.crc32(lz4.frame.decompress(c.data)) if crc else 0)
    with open(path, "rb") as f:
        assert sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages()) == 501
    with open(path, "rb") as f:
        assert sum(isinstance(r, Message) for r in StreamReader(f, validate_crcs=True).records) == 501
    t = read_log(path).table("/rover/truth")
    np.testing.assert_array_equal(np.stack([t["x"], t["y"]], axis=-1), truth)


@pytest.mark.parametrize("fraction", [0.3, 0.6, 0.95])
def test_truncated_log_reads_up_to_the_cut(tmp_path, fraction):
    path = tmp_path / "run.mcap"
    # long enough that the summary at the end (channel schemas, chunk index) is under 5 % of the file
    truth = _write(path, n=2000, flush_every=50)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * fraction)])
    log = read_log(cut)
    assert not log.complete
    t = log.table("/rover/truth")
    k = len(t["t"])
    assert 0 < k < 2000
    np.testing.assert_array_equal(np.stack([t["x"], t["y"]], axis=-1), truth[:k])  # what is read is right


def test_errors(tmp_path):
    with pytest.raises(InputError, match="no such run log"):
        read_log(tmp_path / "none.mcap")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(InputError, match="not a roverbed run log"):
        read_log(bad)


def test_public_names_are_pinned():
    import roverbed.runlog as runlog

    assert sorted(runlog.__all__) == sorted(["RunLogWriter", "RunLog", "read_log", "FORMAT_VERSION", "SchemaError",
                                             "Topic", "TOPICS", "schema"])
    assert all(hasattr(runlog, n) for n in runlog.__all__)


def test_an_optional_field_may_be_written_or_left_out_but_nothing_undeclared(tmp_path):
    from roverbed.runlog import SchemaError
    from roverbed.runlog.schema import TRUTH

    assert "z" in TRUTH.names and "z" not in TRUTH.keys and "z" in TRUTH.allowed
    path = tmp_path / "z.mcap"
    with RunLogWriter(path, metadata={"scenario": "z"}) as w:
        w.write("/rover/truth", 0.0, rover=[1], time=[0.0], x=[1.0], y=[2.0], heading=[0.0])          # planar
        w.write("/rover/truth", 0.1, rover=[1], time=[0.1], x=[1.0], y=[2.0], heading=[0.0], z=[1.5])  # airborne
        with pytest.raises(SchemaError, match="field 'zz' is not declared"):
            w.write("/rover/truth", 0.2, rover=[1], time=[0.2], x=[1.0], y=[2.0], heading=[0.0], zz=[1.5])
        with pytest.raises(SchemaError, match="field 'heading' is missing"):
            w.write("/rover/truth", 0.2, rover=[1], time=[0.2], x=[1.0], y=[2.0], z=[1.5])
        with pytest.raises(SchemaError, match="field 'z' must have one value per rover"):
            w.write("/rover/truth", 0.2, rover=[1], time=[0.2], x=[1.0], y=[2.0], heading=[0.0], z=[1.5, 2.0])
    msgs = read_log(path).messages["/rover/truth"]
    assert "z" not in msgs[0] and msgs[1]["z"] == [1.5]
    schema = __import__("json").loads(TRUTH.json_schema())
    assert "z" in schema["properties"] and "z" not in schema["required"] and "heading" in schema["required"]


@pytest.mark.parametrize("compression", ["lz4", "zstd", ""])
def test_our_mcap_writer_writes_the_file_the_mcap_packages_writer_writes_for_the_same_calls(tmp_path, compression):
    # schemas and channels amid messages, chunks closed by size and by flushes, a message as a numpy
    # row: the two files equal byte for byte, and the package's reader validates every CRC
    import io

    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    from roverbed.runlog._mcap import McapWriter

    files = []
    for which in ("package", "ours"):
        rng = np.random.default_rng(2)
        f = io.BytesIO()
        if which == "package":
            w = Writer(f, chunk_size=3000, compression=CompressionType[(compression or "none").upper()])
        else:
            w = McapWriter(f, chunk_size=3000, compression=compression)
        w.start(profile="roverbed", library="roverbed")
        w.add_metadata("roverbed", {"format_version": "3", "scenario": "x"})
        s1 = w.register_schema("a", "jsonschema", b"{}")
        c1 = w.register_channel("/a", "json", s1)
        rows = np.random.default_rng(7).integers(0, 255, (40, 300), dtype=np.uint8)
        for k in range(120):
            if k == 30:
                s2 = w.register_schema("b", "protobuf", b"\x01\x02")
                c2 = w.register_channel("/b", "protobuf", s2)
            if k % 45 == 44:
                w.flush()
            t = int(1e9 * (0.05 * k + rng.uniform(0, 0.01)))
            if k >= 30 and k % 3 == 0:
                w.add_message(c2, t, rows[k % 40] if which == "ours" else rows[k % 40].tobytes(), t, k + 1)
            else:
                w.add_message(c1, t, b'{"t": %d}' % k * int(rng.integers(1, 9)), t, k + 1)
        w.finish()
        files.append(f.getvalue())
    assert files[0] == files[1]
    msgs = list(make_reader(io.BytesIO(files[1]), validate_crcs=True).iter_messages())
    assert len(msgs) == 120
