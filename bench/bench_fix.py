"""Benchmark of the iGPS position fix: batched throughput, single-fix latency, and accuracy
against the Cramér–Rao bound.

Targets (issue: foundation and sensor): >= 1,000,000 fixes/s batched on one core for 1e5 fixes,
<= 50 us for one fix, empirical error covariance within 10 % of the bound.

    python bench/bench_fix.py
"""

from __future__ import annotations

import os
import statistics
import time

import numpy as np

from roverbed.igps import default_room, solve_fix, solve_fixes, sweep_angles
from roverbed.igps.room import shipped_room
from roverbed.units import ARCSEC

N = 100_000
SIGMA = 3.0 * ARCSEC


def points(room, n, rng):
    (x0, x1), (y0, y1) = room.floor
    p = np.column_stack([rng.uniform(x0 + 1, x1 - 1, n), rng.uniform(y0 + 1, y1 - 1, n), rng.uniform(0.2, 1.0, n)])
    s = sweep_angles(room, p)
    keep = np.isfinite(s).all(axis=(1, 2))
    return p[keep], s[keep]


def crb(room, p, sigma, h=1e-6):
    """Cramér–Rao bound from a central-difference Jacobian of the forward model (independent of the
    solver's analytic Jacobian)."""
    H = np.empty(p.shape[:1] + (2 * len(room), 3))
    for a in range(3):
        d = np.zeros(3)
        d[a] = h
        up = sweep_angles(room, p + d).reshape(len(p), -1)
        dn = sweep_angles(room, p - d).reshape(len(p), -1)
        H[:, :, a] = np.angle(np.exp(1j * (up - dn))) / (2 * h)
    return np.linalg.inv(np.einsum("bka,bkc->bac", H, H) / sigma**2)


def main() -> None:
    rng = np.random.default_rng(1)
    print(f"roverbed fix benchmark: {N} fixes, sigma {SIGMA / ARCSEC:g} arcsec per sweep angle, "
          f"{os.cpu_count()} cpus visible, numba single-threaded")
    for name in ("thesis", "four"):
        room = default_room() if name == "thesis" else shipped_room(name)
        p, s = points(room, int(N * 1.1), rng)
        p, s = p[:N], s[:N]
        noisy = s + rng.normal(0.0, SIGMA, s.shape)
        solve_fixes(room, noisy[:10], sigma=SIGMA)  # compile
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            res = solve_fixes(room, noisy, sigma=SIGMA)
            times.append(time.perf_counter() - t0)
        rate = len(p) / statistics.median(times)
        lat = []
        one = noisy[0]
        for _ in range(2000):
            t0 = time.perf_counter()
            solve_fix(room, one, sigma=SIGMA)
            lat.append(time.perf_counter() - t0)
        lat_us = statistics.median(lat) * 1e6
        ok = res.ok
        # accuracy on a fixed point: 20,000 noisy fixes against the bound at that point
        q = np.array([[6.0, 5.0, 0.4]])
        sq = sweep_angles(room, q)
        trials = sq + rng.normal(0.0, SIGMA, (20_000,) + sq.shape[1:])
        r2 = solve_fixes(room, trials, sigma=SIGMA, reject_outliers=False)
        err = r2.position[r2.ok] - q
        emp = np.cov(err.T)
        bound = crb(room, q, SIGMA)[0]
        ratio = np.diag(emp) / np.diag(bound)
        # over the whole batch: mean squared Mahalanobis distance with the bound (3 if efficient)
        sub = slice(0, 20_000)
        cb = crb(room, p[sub], SIGMA)
        e = res.position[sub] - p[sub]
        good = ok[sub]
        m2 = np.einsum("bi,bij,bj->b", e[good], np.linalg.inv(cb[good]), e[good]).mean()
        print(f"\n{name} room, {len(room)} transmitters")
        print(f"  batched throughput : {rate / 1e6:.2f} M fixes/s   (median of 5 runs of {len(p)} fixes; "
              f"target >= 1.00)")
        print(f"  single-fix latency : {lat_us:.1f} us          (median of 2000; target <= 50)")
        print(f"  fixes with a position: {ok.mean() * 100:.2f} %")
        print(f"  empirical variance / Cramer-Rao bound at (6, 5, 0.4): x {ratio[0]:.3f}, y {ratio[1]:.3f}, "
              f"z {ratio[2]:.3f}   (target within 0.90-1.10)")
        print(f"  mean Mahalanobis^2 against the bound over 20,000 room points: {m2:.3f}   (3.000 if efficient)")


if __name__ == "__main__":
    main()
