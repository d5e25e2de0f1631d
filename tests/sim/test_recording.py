"""Recording a simulated run: the batch topics' encodings hold the same run, and decimation keeps
every N-th window."""

import dataclasses

import msgspec
import numpy as np
import pytest

from roverbed.analysis.metrics import run_metrics
from roverbed.runlog import read_log
from roverbed.runlog.schema import TOPICS
from roverbed.sim import scenario_from_dict, simulate

BATCH = ("/rover/truth", "/rover/fix", "/rover/estimate", "/rover/command", "/rover/sensor")


def _pair(mode: str, **record):
    """Two rovers meeting a leg's corner, 6 s, sensor samples recorded."""
    return scenario_from_dict({
        "duration_s": 6.0, "seed": 3, "estimator": {"mode": mode}, "record_sensor": True, "record": record,
        "controller": {"design_width_m": 150 / 257, "design_poles": [-1.5, -1.5], "acceptance_radius_m": 0.05},
        "rover": [{"start": [2.0, 3.0, 20.0], "waypoints": [[4.0, 3.0], [4.0, 4.0]]},
                  {"start": [2.0, 6.0, -15.0], "waypoints": [[4.5, 6.0]]}]})


def _with(sc, **record):
    return dataclasses.replace(sc, record=msgspec.structs.replace(sc.record, **record))


@pytest.mark.parametrize("mode", ["timestamped", "thesis"])
def test_json_and_protobuf_logs_hold_the_same_run_within_the_json_rounding(tmp_path, mode):
    sc = _pair(mode)
    simulate(sc, tmp_path / "pb.mcap")
    simulate(_with(sc, encoding="json"), tmp_path / "json.mcap")
    pb, js = read_log(tmp_path / "pb.mcap"), read_log(tmp_path / "json.mcap")
    for topic in BATCH:
        a, b = pb.table(topic), js.table(topic)
        assert a.keys() == b.keys()
        single = TOPICS[topic].single
        for k in a:
            # JSON: rounded to 1e-6 of the unit (half of it either way); protobuf: as computed, or
            # float32's rounding of it (half an ulp of float32, 2^-24 of the value) for a single field
            atol = 5e-7 + 1e-12 + (np.nan_to_num(np.abs(b[k])) * 2.0 ** -24 if k in single else 0.0)
            assert np.array_equal(np.isnan(a[k]), np.isnan(b[k])), f"{topic} {k}"
            assert (np.nan_to_num(np.abs(a[k] - b[k])) <= atol).all(), f"{topic} {k}"
            if topic != "/rover/sensor" and k not in ("t", "rover", "status", "target", "done") + single:
                assert np.nanmax(np.abs(np.round(a[k], 6) - b[k])) < 1e-12, f"{topic} {k}: not rounded to 1e-6"
            if k in single:
                np.testing.assert_array_equal(a[k], a[k].astype(np.float32).astype(float), err_msg=f"{topic} {k}")
    ma, mb = run_metrics(pb), run_metrics(js)
    assert ma["rovers"].keys() == mb["rovers"].keys() == {"1", "2"}
    for rid in ma["rovers"]:
        for k, v in ma["rovers"][rid].items():
            # positions differ by the rounding (< 1e-6 m); times are the samples' (rounded to 1 µs)
            assert v == pytest.approx(mb["rovers"][rid][k], abs=2e-6, nan_ok=True), (rid, k)
    assert "record_every" not in ma


@pytest.mark.parametrize("mode", ["timestamped", "thesis"])
def test_decimation_keeps_every_nth_window(tmp_path, mode):
    sc = _pair(mode)
    simulate(sc, tmp_path / "all.mcap")
    simulate(_with(sc, every=4), tmp_path / "dec.mcap")
    full, dec = read_log(tmp_path / "all.mcap"), read_log(tmp_path / "dec.mcap")
    windows = full.table("/rover/fix")["t"]                 # one fix message per window, from t = 0
    kept = windows[::4]
    for topic in ("/rover/truth", "/rover/fix", "/rover/sensor"):
        a, b = full.table(topic), dec.table(topic)
        first = 1 if topic == "/rover/truth" else 0          # the truth's start pose at t = 0, then each window's
        idx = np.concatenate([np.arange(first), first + 4 * np.arange((len(a["t"]) - first + 3) // 4)])
        np.testing.assert_array_equal(b["t"], a["t"][idx])
        for k in a:
            np.testing.assert_array_equal(b[k], a[k][idx], err_msg=f"{topic} {k}")
    np.testing.assert_array_equal(dec.table("/rover/fix")["t"], kept)
    # estimate and command: at each kept window, each rover's latest control pass since the last one
    a, b = full.table("/rover/command"), dec.table("/rover/command")
    assert set(b["t"]) <= set(kept)
    since = -np.inf
    for j, t in enumerate(b["t"]):
        for r in range(2):
            ran = np.flatnonzero((a["t"] > since) & (a["t"] <= t) & np.isfinite(a["time"][:, r]))
            if ran.size:
                assert b["time"][j, r] == a["time"][ran[-1], r]
                assert b["cross_track"][j, r] == a["cross_track"][ran[-1], r]
            else:                                            # its loop did not run since the last message
                assert np.isnan(b["time"][j, r]) and np.isnan(b["v"][j, r])
        since = t
    assert len(b["t"]) >= len(a["t"]) // 4 - 1
    assert dec.messages["/run"][0]["record_every"] == 4 and "record_every" not in full.messages["/run"][0]
    assert run_metrics(dec)["record_every"] == 4


def test_decimated_runs_are_deterministic_and_contacts_still_every_window(tmp_path):
    sc = scenario_from_dict({
        "duration_s": 4.0, "seed": 2, "avoidance": {"enabled": False}, "record": {"every": 5},
        "rover": [{"start": [4.0, 3.0, 0.0], "waypoints": [[6.0, 3.0]]},
                  {"start": [5.0, 3.05, 180.0], "waypoints": [[3.0, 3.05]]}]})
    simulate(sc, tmp_path / "a.mcap")
    simulate(sc, tmp_path / "b.mcap")
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()
    full = read_log(simulate(_with(sc, every=1), tmp_path / "c.mcap").log_path)
    dec = read_log(tmp_path / "a.mcap")
    assert dec.messages["/rover/contact"] == full.messages["/rover/contact"] != []


def test_record_crc_writes_each_chunks_crc_and_false_writes_zero_with_the_same_messages(tmp_path):
    # [record] crc: the chunks' CRC-32 by default, 0 ("not computed") when false; the messages alike
    from mcap.reader import make_reader
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    sc = _pair("timestamped")
    simulate(sc, tmp_path / "crc.mcap")
    simulate(_with(sc, crc=False), tmp_path / "nocrc.mcap")
    crcs = {}
    for name in ("crc", "nocrc"):
        with open(tmp_path / f"{name}.mcap", "rb") as f:
            crcs[name] = [r.uncompressed_crc for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert crcs["crc"] and all(crcs["crc"]) and crcs["nocrc"] == [0] * len(crcs["crc"])
    msgs = {}
    for name in ("crc", "nocrc"):
        with open(tmp_path / f"{name}.mcap", "rb") as f:
            msgs[name] = [(c.topic, m.log_time, m.data)
                          for _, c, m in make_reader(f, validate_crcs=True).iter_messages()]
    assert msgs["crc"] == msgs["nocrc"]
