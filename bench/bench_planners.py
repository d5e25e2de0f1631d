"""Planners at the base, in the lockstep simulator: how well the example coordination laws do,
over seeds (each a different draw of the room's errors, the receivers' noise, the vehicles'
disturbances and the sensor phases).

* Time-coordinated rendezvous (``rendezvous_timed``: the thesis's rendezvous paths, roverbed
  configuration, speeds scheduled by ``TimedRendezvous``) against the thesis's own rendezvous in
  both configurations: arrival spread (target ≤ 0.05 s; the thesis configuration's is 0.68 s
  at seed 1) and miss distance; and the four-rover version.
* Leader–follower formation (``formation_leader``): followers' slot error RMS and largest, from
  the true poses, while the leader drives (after its first 10 s).
* Consensus gathering (``consensus_meet``): the party's spread at the end (largest distance from
  the centroid) and when it gathered.
* The moved waypoint (``octagon_moved``): closure to the moved point.

    python bench/bench_planners.py [--seeds N]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from roverbed.analysis.metrics import run_metrics
from roverbed.examples.metrics import formation_error, gathering
from roverbed.runlog import read_log
from roverbed.sim import load_scenario, simulate


def _runs(name: str, seeds, tmp: Path):
    for seed in seeds:
        sc = load_scenario(name).with_seed(seed)
        path = tmp / f"{name}-{seed}.mcap"
        simulate(sc, path)
        yield sc, read_log(path)


def _stats(values) -> str:
    v = np.asarray(values, dtype=float)
    return f"median {np.median(v):.3f}, max {np.max(v):.3f}, min {np.min(v):.3f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=10, help="seeds 1..N (default 10)")
    args = ap.parse_args(argv)
    seeds = range(1, args.seeds + 1)
    t0 = time.perf_counter()
    print(f"planners in the lockstep simulator, seeds 1-{args.seeds}")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for name in ("rendezvous_thesis", "rendezvous_roverbed", "rendezvous_timed", "rendezvous4_timed"):
            spread, miss = [], []
            for _, log in _runs(name, seeds, tmp):
                f = run_metrics(log)["fleet"]
                spread.append(f["arrival_spread_s"])
                miss.append(f["miss_distance_m"])
            print(f"  {name:20s} arrival spread s: {_stats(spread)};  miss distance m: {_stats(miss)}")
        rms, worst = [], []
        for sc, log in _runs("formation_leader", seeds, tmp):
            e = formation_error(log, **sc.planner.params, t_from=10.0)
            rms.append(e["formation_rms_m"])
            worst.append(e["formation_max_m"])
        print(f"  formation_leader     slot error RMS m: {_stats(rms)};  largest m: {_stats(worst)}")
        spread, when = [], []
        for _, log in _runs("consensus_meet", seeds, tmp):
            g = gathering(log, within_m=1.0)
            spread.append(g["final_spread_m"])
            when.append(g["gathered_s"])
        print(f"  consensus_meet       final spread m: {_stats(spread)};  gathered within 1 m at s: {_stats(when)}")
        closure = []
        for _, log in _runs("octagon_moved", seeds, tmp):
            closure.append(next(iter(run_metrics(log)["rovers"].values()))["closure_error_m"])
        print(f"  octagon_moved        closure to the moved waypoint m: {_stats(closure)}")
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
