"""What recording costs: the lockstep simulator's CPU time recorded against unrecorded, for the
batch topics as protobuf columns (LZ4 chunks, the default; ZSTD chunks) and as JSON with ZSTD
chunks (the format before), and the logs' sizes. A recorded run takes the simulator's reference
path, so the unrecorded run it is set against is that path's too; the compiled path's unrecorded
time is printed beside it.

Fleets of bench_sim.py (time-stamped mode, collision avoidance off), runs interleaved (unrecorded,
protobuf, JSON, … so a loaded machine slows them alike), medians of ``--repeat``. Printed for each
size: the recorded/unrecorded CPU time ratios and the log sizes; with the parts of the recorded
run's time spent in the Foxglove view topics and in the contacts (tracking and their events: the
bench fleets' footprints overlap, 1000 rovers on a 0.2 m × 0.4 m grid), measured around their
calls; and the same with ``[record] every = N``.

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

from roverbed.runlog.foxglove import FoxgloveRecorder  # noqa: E402
from roverbed.sim import simulate  # noqa: E402
from roverbed.sim import lockstep  # noqa: E402

_spent = {"foxglove": 0.0, "contacts": 0.0}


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
lockstep.Simulation._record_contacts = _timed(lockstep.Simulation._record_contacts, "contacts")


def _recorded(sc, **record):
    return dataclasses.replace(sc, record=msgspec.structs.replace(sc.record, **record))


def run(sc, path, compiled: bool = False) -> tuple[float, dict, float]:
    """CPU s of one run, the parts spent in the Foxglove topics and the contacts, the log's MiB."""
    for k in _spent:
        _spent[k] = 0.0
    c = time.process_time()
    simulate(sc, path, compiled=compiled)
    cpu = time.process_time() - c
    size = path.stat().st_size / 2 ** 20 if path is not None else 0.0
    return cpu, dict(_spent), size


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=10.0, help="simulated s of each 1000-rover run (100 rovers: "
                    "4x as long)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--every", type=int, default=4, help="the decimation measured beside every window")
    a = ap.parse_args(argv)
    simulate(fleet(2, "timestamped", 1.0), None)       # compile the numba kernels first
    print("CPU time recorded / unrecorded (1 = free), interleaved runs, medians of", a.repeat)
    print(f"{'rovers':>6} {'s':>4} {'every':>5} {'encoding':>9} {'chunk':>5} {'ratio':>6} {'cost':>6} {'foxglove':>9} "
          f"{'contacts':>9} {'rest':>6} {'log MiB':>8}")
    for n, duration in ((100, 4 * a.duration), (1000, a.duration)):
        sc = fleet(n, "timestamped", duration)
        # (encoding, every, compression): the default, its chunks as ZSTD, JSON as before, decimated
        # a recorded run takes the reference path (compiled=False), so the cost is measured against
        # that path unrecorded; the compiled path unrecorded is timed beside it
        cases = [("none", 1, None), ("protobuf", 1, "lz4"), ("protobuf", 1, "zstd"), ("json", 1, "zstd"),
                 ("protobuf", a.every, "lz4"), ("compiled", 1, None)]
        rows = {c: [] for c in cases}
        with tempfile.TemporaryDirectory() as tmp:
            for _ in range(a.repeat):
                for case in cases:
                    name, every, comp = case
                    path = None if comp is None else Path(tmp) / f"{name}-{every}-{comp}.mcap"
                    s = sc if comp is None else _recorded(sc, encoding=name, every=every, compression=comp)
                    rows[case].append(run(s, path, compiled=name == "compiled"))
        base = float(np.median([r[0] for r in rows[cases[0]]]))
        for case in cases[1:-1]:
            name, every, comp = case
            cpu = [r[0] for r in rows[case]]
            ratio = float(np.median(cpu)) / base
            fox = float(np.median([r[1]["foxglove"] for r in rows[case]])) / base
            con = float(np.median([r[1]["contacts"] for r in rows[case]])) / base
            size = rows[case][-1][2]
            print(f"{n:>6} {duration:>4g} {every:>5} {name:>9} {comp:>5} {ratio:>6.2f} {100 * (ratio - 1):>5.0f}% "
                  f"{100 * fox:>8.0f}% {100 * con:>8.0f}% {100 * (ratio - 1 - fox - con):>5.0f}% {size:>8.1f}",
                  flush=True)
        fast = float(np.median([r[0] for r in rows[cases[-1]]]))
        print(f"{n:>6} rovers unrecorded: {base:.2f} CPU s for {duration:g} s ({duration / base:.1f}x real time) on "
              f"the reference path, {fast:.2f} CPU s ({duration / fast:.1f}x) compiled")
    print("cost: recorded minus unrecorded (both on the reference path), in % of the unrecorded time; foxglove, contacts: the parts of it "
          "spent in the Foxglove view topics and in the contacts; rest: the batch and other topics")
    print("target: recording at 1000 rovers costs <= 25 % of the unrecorded time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
