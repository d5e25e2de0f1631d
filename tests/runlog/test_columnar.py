"""The batch topics as protobuf columns: what is written reads back equal, the protobuf library
(an independent decoder and encoder) agrees with ours both ways, JSON logs still read, and a
message roverbed never writes is refused."""

import numpy as np
import pytest

from roverbed._validate import InputError
from roverbed.runlog import RunLogWriter, read_log
from roverbed.runlog import _proto
from roverbed.runlog.schema import TOPICS, SchemaError

COLUMNAR = [tp for tp in TOPICS.values() if tp.columnar]
IDS = np.array([3, 1, 1_000_000, 7])


def _value(rng, f, r: int):
    dims = [int(d) if d.isdigit() else 3 for d in (x.strip() for x in f.shape.split(",")) if d]
    shape = (r, *dims)
    if f.dtype == "int":
        return rng.integers(-2**31, 2**31, size=shape)
    if f.dtype == "bool":
        return rng.random(shape) < 0.5
    a = rng.normal(scale=1e3, size=shape)
    a[rng.random(shape) < 0.2] = np.nan            # rovers without a value
    return a


def _messages(tp, k: int = 5, seed: int = 0):
    """``k`` messages of topic ``tp`` with every field (the optional ones too): (t, fields)."""
    rng = np.random.default_rng(seed)
    return [(0.05 * i + 1e-7, {"rover": IDS, **{f.name: _value(rng, f, IDS.size) for f in tp.fields}})
            for i in range(k)]


def _written(tp, name: str, a, protobuf: bool = True) -> np.ndarray:
    """What a protobuf column holds of values ``a``: float32's rounding of them for a field the
    declaration writes single (Topic.single), the values as they are for any other."""
    a = np.asarray(a)
    return a.astype(np.float32).astype(float) if protobuf and name in tp.single else a


def _assert_fields_equal(got: dict, want: dict, tp, protobuf: bool = True) -> None:
    assert list(got["rover"]) == list(want["rover"])
    for f in tp.fields:
        np.testing.assert_array_equal(np.asarray(got[f.name], dtype=float),
                                      np.asarray(_written(tp, f.name, want[f.name], protobuf), dtype=float),
                                      err_msg=f"{tp.name}: {f.name}")


@pytest.mark.parametrize("encoding", ["protobuf", "json"])
@pytest.mark.parametrize("tp", COLUMNAR, ids=lambda tp: tp.name)
def test_every_batch_topic_reads_back_equal_to_the_arrays_written(tmp_path, tp, encoding):
    msgs = _messages(tp)
    with RunLogWriter(tmp_path / "a.mcap", encoding=encoding) as w:
        for t, fields in msgs:
            w.write(tp, t, **fields)
    log = read_log(tmp_path / "a.mcap")
    assert len(log.messages[tp.name]) == len(msgs)
    for m, (t, fields) in zip(log.messages[tp.name], msgs):
        assert m["t"] == t
        _assert_fields_equal(m, fields, tp, encoding == "protobuf")
    table = log.table(tp)
    for f in tp.fields:
        np.testing.assert_array_equal(table[f.name], np.stack([np.asarray(_written(tp, f.name, m[1][f.name],
                                                                                   encoding == "protobuf"),
                                                                          dtype=float) for m in msgs]))


def _library_class(tp):
    """The message class the protobuf library builds from the log's schema (our FileDescriptorSet)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(_proto.file_descriptor_set(tp))
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(_proto.message_name(tp)))


@pytest.mark.parametrize("tp", COLUMNAR, ids=lambda tp: tp.name)
def test_the_protobuf_library_decodes_our_messages_to_the_arrays_written(tmp_path, tp):
    cls = _library_class(tp)
    layout = _proto.Layout.of_topic(tp)
    for t, fields in _messages(tp, 2):
        msg = cls.FromString(_proto.encode(tp, layout, t, fields))
        assert msg.t == t and list(msg.rover) == IDS.tolist()
        for f in tp.fields:
            want = _written(tp, f.name, fields[f.name])
            np.testing.assert_array_equal(np.array(getattr(msg, f.name), dtype=want.dtype), want.ravel())
            if f.shape:
                assert list(getattr(msg, f"{f.name}_shape")) == list(want.shape[1:])


BLOCKABLE = [tp for tp in COLUMNAR if not any(f.shape for f in tp.fields)]


@pytest.mark.parametrize("tp", BLOCKABLE, ids=lambda tp: tp.name)
def test_a_block_of_messages_decodes_by_the_protobuf_library_to_each_rows_values(tmp_path, tp):
    # encode_block's rows: what the protobuf library reads from each is that window's row
    cls = _library_class(tp)
    msgs = _messages(tp, 4, seed=2)
    t = np.array([m[0] for m in msgs])
    block = {"rover": IDS, **{f.name: np.stack([m[1][f.name] for m in msgs]) for f in tp.fields}}
    with RunLogWriter(tmp_path / "a.mcap") as w:
        rows = w.encode_block(tp, t, **block)
        for ti, row in zip(t, rows):
            w.write_encoded(tp, ti, row)
    assert rows.shape[0] == 4
    for (ti, fields), row in zip(msgs, rows):
        msg = cls.FromString(row.tobytes())
        assert msg.t == ti and list(msg.rover) == IDS.tolist()
        for f in tp.fields:
            want = _written(tp, f.name, fields[f.name])
            np.testing.assert_array_equal(np.array(getattr(msg, f.name), dtype=want.dtype), want)
    log = read_log(tmp_path / "a.mcap")   # and our reader, from the log
    for m, (ti, fields) in zip(log.messages[tp.name], msgs):
        assert m["t"] == ti
        _assert_fields_equal(m, fields, tp)


def test_a_block_must_be_one_row_per_time_and_per_rover(tmp_path):
    tp = TOPICS["/rover/truth"]
    ok = {"time": np.zeros((2, 4)), "x": np.zeros((2, 4)), "y": np.zeros((2, 4)), "heading": np.zeros((2, 4))}
    with RunLogWriter(tmp_path / "a.mcap") as w:
        with pytest.raises(SchemaError, match=r"shape \(2, rovers\)"):
            w.encode_block(tp, np.zeros(2), rover=IDS, **{**ok, "x": np.zeros((3, 4))})
        with pytest.raises(SchemaError, match="one value per rover"):
            w.encode_block(tp, np.zeros(2), rover=IDS, **{**ok, "y": np.zeros((2, 3))})
    with RunLogWriter(tmp_path / "b.mcap", encoding="json") as w:
        with pytest.raises(ValueError, match="protobuf log"):
            w.encode_block(tp, np.zeros(2), rover=IDS, **ok)


@pytest.mark.parametrize("tp", COLUMNAR, ids=lambda tp: tp.name)
def test_we_decode_what_the_protobuf_library_encodes(tp):
    cls = _library_class(tp)
    layout = _proto.Layout.of_topic(tp)
    for t, fields in _messages(tp, 2, seed=1):
        msg = cls(t=t, rover=IDS.tolist())
        for f in tp.fields:
            a = np.asarray(fields[f.name])
            getattr(msg, f.name).extend(a.ravel().tolist())
            if f.shape:
                getattr(msg, f"{f.name}_shape").extend(a.shape[1:])
        got = _proto.decode(msg.SerializeToString(), layout, tp)
        assert got["t"] == t
        _assert_fields_equal(got, fields, tp)


def _same_decoded(a: dict, b: dict) -> bool:
    return list(a) == list(b) and all(
        (a[k] == b[k]) if k in ("t", "rover") else (a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k],
                                                                                                equal_nan=True))
        for k in a)


@pytest.mark.parametrize("tp", COLUMNAR, ids=lambda tp: tp.name)
def test_messages_read_together_equal_each_read_alone(tp):
    # decode_many against decode, message by message: runs of one structure (read together), other
    # rovers of the same count, a field left out (another length), other trailing shapes, a
    # message between them of another topic's layout
    layout = _proto.Layout.of_topic(tp)
    msgs = [_proto.encode(tp, layout, t, f) for t, f in _messages(tp, 6, seed=3)]
    t, other = _messages(tp, 1, seed=4)[0]
    msgs.append(_proto.encode(tp, layout, t, {**other, "rover": IDS[::-1]}))      # other ids, same length
    optional = [f.name for f in tp.fields if f.optional]
    if optional:
        msgs.append(_proto.encode(tp, layout, t, {k: v for k, v in other.items() if k != optional[0]}))
    shaped = [f for f in tp.fields if f.shape]
    if shaped:
        f = shaped[0]
        trailing = tuple(int(d) if d.strip().isdigit() else 5 for d in f.shape.split(","))
        msgs.append(_proto.encode(tp, layout, t, {**other, f.name: np.zeros((IDS.size, *trailing))}))
    msgs += [_proto.encode(tp, layout, tt, ff) for tt, ff in _messages(tp, 3, seed=5)]
    got = _proto.decode_many(msgs, layout, tp)
    want = [_proto.decode(m, layout, tp) for m in msgs]
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert _same_decoded(g, w)


def test_a_nan_time_among_messages_read_together_is_refused():
    tp = TOPICS["/rover/truth"]
    layout = _proto.Layout.of_topic(tp)
    msgs = [_proto.encode(tp, layout, t, f) for t, f in _messages(tp, 5, seed=6)]
    msgs[3] = _proto.encode(tp, layout, float("nan"), _messages(tp, 1, seed=7)[0][1])
    with pytest.raises(_proto.ProtoError, match="no finite time"):
        _proto.decode_many(msgs, layout, tp)


def test_a_boolean_not_0_or_1_among_messages_read_together_is_refused():
    # no declared topic has a boolean column yet: a layout of one, its messages built by hand
    import struct

    layout = _proto.Layout("roverbed.test.flags", [(1, "t", "time", None), (2, "rover", "int", None),
                                                   (3, "flag", "bool", None)])

    def msg(t, flags):
        ids = IDS.astype("<i4").tobytes()
        return (b"\x09" + struct.pack("<d", t) + layout.key["rover"] + _proto._varint(len(ids)) + ids
                + layout.key["flag"] + _proto._varint(len(flags)) + bytes(flags))

    msgs = [msg(0.1 * k, [k % 2, 1, 0, 1]) for k in range(5)]
    got = _proto.decode_many(msgs, layout, None)
    assert [g["flag"].tolist() for g in got] == [[bool(k % 2), True, False, True] for k in range(5)]
    msgs[2] = msg(0.2, [0, 2, 0, 1])
    with pytest.raises(_proto.ProtoError, match="not 0 or 1"):
        _proto.decode_many(msgs, layout, None)


def test_only_the_batch_topics_are_binary_the_rest_stays_json(tmp_path):
    from mcap.reader import make_reader

    with RunLogWriter(tmp_path / "a.mcap") as w:
        w.write("/rover/truth", 0.0, rover=[1], time=[0.0], x=[1.0], y=[2.0], heading=[0.0])
        w.write("/rover/contact", 0.0, event=["begin"], rover_a=[1], rover_b=[2], separation_m=[0.5],
                contact_distance_m=[0.7])
        w.write("/planner/error", 0.0, error="boom")
    with open(tmp_path / "a.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    enc = {ch.topic: (ch.message_encoding, summary.schemas[ch.schema_id].encoding) for ch in summary.channels.values()}
    assert enc == {"/rover/truth": ("protobuf", "protobuf"), "/rover/contact": ("json", "jsonschema"),
                   "/planner/error": ("json", "jsonschema")}


def test_writer_refuses_values_a_column_cannot_hold(tmp_path):
    from roverbed.runlog import SchemaError

    with RunLogWriter(tmp_path / "a.mcap") as w:
        with pytest.raises(SchemaError, match="status.*32 bits"):
            w.write("/rover/fix", 0.0, rover=[1], time=[0.0], x=[0.0], y=[0.0], z=[0.0], status=[2**40],
                    cov_xx_mm2=[1.0], cov_xy_mm2=[0.0], cov_yy_mm2=[1.0])
        with pytest.raises(SchemaError, match="status.*integers"):
            w.write("/rover/fix", 0.0, rover=[1], time=[0.0], x=[0.0], y=[0.0], z=[0.0], status=[1.5],
                    cov_xx_mm2=[1.0], cov_xy_mm2=[0.0], cov_yy_mm2=[1.0])
        with pytest.raises(SchemaError, match="sweep.*shape"):
            w.write("/rover/sensor", 0.0, rover=[1], time=[0.0], sweep=np.zeros((1, 3, 3)))


def _log_with(tmp_path, data: bytes, schema: bytes | None = None):
    """A log holding one /rover/truth message of bytes ``data`` (schema: ours, unless given)."""
    from mcap.writer import Writer

    path = tmp_path / "bad.mcap"
    tp = TOPICS["/rover/truth"]
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("roverbed", {"format_version": "2"})
        sid = w.register_schema(_proto.message_name(tp), "protobuf",
                                _proto.file_descriptor_set(tp) if schema is None else schema)
        ch = w.register_channel(tp.name, "protobuf", sid)
        w.add_message(ch, log_time=0, data=data, publish_time=0)
        w.finish()
    return path


def _truth_bytes(**over) -> bytes:
    tp = TOPICS["/rover/truth"]
    fields = {"rover": [1, 2], "time": [0.0, 0.1], "x": [1.0, 2.0], "y": [3.0, 4.0], "heading": [0.0, 1.0]}
    fields.update(over)
    return _proto.encode(tp, _proto.Layout.of_topic(tp), 0.5, fields)


@pytest.mark.parametrize("data, why", [
    (_truth_bytes()[:-3], "beyond the message's end"),
    (_truth_bytes()[:-1], "beyond the message's end"),
    (_truth_bytes(x=[1.0]), "'x': 1 values for 2 rovers"),
    (_truth_bytes()[9:], "no finite time"),
    (b"\x09" + np.float64(np.nan).tobytes(), "no finite time"),
    (_truth_bytes() + b"\x22\xff", "cut short inside a varint"),
    (_truth_bytes() + b"\x1e", "wire type 6"),
    (_truth_bytes() + b"\x22\x03abc", "not a whole number"),
    (b"\x09" + bytes(8) + b"\x21" + bytes(8), "'x' is not packed"),
    (b"\x09" + bytes(8) + b"\x12\x08" + bytes(8) + b"\x22\x04" + bytes(4), "'x': 4 bytes, not a whole number"),
], ids=["cut", "cut-by-one", "short-column", "no-time", "nan-time", "bad-varint", "wire-type", "ragged", "unpacked",
        "half-a-double"])
def test_reader_refuses_a_protobuf_message_roverbed_never_writes(tmp_path, data, why):
    with pytest.raises(InputError, match=rf"bad\.mcap: message 0 \(topic '/rover/truth'\): .*{why}"):
        read_log(_log_with(tmp_path, data))


def test_reader_refuses_a_protobuf_schema_that_is_not_ours(tmp_path):
    with pytest.raises(InputError, match="topic '/rover/truth': schema .*not a FileDescriptorSet"):
        read_log(_log_with(tmp_path, _truth_bytes(), schema=b"\xff\xff\xff"))
    from google.protobuf import descriptor_pb2

    fd = descriptor_pb2.FileDescriptorProto(name="x.proto", package="roverbed.rover", syntax="proto3")
    msg = fd.message_type.add(name="truth")
    msg.field.add(name="t", number=1, type=1, label=1)
    msg.field.add(name="x", number=4, type=9, label=3)   # repeated string: roverbed writes none
    with pytest.raises(InputError, match="field 'x' is not a repeated double"):
        read_log(_log_with(tmp_path, _truth_bytes(),
                           schema=descriptor_pb2.FileDescriptorSet(file=[fd]).SerializeToString()))


def test_a_field_of_another_type_than_declared_is_refused(tmp_path):
    from google.protobuf import descriptor_pb2

    fds = descriptor_pb2.FileDescriptorSet.FromString(_proto.file_descriptor_set(TOPICS["/rover/truth"]))
    for f in fds.file[0].message_type[0].field:
        if f.name == "x":
            f.type = 15          # sfixed32: an int column where a float is declared
    data = b"\x09" + bytes(8) + b"\x12\x04" + bytes(4) + b"\x22\x04" + bytes(4)
    with pytest.raises(InputError, match="field 'x': int values, declared float"):
        read_log(_log_with(tmp_path, data, schema=fds.SerializeToString()))


def test_a_log_from_another_declaration_reads_by_its_own_schema(tmp_path):
    """Field numbers come from the log's schema: a column this version does not declare reads as
    it is, under its name."""
    from google.protobuf import descriptor_pb2

    tp = TOPICS["/rover/truth"]
    fds = descriptor_pb2.FileDescriptorSet.FromString(_proto.file_descriptor_set(tp))
    fds.file[0].message_type[0].field.add(name="old_column", number=40, type=1, label=3)
    data = _truth_bytes() + _proto._key(40, 2) + b"\x10" + np.array([5.0, 6.0]).tobytes()
    m = read_log(_log_with(tmp_path, data, schema=fds.SerializeToString())).messages[tp.name][0]
    np.testing.assert_array_equal(m["old_column"], [5.0, 6.0])
    np.testing.assert_array_equal(m["x"], [1.0, 2.0])


def test_a_format_2_log_with_float64_columns_where_we_now_write_float32_reads_its_float64_values(tmp_path):
    # format 2 wrote every float column as double: such a log (its schema says so) reads to the bit
    import dataclasses

    tp = dataclasses.replace(TOPICS["/rover/truth"], single=())
    fields = {"rover": [1, 2], "time": [0.0, 0.1], "x": [1.0, 2.0], "y": [3.0, 4.0], "heading": [0.1, 1.0 / 3.0]}
    data = _proto.encode(tp, _proto.Layout.of_topic(tp), 0.5, fields)
    m = read_log(_log_with(tmp_path, data, schema=_proto.file_descriptor_set(tp))).messages[tp.name][0]
    assert m["heading"].tolist() == [0.1, 1.0 / 3.0]
    assert TOPICS["/rover/truth"].single == ("heading",)   # now float32: 1/3 would read 0.3333333432674408


def test_encoding_and_compression_must_be_known(tmp_path):
    with pytest.raises(ValueError, match="encoding"):
        RunLogWriter(tmp_path / "a.mcap", encoding="xml")
    with pytest.raises(ValueError, match="compression"):
        RunLogWriter(tmp_path / "a.mcap", compression="gzip")


@pytest.mark.parametrize("compression", ["lz4", "zstd"])
def test_chunks_are_compressed_as_asked_and_read_back(tmp_path, compression):
    from mcap.reader import make_reader

    tp = TOPICS["/rover/estimate"]
    msgs = _messages(tp, 50)
    with RunLogWriter(tmp_path / "a.mcap", compression=compression) as w:
        for t, fields in msgs:
            w.write(tp, t, **fields)
    with open(tmp_path / "a.mcap", "rb") as f:
        assert {c.compression for c in make_reader(f).get_summary().chunk_indexes} == {compression}
    got = read_log(tmp_path / "a.mcap").messages[tp.name]
    for m, (t, fields) in zip(got, msgs, strict=True):
        _assert_fields_equal(m, fields, tp)


def test_scenario_record_table_is_validated():
    from roverbed.sim import scenario_from_dict

    base = {"rover": [{"start": [4.0, 3.0, 0.0], "waypoints": [[7.0, 3.0]]}]}
    assert scenario_from_dict(base).record.every == 1
    assert scenario_from_dict(base).record.encoding == "protobuf"
    assert scenario_from_dict(base).record.compression == "lz4"
    for bad, match in (({"every": 0}, "record.every"), ({"every": 1.5}, "record.every"),
                       ({"encoding": "xml"}, "record.encoding"), ({"compression": "gzip"}, "record.compression"),
                       ({"evry": 2}, "evry")):
        with pytest.raises(InputError, match=match):
            scenario_from_dict({**base, "record": bad})


def test_varints_are_the_protobuf_librarys():
    from google.protobuf.internal import encoder

    for n in (0, 1, 127, 128, 300, 800, 16383, 16384, 2**21, 2**35, 2**63):
        assert _proto._varint(n) == encoder._VarintBytes(n) == _proto._varint(n), n   # twice: also from the cache
        assert _proto._read_varint(_proto._varint(n), 0) == (n, len(encoder._VarintBytes(n)))
