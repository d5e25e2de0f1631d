"""Lockstep simulator benchmark: real-time factor for 1, 10, 100 and 1000 rovers with the full chain
(sensor angles, fixes, filter, guidance, heading control, vehicle), with and without recording,
and the peak memory of 1000 rovers × 60 s with recording on.

Targets: ≥ 1000× real time for one rover; 1000 rovers at ≥ 10× real time on one core; 1000 rovers ×
60 s with recording in under 1 GiB.

    python bench/bench_sim.py [--quick] [--profile N]
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from roverbed.sim import scenario_from_dict, simulate


def fleet(n: int, mode: str, duration: float, seed: int = 1):
    """n rovers on a grid over the thesis's room, each driving an 8 m leg then turning back."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    xs = 1.0 + 6.0 * (np.arange(n) % side) / max(side - 1, 1)
    ys = 1.0 + 13.0 * (np.arange(n) // side) / max(side - 1, 1)
    heading = rng.uniform(-30, 30, n)
    rovers = [{"start": [float(x), float(y), float(h)], "waypoints": [[float(x) + 8.0, float(y)], [float(x) + 8.0,
                                                                                                  float(y) + 0.8]]}
              for x, y, h in zip(xs, ys, heading)]
    est = {"mode": mode}
    ctl = ({"kv": 4.8, "kp": 2.4, "max_intercept_deg": 90.0} if mode == "thesis"
           else {"design_width_m": 150 / 257, "design_poles": [-1.5, -1.5]})
    return scenario_from_dict({"name": f"bench_{mode}_{n}", "duration_s": duration, "seed": seed,
                               "estimator": est, "controller": ctl, "rover": rovers})


def measure(n: int, mode: str, duration: float, record: bool) -> float:
    sc = fleet(n, mode, duration)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        simulate(sc, Path(tmp) / "run.mcap" if record else None)
        wall = time.perf_counter() - t0
    return duration / wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    ap.add_argument("--profile", type=int, default=0, metavar="N", help="cProfile one run of N rovers and exit")
    a = ap.parse_args(argv)
    if a.profile:
        import cProfile
        import pstats
        sc = fleet(a.profile, "timestamped", 10.0)
        cProfile.runctx("simulate(sc, None)", globals(), {"sc": sc, "simulate": simulate}, "/dev/null")
        pr = cProfile.Profile()
        pr.enable()
        simulate(sc, None)
        pr.disable()
        pstats.Stats(pr).sort_stats("tottime").print_stats(25)
        return 0
    simulate(fleet(2, "thesis", 1.0), None)          # compile the numba kernels first
    simulate(fleet(2, "timestamped", 1.0), None)
    print("real-time factor (simulated s per wall s), one process, one core")
    print(f"{'rovers':>7} {'mode':>12} {'no log':>10} {'recorded':>10}")
    for n in (1, 10, 100, 1000):
        duration = {1: 120.0, 10: 60.0, 100: 20.0, 1000: 10.0}[n] / (4 if a.quick else 1)
        for mode in ("thesis", "timestamped"):
            print(f"{n:>7} {mode:>12} {measure(n, mode, duration, False):>9.0f}x {measure(n, mode, duration, True):>9.1f}x",
                  flush=True)
    print("targets: 1 rover >= 1000x; 1000 rovers >= 10x")
    dur = 15.0 if a.quick else 60.0
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        simulate(fleet(1000, "timestamped", dur), Path(tmp) / "run.mcap")
        size = (Path(tmp) / "run.mcap").stat().st_size / 2 ** 20
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"1000 rovers x {dur:g} s, recorded: {wall:.1f} s wall ({dur / wall:.1f}x), log {size:.0f} MiB, "
          f"peak RSS {peak:.0f} MiB (before: {before:.0f} MiB); target < 1024 MiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
