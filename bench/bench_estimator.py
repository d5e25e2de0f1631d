"""Estimator benchmark: filter updates per second for 1 and 10,000 rovers, and the velocity error of
each mode under the same OS jitter and receiver noise.

Targets: time-stamped mode's peak velocity error at its noise floor (no spike where the thesis's
fixed-step loop spikes by the factor of eq. 2.13); at least 10 million rover-updates per second batched.
"""

from __future__ import annotations

import time

import numpy as np

from roverbed import estimation as est
from roverbed.experiments import estimator as experiments


def _rate(fn, n_rovers: int, updates_per_call: int, min_time: float = 0.5) -> tuple[float, float]:
    """(median rover-updates per second, median seconds per call) over repeated timing rounds."""
    fn()  # compile / warm up
    rounds = []
    for _ in range(5):
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < min_time / 5:
            fn()
            n += 1
        rounds.append((time.perf_counter() - t0) / n)
    per_call = float(np.median(rounds))
    return n_rovers * updates_per_call / per_call, per_call


def _timestamped(n_rovers: int, k: int):
    rng = np.random.default_rng(0)
    q = est.thesis_equivalent_accel_psd(experiments.SIGMA ** 2)
    state = est.track_new(n_rovers)
    t = np.zeros((n_rovers, 1))
    state, _ = est.update(state, t, rng.normal(size=(n_rovers, 1, 2)) * 1e-3,
                          np.broadcast_to(np.eye(2) * 2.5e-7, (n_rovers, 1, 2, 2)), q)
    box = {"s": state, "t": 0.0}
    z = rng.normal(size=(n_rovers, k, 2)) * 5e-4
    cov = np.ascontiguousarray(np.broadcast_to(np.eye(2) * 2.5e-7, (n_rovers, k, 2, 2)))

    def step():
        ts = box["t"] + 0.05 * (1 + np.arange(k))
        box["t"] = ts[-1]
        box["s"], _ = est.update(box["s"], np.broadcast_to(ts, (n_rovers, k)), z, cov, q)
    return step


def _thesis(n_rovers: int):
    g = est.steady_state_gains()
    box = {"s": est.thesis_loop_new(n_rovers), "t": 0.0}
    pos = np.zeros((n_rovers, 2))

    def step():
        box["t"] += 0.2
        box["s"], _ = est.thesis_loop_tick(box["s"], box["t"], box["t"], pos, g)
    return step


def main() -> None:
    print("Throughput (one core; rover-updates per second, median of 5 rounds)")
    rows = []
    for r in (1, 10_000):
        for k in (1, 4):
            rate, per = _rate(_timestamped(r, k), r, k)
            rows.append((f"time-stamped update, K={k} samples/call", r, rate, per * 1e6))
        rate, per = _rate(_thesis(r), r, 1)
        rows.append(("thesis-mode loop tick", r, rate, per * 1e6))
    from roverbed._output import format_table
    print(format_table(rows, header=("operation", "rovers", "updates/s", "µs per call")))
    best = max(rate for name, r, rate, _ in rows if r == 10_000 and name.startswith("time-stamped"))
    print(f"target ≥ 1e7 rover-updates/s batched: {best:.3g} ({'met' if best >= 1e7 else 'NOT met'})")

    print("\nAccuracy: straight line 0.25 m/s, 0.5 mm noise, OS-jittered 5 Hz loop, 8 rovers x 120 s")
    m = experiments.spikes_metrics(seed=1)
    peak, rms = m["peak_velocity_error_pct"], m["rms_velocity_error_pct"]
    rows = []
    for rate in ("5hz", "20hz"):
        for mode in ("thesis", "timestamped", "differenced"):
            rows.append((rate, mode, peak[f"{mode}_{rate}"], rms[f"{mode}_{rate}"], peak[f"{mode}_{rate}_ideal_loop"]))
    print(format_table(rows, header=("receiver", "mode", "peak error %", "RMS error %", "noise floor: peak % ideal loop")))
    for rate in ("5hz", "20hz"):
        f = m["spike_factor"][rate]
        ratio = m["timestamped_over_noise_floor"][rate]
        print(f"{rate}: eq. 2.13 factor {f['eq_2_13']:.3f}, measured {f['measured']:.3f}; time-stamped peak / noise "
              f"floor = {ratio:.2f} ({'at the floor' if ratio < 1.3 else 'ABOVE the floor'})")


if __name__ == "__main__":
    main()
