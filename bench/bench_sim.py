"""Lockstep simulator benchmark: real-time factor for 1, 10, 100 and 1000 rovers with the full chain
(sensor angles, fixes, filter, guidance, heading control, vehicle), on the compiled path and the
reference path (``compiled=False``), with recording (which runs on the reference path), and the
peak memory of 1000 rovers × 60 s with recording on; then 10,000 and 100,000 rovers (short runs):
the cost per rover-step (CPU µs per rover and sensor period) and the real-time factor of both
paths, and the peak RSS of 100,000 compiled rovers (a fresh process).

Targets: ≥ 2000× real time for one rover; 10,000 rovers ≥ 20×; 100,000 rovers ≥ 1× with a peak
RSS under 4 GiB; 1000 rovers × 60 s with recording in under 1 GiB. One core (CPU time) for up to
1000 rovers; from ``PARALLEL_MIN_ROVERS`` on the compiled path splits each window's rovers over
the cores, so its CPU time is both cores' and the wall clock is the factor that counts (on an
idle machine).

With ``--sensor gaussian`` the large fleets (1000, 10,000 and 100,000 rovers) run the large-fleet
sensor model (``[sensor] model = "gaussian"``, :mod:`roverbed.igps.fixmap`) instead of the full one.

    python bench/bench_sim.py [--quick] [--profile N] [--scale] [--sensor full|gaussian]
    python bench/bench_sim.py --actuation     # per-rover cost, ideal wheels against the actuated P3-AT
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")   # one core: no BLAS worker threads

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from roverbed.sim import scenario_from_dict, simulate


def fleet(n: int, mode: str, duration: float, seed: int = 1, actuation: str = "ideal", sensor: str = "full"):
    """n rovers on a grid over the thesis's room, each driving an 8 m leg then turning back;
    ``sensor`` the sensor model."""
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
    # collision avoidance off: these rovers start closer than their footprints (0.2 m apart for
    # 1000), and the chain measured is the one before avoidance (its cost: bench_avoidance.py)
    return scenario_from_dict({"name": f"bench_{mode}_{n}", "duration_s": duration, "seed": seed,
                               "estimator": est, "controller": ctl, "rover": rovers, "avoidance": {"enabled": False},
                               "vehicle": {"actuation": actuation}, "sensor": {"model": sensor}})


def measure(n: int, mode: str, duration: float, record: bool, repeat: int = 3,
            actuation: str = "ideal", compiled: bool = True) -> tuple[float, float]:
    """Median real-time factors of ``repeat`` runs: by the process's CPU time (one core; robust to
    other load on a shared machine) and by the wall clock."""
    sc = fleet(n, mode, duration, actuation=actuation)
    cpu, wall = [], []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as tmp:
            c0, t0 = time.process_time(), time.perf_counter()
            simulate(sc, Path(tmp) / "run.mcap" if record else None, compiled=compiled)
            cpu.append(duration / (time.process_time() - c0))
            wall.append(duration / (time.perf_counter() - t0))
    return float(np.median(cpu)), float(np.median(wall))


def foxglove_cost(duration: float, repeat: int = 3) -> int:
    """The Foxglove topics' share of a recorded run of 1000 rovers, two ways: the CPU time spent in
    their recorder (its formatting and its messages' share of the writer, compression included)
    against the rest of the run, which a loaded machine slows alike; and the CPU real-time factors
    with and without them (their recorder's methods made no-ops), runs interleaved."""
    from roverbed.runlog.foxglove import FoxgloveRecorder

    real = {k: getattr(FoxgloveRecorder, k) for k in ("header", "poses", "plan", "close")}
    spent = [0.0]

    def timed(f):
        def g(*a, **kw):
            c = time.process_time()
            try:
                return f(*a, **kw)
            finally:
                spent[0] += time.process_time() - c
        return g
    simulate(fleet(2, "timestamped", 1.0), None)
    for mode in ("thesis", "timestamped"):
        sc = fleet(1000, mode, duration)
        cpu = {True: [], False: []}
        share = []
        for _ in range(repeat):
            for on in (True, False):
                for k, f in real.items():
                    setattr(FoxgloveRecorder, k, timed(f) if on else (lambda *a, **kw: None))
                spent[0] = 0.0
                with tempfile.TemporaryDirectory() as tmp:
                    c0 = time.process_time()
                    simulate(sc, Path(tmp) / "run.mcap")
                    total = time.process_time() - c0
                cpu[on].append(total)
                if on:
                    share.append(spent[0] / (total - spent[0]))
        with_, without = float(np.median(cpu[True])), float(np.median(cpu[False]))
        print(f"1000 rovers {mode:>12}, {duration:g} s recorded: the Foxglove recorder {100 * min(share):.1f}–"
              f"{100 * max(share):.1f} % on top of the rest of the run; {duration / without:.2f}x without it, "
              f"{duration / with_:.2f}x with it (interleaved, medians of {repeat})", flush=True)
    for k, f in real.items():
        setattr(FoxgloveRecorder, k, f)
    return 0


RATE_HZ = 20.0   # the fleet's sensor rate: one window (rover-step) per 1/20 s


def measure_steps(n: int, mode: str, duration: float, compiled: bool,
                  sensor: str = "full") -> tuple[float, float, float, float]:
    """One run of ``n`` rovers: (CPU µs per rover-step, CPU and wall-clock real-time factors) of
    its windows, and the CPU s of the Simulation's set-up before them (the scenario built first)."""
    from roverbed.sim import Simulation
    sc = fleet(n, mode, duration, sensor=sensor)
    c0 = time.process_time()
    sim = Simulation(sc, compiled=compiled)
    c1, t1 = time.process_time(), time.perf_counter()
    sim.advance_to(duration)
    cpu, wall = time.process_time() - c1, time.perf_counter() - t1
    assert sim.over
    return 1e6 * cpu / (n * duration * RATE_HZ), duration / cpu, duration / wall, c1 - c0


def scale(quick: bool, sensor: str = "full") -> None:
    """10,000 and 100,000 rovers (and 1000 with the gaussian sensor model), short runs: cost per
    rover-step and real-time factors."""
    from numba import get_num_threads

    from roverbed.sim._compiled import PARALLEL_MIN_ROVERS
    simulate(fleet(PARALLEL_MIN_ROVERS, "timestamped", 0.1, sensor=sensor), None)   # compile the parallel kernel
    for mode in ("thesis", "timestamped"):       # and both paths' kernels of this sensor model
        for compiled in (True, False):
            simulate(fleet(2, mode, 0.1, sensor=sensor), None, compiled=compiled)
    print(f"large fleets, the {sensor} sensor model, the windows alone: µs of CPU per rover-step, real-time factor "
          f"by CPU and (wall clock), [CPU s of the set-up before them]; the compiled path on {get_num_threads()} "
          f"threads from {PARALLEL_MIN_ROVERS} rovers")
    print(f"{'rovers':>7} {'mode':>12} {'compiled':>40} {'reference':>40}")
    sizes = ((10_000, 2.0, 0.5), (100_000, 0.5, 0.2))
    if sensor == "gaussian":
        sizes = ((1000, 10.0, 2.0), (10_000, 4.0, 1.0), (100_000, 2.0, 0.5))
    for n, dur, ref_dur in sizes:
        dur, ref_dur = (dur / 2, ref_dur / 2) if quick else (dur, ref_dur)
        for mode in ("thesis", "timestamped"):
            row = []
            for compiled, d in ((True, dur), (False, ref_dur)):
                us, c, w, setup = measure_steps(n, mode, d, compiled, sensor)
                row.append(f"{us:6.2f} µs {c:7.2f}x ({w:6.2f}x) [{setup:4.1f} s]")
            print(f"{n:>7} {mode:>12} {row[0]:>40} {row[1]:>40}", flush=True)
    print("targets: 10,000 rovers >= 20x; 100,000 rovers >= 1x")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    ap.add_argument("--profile", type=int, default=0, metavar="N",
                    help="cProfile one run of N rovers on the reference path (the compiled one is a single call) "
                    "and exit")
    ap.add_argument("--foxglove", action="store_true", help="the Foxglove topics' share of a recorded run of 1000 "
                    "rovers (with and without them, interleaved) and exit")
    ap.add_argument("--memory", type=float, default=0.0, metavar="SECONDS",
                    help="(internal) run 1000 rovers recorded for SECONDS and print the peak RSS")
    ap.add_argument("--scale", action="store_true", help="only the 10,000- and 100,000-rover runs and the peak RSS")
    ap.add_argument("--peak", type=int, default=0, metavar="N",
                    help="(internal) run N rovers compiled, unrecorded, for 0.5 s and print the peak RSS")
    ap.add_argument("--actuation", action="store_true",
                    help="only compare the per-rover cost of the ideal and the actuated vehicle")
    ap.add_argument("--sensor", choices=("full", "gaussian"), default="full",
                    help="the sensor model of the large fleets (--scale, --peak)")
    a = ap.parse_args(argv)
    if a.actuation:
        for act in ("ideal", "p3at"):
            simulate(fleet(2, "timestamped", 1.0, actuation=act), None)      # compile first
        print("CPU µs per rover per simulated second (no log, the reference path), median of 5 runs; ideal wheels "
              "vs actuated P3-AT")
        for n, duration in ((10, 20.0), (100, 5.0), (1000, 2.0)):
            for mode in ("thesis", "timestamped"):
                cost = {act: 1e6 / (n * measure(n, mode, duration, False, 5, act, compiled=False)[0])
                        for act in ("ideal", "p3at")}
                print(f"{n:>5} rovers {mode:>12}: ideal {cost['ideal']:8.1f}  p3at {cost['p3at']:8.1f}  "
                      f"({100 * (cost['p3at'] / cost['ideal'] - 1):+.0f} %)", flush=True)
        return 0
    if a.peak:
        c0, t0 = time.process_time(), time.perf_counter()
        simulate(fleet(a.peak, "timestamped", 0.5, sensor=a.sensor), None)
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"{a.peak} rovers x 0.5 s, {a.sensor} sensor model, compiled, not recorded (building the scenario "
              f"included): {cpu:.1f} CPU s, "
              f"{wall:.1f} s wall, peak RSS of the process {peak:.0f} MiB; target < 4096 MiB")
        return 0
    if a.scale:
        scale(a.quick, a.sensor)
        import subprocess
        subprocess.run([sys.executable, __file__, "--peak", "100000", "--sensor", a.sensor], check=True)
        return 0
    if a.memory:
        c0 = time.process_time()
        with tempfile.TemporaryDirectory() as tmp:
            simulate(fleet(1000, "timestamped", a.memory), Path(tmp) / "run.mcap")
            size = (Path(tmp) / "run.mcap").stat().st_size / 2 ** 20
        cpu = time.process_time() - c0
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"1000 rovers x {a.memory:g} s, recorded: {cpu:.1f} CPU s ({a.memory / cpu:.1f}x), "
              f"log {size:.0f} MiB, peak RSS of the process {peak:.0f} MiB; target < 1024 MiB")
        return 0
    if a.foxglove:
        return foxglove_cost(5.0 if a.quick else 10.0)
    if a.profile:
        import cProfile
        import pstats
        sc = fleet(a.profile, "timestamped", 10.0)
        cProfile.runctx("simulate(sc, None, compiled=False)", globals(), {"sc": sc, "simulate": simulate},
                        "/dev/null")
        pr = cProfile.Profile()
        pr.enable()
        simulate(sc, None, compiled=False)
        pr.disable()
        pstats.Stats(pr).sort_stats("tottime").print_stats(25)
        return 0
    simulate(fleet(2, "thesis", 1.0), None)          # compile the numba kernels first
    simulate(fleet(2, "timestamped", 1.0), None)
    simulate(fleet(2, "thesis", 1.0), None, compiled=False)
    simulate(fleet(2, "timestamped", 1.0), None, compiled=False)
    print("real-time factor: simulated s per CPU s of this process (one core), wall-clock factor in (); "
          "µs: CPU per rover-step")
    print(f"{'rovers':>7} {'mode':>12} {'compiled, no log':>26} {'reference, no log':>26} {'recorded':>16}")
    for n in (1, 10, 100, 1000):
        duration = {1: 60.0, 10: 30.0, 100: 10.0, 1000: 5.0}[n] / (4 if a.quick else 1)
        for mode in ("thesis", "timestamped"):
            c0, w0 = measure(n, mode, 4 * duration if n == 1 else duration, False)
            c1, w1 = measure(n, mode, duration, False, compiled=False)
            c2, w2 = measure(n, mode, duration, True)
            us = [1e6 / (c * n * RATE_HZ) for c in (c0, c1)]
            print(f"{n:>7} {mode:>12} {c0:>8.1f}x ({w0:>5.0f}x) {us[0]:5.2f} µs {c1:>8.1f}x ({w1:>4.0f}x) "
                  f"{us[1]:5.2f} µs {c2:>8.1f}x ({w2:>4.0f}x)", flush=True)
    print("targets: 1 rover >= 2000x; 1000 rovers >= 10x")
    dur = 15.0 if a.quick else 60.0
    import subprocess
    subprocess.run([sys.executable, __file__, "--memory", str(dur)], check=True)   # a fresh process: its own peak
    scale(a.quick)
    subprocess.run([sys.executable, __file__, "--peak", "100000"], check=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
