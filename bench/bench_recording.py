"""What recording costs: the lockstep simulator's CPU time recorded against unrecorded, for the
batch topics as protobuf columns (LZ4 chunks with their CRC, the default; without the CRC,
``[record] crc = false``; ZSTD chunks) and as JSON with ZSTD chunks (the format before), and the
logs' sizes. A recorded time-stamped run takes the compiled
path, as an unrecorded one does, so the cost is measured against the compiled path unrecorded;
the reference path's unrecorded time (against which recorded runs were measured while they took
that path) is printed beside it, and the recorded runs on the reference path too (``ref``).

Fleets of bench_sim.py (time-stamped mode, collision avoidance off); each recorded run is measured
against an unrecorded run of the same path made just before it (so that the load of other work on
the machine, which changes over seconds, slows the two alike), the figures the medians of those
pairs' ratios over ``--repeat`` rounds of every case (the unrecorded times: the medians of all the
unrecorded runs); beside them, the cost by the least CPU times (the least of a case's recorded
runs over the least of their unrecorded ones: the load of other work only adds time). Printed for
each size: the recorded/unrecorded CPU time ratios and the log sizes; with the parts of the
recorded run's time spent in the Foxglove view topics and in the contacts (tracking and their
events: the bench fleets' footprints overlap, 1000 rovers on a 0.2 m × 0.4 m grid), measured
around their calls, and the compiled kernel's time over its time unrecorded; the contacts'
searches (the other windows only check the candidate pairs); the default log's Foxglove view
split into putting its messages together and writing them (the writer's calls, the chunks they
close compressed and written: those hold the other topics' messages too); and the same with ``[record] every
= N``; and, for 1, 10 and 100 rovers, the recorded run's real-time factor beside the unrecorded
one's; and what the 1000-rover default log's messages hold (their count and bytes: the batch
topics, the Foxglove view, the rest).

Target (issue 15): recording at 1000 rovers costs <= 25 % of the unrecorded time.

    python bench/bench_recording.py [--duration S] [--repeat N] [--every N]
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")   # one core: no BLAS worker threads

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import msgspec
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_sim import fleet  # noqa: E402

from roverbed.avoidance.contacts import ContactTracker  # noqa: E402
from roverbed.runlog import RunLogWriter  # noqa: E402
from roverbed.runlog.foxglove import FoxgloveRecorder  # noqa: E402
from roverbed.sim import simulate  # noqa: E402
from roverbed.sim import _compiled, lockstep  # noqa: E402

_spent = {"foxglove": 0.0, "foxglove_write": 0.0, "contacts": 0.0, "kernel": 0.0, "searches": 0}


def _timed(f, what):
    def g(*a, **kw):
        c = time.process_time()
        try:
            return f(*a, **kw)
        finally:
            _spent[what] += time.process_time() - c
    return g


for _k in ("header", "poses", "plan", "close"):
    setattr(FoxgloveRecorder, _k, _timed(getattr(FoxgloveRecorder, _k), "foxglove"))
RunLogWriter.write_foxglove_raw = _timed(RunLogWriter.write_foxglove_raw, "foxglove_write")
for _k in ("_contact_events", "_block_contacts", "_write_contacts"):
    setattr(lockstep.Simulation, _k, _timed(getattr(lockstep.Simulation, _k), "contacts"))
_compiled.CompiledPeriod.run = _timed(_compiled.CompiledPeriod.run, "kernel")
_search = ContactTracker._search


def _counted(self, p):
    _spent["searches"] += 1
    return _search(self, p)


ContactTracker._search = _counted


def _recorded(sc, **record):
    return dataclasses.replace(sc, record=msgspec.structs.replace(sc.record, **record))


def run(sc, path, compiled: bool = True) -> tuple[float, dict, float]:
    """CPU s of one run, the parts spent in the Foxglove topics, the contacts and the compiled
    kernel (and the contacts' searches), the log's MiB."""
    for k in _spent:
        _spent[k] = 0
    c = time.process_time()
    simulate(sc, path, compiled=compiled)
    cpu = time.process_time() - c
    size = path.stat().st_size / 2 ** 20 if path is not None else 0.0
    return cpu, dict(_spent), size


def _message_bytes(path) -> str:
    """What the messages of the log ``path`` hold: their count and bytes, by kind of topic."""
    from mcap.reader import make_reader

    count, size = {}, {}
    with open(path, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages():
            kind = ("batch" if ch.topic in ("/rover/truth", "/rover/fix", "/rover/estimate", "/rover/command",
                                            "/rover/sensor") else "Foxglove" if ch.topic.startswith("/foxglove/")
                    else "other")
            count[kind] = count.get(kind, 0) + 1
            size[kind] = size.get(kind, 0) + len(m.data)
    parts = ", ".join(f"{k} {count[k]} messages {size[k] / 1e6:.1f} MB" for k in ("batch", "Foxglove", "other")
                      if k in count)
    return f"  1000 rovers, the default log's messages: {sum(count.values())}, {sum(size.values()) / 1e6:.1f} MB " \
           f"({parts}); file {path.stat().st_size / 1e6:.1f} MB"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=10.0, help="simulated s of each 1000-rover run (100 rovers: "
                    "4x as long)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--every", type=int, default=4, help="the decimation measured beside every window")
    a = ap.parse_args(argv)
    simulate(fleet(2, "timestamped", 1.0), None)       # compile the numba kernels first
    with tempfile.TemporaryDirectory() as tmp:
        simulate(fleet(2, "timestamped", 1.0), Path(tmp) / "warm.mcap")
    print("CPU time recorded / unrecorded (1 = free; both on the compiled path but 'ref'), each recorded run over "
          "the unrecorded run just before it, medians of", a.repeat)
    print(f"{'rovers':>6} {'s':>4} {'every':>5} {'encoding':>9} {'chunk':>5} {'ratio':>6} {'cost':>6} {'foxglove':>9} "
          f"{'contacts':>9} {'kernel':>7} {'rest':>6} {'least':>6} {'log MiB':>8}")
    for n, duration in ((100, 4 * a.duration), (1000, a.duration)):
        sc = fleet(n, "timestamped", duration)
        # (label, encoding, every, compression, compiled, crc): unrecorded, the default, its chunks
        # without their CRC, as ZSTD, JSON as before, decimated, the default on the reference path;
        # unrecorded on the reference path
        cases = [("none", None, 1, None, True, True), ("protobuf", "protobuf", 1, "lz4", True, True),
                 ("no crc", "protobuf", 1, "lz4", True, False),
                 ("protobuf", "protobuf", 1, "zstd", True, True), ("json", "json", 1, "zstd", True, True),
                 ("protobuf", "protobuf", a.every, "lz4", True, True), ("ref", "protobuf", 1, "lz4", False, True),
                 ("none-ref", None, 1, None, False, True)]
        rows = {c: [] for c in cases}     # each recorded run with the unrecorded run just before it
        with tempfile.TemporaryDirectory() as tmp:
            for _ in range(a.repeat):
                for case in cases[1:-1]:
                    label, enc, every, comp, compiled, crc = case
                    bare = cases[0] if compiled else cases[-1]
                    b = run(sc, None, compiled=compiled)
                    rows[bare].append(b)
                    path = Path(tmp) / f"{label}-{every}-{comp}.mcap"
                    rows[case].append((run(_recorded(sc, encoding=enc, every=every, compression=comp, crc=crc),
                                           path, compiled=compiled), b))
            bytes_line = _message_bytes(Path(tmp) / "protobuf-1-lz4.mcap") if n == 1000 else None
        base = float(np.median([r[0] for r in rows[cases[0]]]))
        ref_base = float(np.median([r[0] for r in rows[cases[-1]]]))
        for case in cases[1:-1]:
            label, enc, every, comp, compiled, _ = case
            pairs = rows[case]
            ratio = float(np.median([r[0] / b[0] for r, b in pairs]))
            fox = float(np.median([r[1]["foxglove"] / b[0] for r, b in pairs]))
            con = float(np.median([r[1]["contacts"] / b[0] for r, b in pairs]))
            ker = float(np.median([(r[1]["kernel"] - b[1]["kernel"]) / b[0] for r, b in pairs])) if compiled else 0.0
            least = min(r[0] for r, _ in pairs) / min(b[0] for _, b in pairs)
            size = pairs[-1][0][2]
            rest = ratio - 1 - fox - con - ker
            print(f"{n:>6} {duration:>4g} {every:>5} {label:>9} {comp:>5} {ratio:>6.2f} {100 * (ratio - 1):>5.0f}% "
                  f"{100 * fox:>8.0f}% {100 * con:>8.0f}% {100 * ker:>6.0f}% {100 * rest:>5.0f}% "
                  f"{100 * (least - 1):>5.0f}% {size:>8.1f}", flush=True)
        if bytes_line is not None:
            print(bytes_line)
        fox = [r[1] for r, _ in rows[cases[1]]]
        enc = 1e3 * float(np.median([f["foxglove"] - f["foxglove_write"] for f in fox]))
        wri = 1e3 * float(np.median([f["foxglove_write"] for f in fox]))
        print(f"{n:>6} rovers, the default log's Foxglove view: {enc:.1f} ms CPU putting its messages together, "
              f"{wri:.1f} ms writing them (and the chunks they close), medians")
        print(f"{n:>6} rovers, the default log's contacts: the rovers searched {rows[cases[1]][-1][0][1]['searches']} "
              f"times in {sc.duration_s * sc.sensor.rate_hz:.0f} windows (the candidate pairs checked in the others)")
        rec = float(np.median([r[0] for r, _ in rows[cases[1]]]))
        print(f"{n:>6} rovers unrecorded: {base:.2f} CPU s for {duration:g} s ({duration / base:.1f}x real time) "
              f"compiled, {ref_base:.2f} CPU s ({duration / ref_base:.1f}x) on the reference path; recorded "
              f"(protobuf, LZ4) {rec:.2f} CPU s ({duration / rec:.1f}x)")
    print("cost: recorded minus unrecorded, in % of the unrecorded time (ref: both on the reference path); foxglove, "
          "contacts: the parts of it spent in the Foxglove view topics and in the contacts; kernel: the compiled "
          "kernel's time recorded (in blocks, filling the record buffers) minus unrecorded; rest: the batch and "
          "other topics; least: the cost by the least CPU time of a case's recorded runs over the least of their "
          "unrecorded ones (other work only adds time)")
    print("\nsmall fleets, real-time factor (simulated s / CPU s), unrecorded | recorded (protobuf, LZ4), "
          "compiled path:")
    with tempfile.TemporaryDirectory() as tmp:
        for n, duration in ((1, 200.0), (10, 100.0), (100, 40.0)):
            sc = fleet(n, "timestamped", duration)
            un, re = [], []
            for _ in range(a.repeat):
                un.append(run(sc, None)[0])
                re.append(run(sc, Path(tmp) / "small.mcap")[0])
            print(f"{n:>6} rovers: {duration / np.median(un):8.0f}x | {duration / np.median(re):6.0f}x")
    print("target: recording at 1000 rovers costs <= 25 % of the unrecorded time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
