"""Collision avoidance: the shipped scenarios over seeds, measured from their logs, and the
safety filter's cost per rover per step against a central QP, printed.

* Scenarios (``avoid_crossing4``, ``avoid_swap20``, ``avoid_random100``; lockstep simulator, each
  seed a different draw of the room's errors, the receivers' noise, the vehicles' disturbances and
  the sensor phases): with avoidance on — collisions, the smallest centre distance against the
  footprints' contact distance plus the margin, how many rovers never arrive, the last arrival —
  and the same seeds with it off (the added time: last arrival on minus off).
* Filter cost: :func:`roverbed.avoidance.safety_filter` for R = 10, 100, 1000 rovers at random
  positions (density of the 20-rover swap's crowd: one rover per 2 m²) on a square floor with
  walls 0.5 m round them, its k = 6 nearest neighbours each, per rover per call; beside a central QP the Robotarium's way — one QP over all
  robots' single-integrator velocities with a barrier constraint for every pair
  (``R (R − 1) / 2`` rows), as its ``rps`` package builds it, solved by the solver it uses: CVXOPT
  (the ``bench`` extra: ``pip install -e '.[bench]'``; ``make bench`` installs it), best of three.
  The central one is timed at 10, 20, 50 and 100 robots: at 1000 its 499 500 × 2000 dense
  constraint matrix (8 GB) does not fit.

* Network faults (``--delay S``, ``--drop P``: the scenarios' ``[avoidance] extra_delay_s`` and
  ``drop_ratio``): each neighbour's state reaches the filter ``S`` seconds later than broadcast, and
  a fraction ``P`` of the updates is lost at random (the last one heard kept, its age growing) —
  the filter's inputs as a live rover hears them over a slow or lossy network.
* ``--off-only`` / ``--on-only``: only the runs with avoidance off (or on), so that the two halves
  can run as two processes; a half not run prints as NaN.
* Also printed: the largest distance from a rover's final true position to its goal at the end of
  the run (an arrived rover that made way must have come back), and how many rovers end more than
  0.3 m from their goals ("off goal", arrived or not: "not arrived" counts the first arrival, and
  an arrived rover can be pushed away and not come back).

    python bench/bench_avoidance.py [--seeds N] [--scenarios crossing4,swap20,random100] [--cost-only]
        [--delay S] [--drop P] [--on-only | --off-only] [--no-cost]

``--no-cost``: the scenarios only (no filter cost, no central QP); ``--no-central``: no central QP;
``--duration S``: every scenario run for S s; ``--passing-band M``: the ground-track law's passing
band (1e9: the thesis's rule, a pass anywhere); ``--actuation p3at``: the scenarios on the
actuated P3-AT (latency, ramps, speed loop).
The filter's cost is printed beside its numpy reference's (``filter._safety_filter_reference``,
the filter as it was before it was compiled) on the same crowds.

``--doubt derived|derived-velocity|derived-read|assumed``: the rovers' heading doubt
(``AvoidanceConfig.heading_doubt``, :mod:`roverbed.avoidance.doubt`; ``derived-velocity``: derived,
no heading read from the track, ``chord_read`` off; ``derived-read``: that, the heading read from the
velocity whenever fast enough, ``carry_when_surer`` off; default: the filter's, assumed); ``--unsure-rad X``:
the doubt above which a rover keeps the centre's barriers in its first solve (``unsure_rad``;
default the filter's: 0 with the track's read, else 0.4 rad).

``--brute-force-max N``: the filter's neighbours found by comparing each rover with each up to N
heard (its ``BRUTE_FORCE_MAX``, 256), by a k-d tree past it (0: always the tree).

``--run-cost [--run-reps N]``: only ``avoid_swap20`` (seed 1) run in this process, warm, with the
filter and the deadlock breaker compiled and with their numpy references in their place: the
run's CPU time, each one's CPU time per call (best of N, default 3), and whether the two runs' logs
are the same, message for message.
"""

from __future__ import annotations

import argparse
import importlib.util
import warnings
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from msgspec.structs import replace as replace_spec

from roverbed.analysis.metrics import run_metrics
from roverbed.avoidance import AvoidanceConfig, Neighbours, safety_filter
from roverbed.avoidance.filter import _safety_filter_reference
from roverbed.runlog import read_log
from roverbed.sim import load_scenario, simulate
from roverbed.vehicles import P3AT

R0 = P3AT.footprint_radius_m


OFF_GOAL_M = 0.3   # "off its goal at the end": farther than this (three times the acceptance radius)


def _final_miss(log) -> tuple[float, int]:
    """The largest distance from a rover's last true position to its last waypoint, m, and how
    many rovers end farther than :data:`OFF_GOAL_M` from it (arrived or not: an arrived rover
    pushed away and not back counts)."""
    truth, plan = log.messages["/rover/truth"][-1], log.messages["/rover/plan"][0]
    wp = np.asarray(plan["waypoints"], dtype=float).reshape(len(plan["rover"]), -1, 2)
    goal = wp[np.arange(wp.shape[0]), np.asarray(plan["count"]) - 1]
    order = [list(truth["rover"]).index(i) for i in plan["rover"]]
    xy = np.stack([np.asarray(truth["x"], float)[order], np.asarray(truth["y"], float)[order]], 1)
    d = np.hypot(*(xy - goal).T)
    return float(d.max()), int((d > OFF_GOAL_M).sum())


def _scenario_rows(names, seeds, tmp: Path, *, delay=0.0, drop=0.0, halves=(True, False), duration=None,
                   band=None, actuation=None) -> None:
    print(f"{'scenario':<18}{'seeds':>6}{'collisions':>12}{'min sep m':>11}{'needed m':>10}{'not reached':>13}"
          f"{'not done':>10}{'last reach s':>14}{'end miss m':>12}{'off goal':>10}{'off: coll.':>12}"
          f"{'off: last s':>13}{'added s':>9}")
    for name in names:
        cols, seps, lost, undone, last, miss, off, cols0, last0 = [], [], [], [], [], [], [], [], []
        for seed in seeds:
            for on in halves:
                sc = load_scenario(f"avoid_{name}").with_seed(seed).with_avoidance(on)
                sc = replace(sc, avoidance=replace_spec(sc.avoidance, extra_delay_s=delay, drop_ratio=drop))
                if duration is not None:
                    sc = replace(sc, duration_s=duration)
                if actuation is not None:
                    sc = replace(sc, vehicle=replace_spec(sc.vehicle, actuation=actuation))
                if band is not None:
                    sc = replace(sc, controller=replace_spec(sc.controller, passing_band_m=band))
                need = 2 * R0 + sc.avoidance.margin_m
                path = tmp / f"{name}-{seed}-{on}.mcap"
                simulate(sc, path)
                log = read_log(path)
                m = run_metrics(log)
                arr = np.array([r["reached_time_s"] for r in m["rovers"].values()], dtype=float)
                done = np.array([r["arrival_time_s"] for r in m["rovers"].values()], dtype=float)
                if on:
                    cols.append(m["fleet"]["collisions"])
                    seps.append(m["fleet"]["min_separation_m"])
                    lost.append(int(np.isnan(arr).sum()))
                    undone.append(int(np.isnan(done).sum()))
                    last.append(np.nanmax(arr) if np.isfinite(arr).any() else np.nan)
                    m_end, n_off = _final_miss(log)
                    miss.append(m_end)
                    off.append(n_off)
                else:
                    cols0.append(m["fleet"]["collisions"])
                    last0.append(np.nanmax(arr) if np.isfinite(arr).any() else np.nan)
                path.unlink()
        nan = [np.nan] * len(seeds)
        last, last0, seps = np.array(last or nan), np.array(last0 or nan), np.array(seps or nan)
        added = np.nanmean(last - last0) if (np.isfinite(last) & np.isfinite(last0)).any() else np.nan
        print(f"{name:<18}{len(seeds):>6}{sum(cols) if cols else np.nan:>12}{np.nanmin(seps):>11.3f}{need:>10.3f}"
              f"{sum(lost) if lost else np.nan:>13}{sum(undone) if undone else np.nan:>10}{np.nanmax(last):>14.1f}"
              f"{max(miss) if miss else np.nan:>12.3f}"
              f"{sum(off) if off else np.nan:>10}"
              f"{sum(cols0) if cols0 else np.nan:>12}{np.nanmax(last0):>13.1f}{added:>9.1f}", flush=True)
        if lost:
            print(f"{'':<18}per seed: never reached {lost}, last reach {[round(float(x), 1) for x in last]}",
                  flush=True)


def _crowd(r: int, rng):
    side = np.sqrt(2.0 * r)
    p = rng.uniform(0.0, side, (r, 2))
    heading = rng.uniform(-np.pi, np.pi, r)
    v = 0.25 * np.stack([np.cos(heading), np.sin(heading)], 1)
    return p, heading, v


def _filter_cost(r: int, rng, reps: int, fn=safety_filter) -> float:
    p, heading, v = _crowd(r, rng)
    ids = np.arange(r)
    nb = Neighbours(ids, p, v, np.full(r, 0.05), np.full(r, R0))
    cmd = np.stack([np.full(r, 0.25), rng.uniform(-0.1, 0.1, r)], 1)
    side = np.sqrt(2.0 * r)
    cfg = AvoidanceConfig(area=(-0.5, side + 0.5, -0.5, side + 0.5))   # the crowd's floor: walls round it
    kw = dict(width_m=P3AT.effective_width_m, max_wheel_mps=0.7, radius=np.full(r, R0), max_speed_mps=0.7,
              neighbours=nb)
    fn(cfg, ids, p, heading, cmd, **kw)
    best = np.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        fn(cfg, ids, p, heading, cmd, **kw)
        best = min(best, time.perf_counter() - t0)
    return best / r


def _run_cost(reps: int) -> None:
    """``avoid_swap20`` (seed 1) in this process, warm, with the filter and the deadlock breaker as
    they are (compiled) and with their numpy references in their place: the run's CPU time and
    each one's per call (best of ``reps``), and whether the two runs' logs are the same, message for
    message (their values' reprs: the shortest that read back to the same floats)."""
    import roverbed.onboard as onboard
    from roverbed.avoidance import escape_update
    from roverbed.avoidance.filter import _escape_update_reference, _safety_filter_reference

    sc = load_scenario("avoid_swap20").with_seed(1)
    ways = {"compiled": (safety_filter, escape_update),
            "numpy reference": (_safety_filter_reference, _escape_update_reference)}
    best: dict[str, tuple] = {}
    truth = {}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(reps + 1):                       # the first round warms (loads the kernels)
            for name, (filt, esc) in ways.items():
                spent = {"filter": [0.0, 0], "breaker": [0.0, 0]}

                def timed(key, fn):
                    def call(*args, **kw):
                        t0 = time.process_time()
                        out = fn(*args, **kw)
                        spent[key][0] += time.process_time() - t0
                        spent[key][1] += 1
                        return out
                    return call

                onboard.safety_filter, onboard.escape_update = timed("filter", filt), timed("breaker", esc)
                try:
                    path = Path(tmp) / f"{rep}.mcap"
                    c0 = time.process_time()
                    res = simulate(sc, path)
                    cpu = time.process_time() - c0
                finally:
                    onboard.safety_filter, onboard.escape_update = safety_filter, escape_update
                if rep == 0:
                    truth[name] = read_log(path).messages
                elif name not in best or cpu < best[name][0]:
                    best[name] = (cpu, res.sim_time_s, *(v[0] / max(v[1], 1) for v in spent.values()))
                path.unlink()
    print(f"avoid_swap20 (seed 1) in one process, warm, CPU time (best of {reps}):")
    for name, (cpu, sim_s, f, b) in best.items():
        print(f"  {name:<16} run {cpu:6.2f} s ({sim_s / cpu:5.1f}x real time); filter {f * 1e6:6.0f} µs per "
              f"20-rover call, deadlock breaker {b * 1e6:5.0f} µs", flush=True)
    a, b = truth["compiled"], truth["numpy reference"]
    differ = sorted(t for t in a.keys() | b.keys() if repr(_plain(a.get(t))) != repr(_plain(b.get(t))))
    print(f"  the two runs' logs: {'every message the same' if not differ else 'DIFFERENT on ' + ', '.join(differ)}"
          f" ({sum(len(m) for m in a.values())} messages on {len(a)} topics)")


def _plain(v):
    """A log's messages as lists, dicts and scalars (arrays in full)."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, dict):
        return {k: _plain(w) for k, w in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(w) for w in v]
    return v


def _central_cost(r: int, rng) -> tuple[float, float]:
    """The Robotarium's single-integrator barrier certificate (its ``rps`` package's form, written
    out here): min Σ|u_i − u_d,i|² s.t. for every pair −2 Δp_ij·(u_i − u_j) ≤ γ h_ij³,
    h_ij = |Δp_ij|² − D², γ = 100 — one dense QP over all robots, solved by CVXOPT's ``qp`` with the
    Robotarium's settings (relative and feasibility tolerances 1e-2, at most 50 iterations); the
    commands scaled to the wheels' limit afterwards, as it does. Returns the solve's time, s, and
    the largest violation of a pair's row by the solution (a check that it solved)."""
    from cvxopt import matrix, solvers

    solvers.options.update({"show_progress": False, "reltol": 1e-2, "feastol": 1e-2, "maxiters": 50})
    p, _, v = _crowd(r, rng)
    ud = v.ravel()
    i, j = np.triu_indices(r, 1)
    dp = p[i] - p[j]
    h = (dp * dp).sum(1) - (2 * R0 + 0.1) ** 2
    a = np.zeros((i.size, 2 * r))
    rows = np.arange(i.size)
    a[rows, 2 * i], a[rows, 2 * i + 1] = -2 * dp[:, 0], -2 * dp[:, 1]
    a[rows, 2 * j], a[rows, 2 * j + 1] = 2 * dp[:, 0], 2 * dp[:, 1]
    b = 100.0 * h ** 3
    t0 = time.perf_counter()
    sol = solvers.qp(matrix(2.0 * np.eye(2 * r)), matrix(-2.0 * ud), matrix(a), matrix(b))
    u = np.array(sol["x"]).ravel().reshape(r, 2)
    u *= np.minimum(1.0, 0.7 / np.maximum(np.hypot(u[:, 0], u[:, 1]), 1e-12))[:, None]
    t = time.perf_counter() - t0
    x = np.array(sol["x"]).ravel()
    return t, float(np.max(a @ x - b) / np.abs(b).max())


def _set_doubt(doubt, unsure=None) -> None:
    """Every mission's filter with its heading doubt ``doubt`` ("derived", "assumed", or "derived-velocity": derived, no heading read from the track; "derived-read":
    derived, read whenever fast enough; None: as it is) and its unsure bound ``unsure`` (rad; None:
    as it is)."""
    from roverbed.schema.mission import AvoidanceSpec
    config = AvoidanceSpec.config
    change = {} if unsure is None else {"unsure_rad": unsure}
    if doubt is not None:
        change.update(heading_doubt="assumed" if doubt == "assumed" else "derived",
                      carry_when_surer=doubt in ("derived", "derived-velocity"), chord_read=doubt == "derived")
    if change:
        AvoidanceSpec.config = lambda self: replace(config(self), **change)


def add_doubt_args(ap) -> None:
    """``--doubt`` and ``--unsure-rad`` (the module doc; :func:`_set_doubt` applies them)."""
    ap.add_argument("--doubt", choices=("derived", "derived-velocity", "derived-read", "assumed"), default=None,
                    help="the heading doubt (AvoidanceConfig.heading_doubt; derived-velocity: derived, no heading "
                         "read from the track, chord_read off; derived-read: that and the heading read whenever "
                         "fast enough, carry_when_surer off; default: the filter's)")
    ap.add_argument("--unsure-rad", type=float, default=None,
                    help="the doubt above which a rover keeps the centre's barriers in its first solve "
                         "(AvoidanceConfig.unsure_rad; default: the filter's, 0 with the track's read, else 0.4 rad)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--scenarios", default="crossing4,swap20,random100")
    ap.add_argument("--cost-only", action="store_true")
    ap.add_argument("--delay", type=float, default=0.0, help="extra delay of the neighbours' states, s")
    ap.add_argument("--drop", type=float, default=0.0, help="fraction of the neighbours' updates lost")
    ap.add_argument("--no-cost", action="store_true")
    ap.add_argument("--no-central", action="store_true")
    ap.add_argument("--duration", type=float, default=None, help="run every scenario for this long, s")
    ap.add_argument("--passing-band", type=float, default=None,
                    help="[controller] passing_band_m, m (default: the mission's; 1e9: the thesis's rule)")
    ap.add_argument("--actuation", choices=("ideal", "p3at"), default=None,
                    help="the vehicle's [vehicle] actuation (default: the scenario's)")
    ap.add_argument("--run-cost", action="store_true",
                    help="only avoid_swap20's run time, the filter compiled and its numpy reference")
    ap.add_argument("--run-reps", type=int, default=3)
    ap.add_argument("--brute-force-max", type=int, default=None,
                    help="the filter's BRUTE_FORCE_MAX (neighbours heard up to which it compares each rover with "
                         "each, past which it asks a k-d tree)")
    add_doubt_args(ap)
    half = ap.add_mutually_exclusive_group()
    half.add_argument("--on-only", action="store_true")
    half.add_argument("--off-only", action="store_true")
    a = ap.parse_args()
    _set_doubt(a.doubt, a.unsure_rad)
    warnings.simplefilter("ignore", RuntimeWarning)   # a half not run: its columns NaN
    halves = (True,) if a.on_only else (False,) if a.off_only else (True, False)
    rng = np.random.default_rng(0)
    if a.delay or a.drop:
        print(f"network faults: extra delay {a.delay} s, {a.drop:.0%} of the updates lost")
    if a.off_only or a.no_cost:
        with tempfile.TemporaryDirectory() as tmp:
            _scenario_rows(a.scenarios.split(","), range(1, a.seeds + 1), Path(tmp), delay=a.delay, drop=a.drop,
                           halves=halves, duration=a.duration, band=a.passing_band, actuation=a.actuation)
        return
    if a.brute_force_max is not None:
        import roverbed.avoidance.filter as filter_module
        filter_module.BRUTE_FORCE_MAX = a.brute_force_max
    if a.run_cost:
        _run_cost(a.run_reps)
        return
    print("safety filter, per rover per call (k = 6 neighbours, best of repeats; its numpy reference beside it):")
    for r in (10, 100, 1000):
        reps = 50 if r < 1000 else 10
        same = np.random.default_rng()
        same.bit_generator.state = rng.bit_generator.state     # the same crowd for the reference
        t = _filter_cost(r, rng, reps)
        t_ref = _filter_cost(r, same, reps, _safety_filter_reference)
        print(f"  R = {r:>5}: {t * 1e6:8.2f} µs per rover (numpy reference {t_ref * 1e6:6.2f} µs)", flush=True)
    if not a.no_central:
        if importlib.util.find_spec("cvxopt") is None:
            print("central QP: not run (it takes CVXOPT, the Robotarium's solver: pip install -e '.[bench]')")
        else:
            print("central QP over all pairs (the Robotarium's barrier certificate, CVXOPT), whole fleet per step:")
            for r in (10, 20, 50, 100):
                t, worst = min(_central_cost(r, rng) for _ in range(3))
                print(f"  R = {r:>5}: {t * 1e3:8.1f} ms per step ({t / r * 1e6:.0f} µs per rover; "
                      f"largest row violation {worst:.1e} of the largest bound)", flush=True)
        print("  R =  1000: not run (499 500 pair constraints over 2000 variables: an 8 GB dense matrix)")
    if a.cost_only:
        return
    with tempfile.TemporaryDirectory() as tmp:
        _scenario_rows(a.scenarios.split(","), range(1, a.seeds + 1), Path(tmp), delay=a.delay, drop=a.drop,
                       halves=halves, duration=a.duration, band=a.passing_band)


if __name__ == "__main__":
    main()
