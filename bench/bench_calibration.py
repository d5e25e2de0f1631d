"""Benchmark: transmitter calibration by bundle adjustment (thesis 1.1.2).

1. Time to calibrate 4 transmitters from 8, 50 and 500 points (median of repeated solves).
   Target: 4 transmitters × 500 points in under 1 s.
2. Transmitter position and angle errors against the angle noise, over repeated trials (same points,
   fresh noise), compared with the covariance the solver reports (the Cramér–Rao bound at the
   solution). Target: the errors within twice what the noise allows (ratio ≤ 2).

Run: .venv/bin/python bench/bench_calibration.py
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.spatial.transform import Rotation

from roverbed._output import format_table
from roverbed.igps import calibration as cal
from roverbed.igps.room import Room, Transmitter
from roverbed.units import ARCSEC

SPEC = [((0.0, 0.0, 1.8), (1, -2, 10)), ((10.0, 0.0, 2.2), (-2, 1, 100)), ((10.0, 10.0, 1.5), (2, 2, 200)),
        ((0.0, 10.0, 2.6), (-1, -3, 300))]


def room4() -> Room:
    txs = tuple(Transmitter(i + 1, p, tuple(np.radians(r)), 40.0 + 3 * i) for i, (p, r) in enumerate(SPEC))
    return Room(txs, name="four", floor=((-1.0, 11.0), (-1.0, 11.0)))


def solve(room, sim, sweep, sigma):
    return cal.calibrate(room, sim.transmitter, sim.point, sweep, sigma=sigma, bar=tuple(sim.bar), bar_length=1.0)


def timing(room, rng):
    rows = []
    for n in (8, 50, 500):
        sim = cal.simulate_calibration(room, n, 1 * ARCSEC, rng)
        solve(room, sim, sim.sweep, ARCSEC)             # warm-up (compiled kernels, caches)
        ts, cpu = [], []
        for _ in range(7):
            t0, c0 = time.perf_counter(), time.process_time()
            solve(room, sim, sim.sweep, ARCSEC)
            ts.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        rows.append((n, sim.point.size, float(np.median(ts)), float(np.min(ts)), float(np.median(cpu)),
                     "yes" if n != 500 or np.median(ts) < 1.0 else "NO"))
    print("1. time to calibrate 4 transmitters (median of 7 solves; CPU time is less sensitive to a busy machine)")
    print(format_table(rows, ("points", "observations", "median s", "min s", "median CPU s", "target met")))
    return rows


def accuracy(room, rng, n_points=50, trials=40):
    sim = cal.simulate_calibration(room, n_points, 0.0, rng)
    truth = cal.to_gauge(room)[0]
    rows = []
    worst_ratio = 0.0
    for noise in (0.5, 1.0, 3.0, 10.0):
        sigma = noise * ARCSEC
        dp, da, sp, sa = [], [], [], []
        for _ in range(trials):
            sw = np.mod(sim.sweep + sigma * rng.normal(size=sim.sweep.shape), 2 * math.pi)
            res = solve(room, sim, sw, sigma)
            dp.append(np.linalg.norm(res.room.positions[1:] - truth.positions[1:], axis=1))
            rot = Rotation.from_matrix(res.room.matrices) * Rotation.from_matrix(truth.matrices).inv()
            da.append(rot.magnitude())
            sp.append(np.sqrt(np.trace(res.position_cov[1:], axis1=1, axis2=2)))
            sa.append(np.sqrt(np.trace(res.rotation_cov, axis1=1, axis2=2)))
        emp_p = float(np.sqrt(np.mean(np.square(dp))))      # RMS 3-D error over transmitters 2–4 and trials
        rep_p = float(np.sqrt(np.mean(np.square(sp))))      # what the reported covariance says it should be
        emp_a = float(np.sqrt(np.mean(np.square(da))))
        rep_a = float(np.sqrt(np.mean(np.square(sa))))
        worst_ratio = max(worst_ratio, emp_p / rep_p)
        rows.append((noise, emp_p * 1e3, rep_p * 1e3, emp_p / rep_p, float(np.max(dp)) * 1e3,
                     emp_a / ARCSEC, rep_a / ARCSEC, emp_a / rep_a))
    print(f"\n2. errors against the noise: 4 transmitters, {n_points} points + scale bar, {trials} trials per level")
    print(format_table(rows, ("noise arcsec", "pos RMS mm", "reported mm", "ratio", "pos max mm",
                              "angle RMS arcsec", "reported arcsec", "ratio")))
    print(f"worst position ratio (empirical / reported): {worst_ratio:.3g} (target ≤ 2: "
          f"{'met' if worst_ratio <= 2 else 'NOT met'})")
    ratios = [r[1] / r[0] for r in rows]
    print(f"position error per arcsec of noise: {', '.join(f'{x:.3g}' for x in ratios)} mm (flat = linear in noise)")
    return rows


def main() -> None:
    rng = np.random.default_rng(2026)
    room = room4()
    timing(room, rng)
    accuracy(room, rng)


if __name__ == "__main__":
    main()
