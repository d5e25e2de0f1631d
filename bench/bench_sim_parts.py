"""Where a compiled rover-step goes: the parts of one window of the lockstep simulator's compiled
period (roverbed.sim._compiled), each timed alone on the state of a running fleet.

1000 rovers of bench_sim's fleet (one core, the serial path), time-stamped mode, after 2 s of
simulated time; CPU µs per rover of: the window's random draws, the sensor (the gaussian model's
map lookup, and the full model's receiver sample and fix on the same positions), the filter update,
the control tick (heading from velocity, guidance, heading loop), the vehicle's move, and the
whole window (the gaussian model). Medians of 5 runs of 40 repetitions each. Then the CPU time
of building the gaussian model's map (roverbed.igps.fixmap.build_fix_map; its kernels compiled
first) for the thesis room and the four-transmitter room, and its size.

    python bench/bench_sim_parts.py [N]
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import math
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit

sys.path.insert(0, str(Path(__file__).parent))
from bench_sim import fleet  # noqa: E402

import roverbed.sim._compiled as C  # noqa: E402
from roverbed.estimation._timestamped import _update_rows  # noqa: E402
from roverbed.igps.fix import _fix_kernel  # noqa: E402
from roverbed.igps.fixmap import _gaussian_rows  # noqa: E402
from roverbed.igps.receiver import _measure_kernel  # noqa: E402
from roverbed.sim import Simulation  # noqa: E402


def _arguments(sim):
    """The arguments the compiled period's serial kernel is called with (its next window)."""
    seen = {}
    real = C._windows_serial

    def spy(*args):
        seen["args"] = args
        return real(*args)
    C._windows_serial = spy
    try:
        sim.advance_to(sim.t + sim.period)
    finally:
        C._windows_serial = real
    return seen["args"]


@njit(nogil=True)
def _filter(n, ft, fx, fP, fn, order, fst, fsz, fsr, q, gate, reset_after, v0, fstatus, fnis):
    """Each filter given a fix one period after its last (predict and update)."""
    for i in range(n):
        fst[i, 0] = ft[i] + 0.05
        fsz[i, 0, 0], fsz[i, 0, 1] = fx[i, 0], fx[i, 1]
        fsr[i, 0, 0, 0] = fsr[i, 0, 1, 1] = 1e-8
        fsr[i, 0, 0, 1] = fsr[i, 0, 1, 0] = 0.0
    _update_rows(0, n, ft, fx, fP, fn, False, order, fst, fsz, fsr, q, gate, reset_after, v0, fstatus, fnis)


@njit(nogil=True)
def _controls(n, min_speed, ctl, plan, cmd, heading, tgt, org, dn, arrival, position, x):
    for i in range(n):
        C._control(i, 1.0, x[i, 0], x[i, 1], x[i, 2], x[i, 3], min_speed, ctl, plan, cmd, heading, tgt, org, dn,
                   arrival, position)


@njit(nogil=True)
def _moves(n, st, cmd, veh):
    for i in range(n):
        C._move(i, 0.05, st, cmd, veh)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    n = int(argv[0]) if argv else 1000
    sim = Simulation(fleet(n, "timestamped", 10.0, sensor="gaussian"))
    assert sim.compiled and not sim._kernel.parallel
    sim.advance_to(2.0)
    (k0, k1, rx_rng, veh_rng, draws, chunks, phase, period, thesis, ticks, room, rx, fix, est, ctl, veh, plan, dyn,
     state, bufs) = _arguments(sim)
    static_linear, gtable, gx0, gy0, ginv_h = rx[2], rx[9], rx[10], rx[11], rx[12]
    p, pos, cov, status = bufs[7], bufs[12], bufs[13], bufs[18]
    fst, fsz, fsr, fstatus, fnis, order = bufs[19:25]
    ft, fx, fP, fn = (a.copy() for a in state[4:8])
    st, cmd, heading, _, _, _, tgt, org, dn, _, arrival, _ = dyn
    position = bufs[27]
    # the full model on the same positions (receivers of the same room, noiseless draws)
    T, Q, n0, f0, axes = room
    m = T.shape[0]
    rxs = sim.stage.receivers
    per_sample, everything = rx[3], rx[4]
    zeros = (np.zeros((n, m)), np.zeros((n, m)), np.zeros((n, m, 2)), np.zeros((n, m, 2)),
             np.zeros((n, m), dtype=np.bool_))
    sweep, acov = np.empty((n, m, 2)), np.empty((n, m, 2, 2))
    W = np.empty((n, m, 2, 2))           # the fix's weights: the sample's covariances inverted (as the kernel does)
    outs = (np.empty((n, 3)), np.empty((n, 3, 3)), np.empty(n), np.empty(n), np.empty(n, dtype=np.int64),
            np.empty((n, m), dtype=np.bool_), np.empty(n, dtype=np.int8))
    gate, n_iter, max_var = fix
    x = np.ascontiguousarray(np.concatenate([fx[:, :2], fx[:, 2:4]], axis=1))
    _measure_kernel(p, np.ascontiguousarray(rxs.static_linear), T, Q, n0, f0, rxs.static_az, rxs.static_el, *zeros,
                    per_sample, everything, 10.0, sweep, acov)
    W[:] = np.linalg.inv(acov)
    parts = {
        "draws (gaussian model)": lambda: C._draw(rx_rng, veh_rng, draws, veh, bufs, 0),
        "sensor: gaussian map": lambda: _gaussian_rows(0, n, p, bufs[0][0], static_linear, gtable, gx0, gy0, ginv_h,
                                                       pos, cov, status),
        "sensor: full receiver sample": lambda: _measure_kernel(p, np.ascontiguousarray(rxs.static_linear), T, Q, n0,
                                                                f0, rxs.static_az, rxs.static_el, *zeros,
                                                                per_sample, everything, 10.0, sweep, acov),
        "sensor: full fix": lambda: _fix_kernel(sweep, W, Q, n0, f0, T, axes, gate, n_iter, max_var, True, *outs),
        "filter update": lambda: _filter(n, ft, fx, fP, fn, order, fst, fsz, fsr, est[0], est[1], est[2], est[3],
                                         fstatus, fnis),
        "control tick": lambda: _controls(n, est[8], ctl, plan, cmd.copy(), heading.copy(), tgt.copy(), org.copy(),
                                          dn.copy(), arrival.copy(), position, x),
        "vehicle move": lambda: _moves(n, st.copy(), cmd, veh),
        "whole window (gaussian model)": lambda: C._windows_serial(k1, k1 + 1, rx_rng, veh_rng, draws, chunks, phase,
                                                                   period, thesis, ticks, room, rx, fix, est, ctl,
                                                                   veh, plan, dyn, state, bufs),
    }
    print(f"{n} rovers, time-stamped mode, compiled serial path: CPU µs per rover (medians of 5 x 40 calls)")
    for name, f in parts.items():
        f()
        runs = []
        for _ in range(5):
            c0 = time.process_time()
            for _ in range(40):
                f()
            runs.append(1e6 * (time.process_time() - c0) / (40 * n))
        print(f"{name:>32}: {float(np.median(runs)):6.3f} µs", flush=True)
    assert math.isfinite(float(np.median(runs)))
    from roverbed.igps import default_room
    from roverbed.igps.fixmap import build_fix_map
    from roverbed.igps.room import shipped_room
    cfg = sim.stage.receivers.config
    for room in (default_room(), shipped_room("four")):
        build_fix_map(room, cfg, 0.4, spacing_m=1.0)          # compiled (or loaded) first
        cpu = []
        for _ in range(3):
            c0 = time.process_time()
            fm = build_fix_map(room, cfg, 0.4)
            cpu.append(time.process_time() - c0)
        print(f"map of room {room.name!r} ({fm.shape[0]} x {fm.shape[1]} cells, {fm.nbytes / 1e6:.1f} MB): built in "
              f"{min(cpu):.2f}-{max(cpu):.2f} CPU s (3 builds)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
