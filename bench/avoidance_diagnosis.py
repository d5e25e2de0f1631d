"""Where the rovers that never reach their goals stand, and whether the filter's heading doubt
covers the true heading error: one scenario over seeds, the lockstep simulator with collision
avoidance on, the filter's inputs and outputs recorded at every fifth control tick (4 Hz).

* Classes of the rovers that never came within 0.3 m of their goals (``reached_time_s`` NaN), by
  where each stood at the end: ``done far`` (its plan done farther than that), ``nearer`` (came
  more than 0.5 m nearer in the last 100 s: late, not locked), and, "frozen" (less than 0.3 m
  travelled in the last 50 s), ``wall`` (its centre within 0.9 m of a wall or 0.5 m of a blind
  disc; ``wall, heading lost`` where its heading estimate is more than 30° off the truth),
  ``knot`` (another rover not done within 1.3 m), ``frozen`` (the rest); not frozen, ``moving``
  (``on detours`` where the deadlock breaker's sub-goal was set for more than 30 % of the last
  50 s). Each such rover is printed with its end's figures: ``doubt`` the heading doubt the
  filter was given (:mod:`roverbed.avoidance.doubt`; ``--doubt assumed``: ``heading_error_rad +
  turn_error_ratio · turned``; at most π), ``boxed`` /
  ``blocked`` / ``detour`` the fractions of its last 50 s the filter found no command meeting
  every barrier, turned it right out of a standoff, or it drove to a detour's sub-goal.
* Turning on the spot: how far the vehicle model moves a P3-AT's centre while it turns where it
  stands (printed first).
* Doubt coverage: over every recorded rover-sample, how often the true heading error (the
  estimate against ``/rover/truth``) exceeds the doubt, for rovers on their way and parked, and for
  those whose heading was just read from the estimated velocity, from their own track (the
  chord of their fixes) or carried on by their commands (``OnboardState.heading_source``); how many samples on the way had a doubt over the unsure bound
  (``AvoidanceConfig.unsure_above_rad``: 0 with the track's read, else 0.4 rad; the filter then keeps the centre's barriers in
  its first solve), over 0.4 rad or at π; and how many of the samples
  on the way were blocked (turned right out of a standoff), boxed, on a detour, or commanded slower
  than 0.05 m/s; and, for headings read on the way (from the velocity, from the track), by the
  estimated speed, the true error's 99.9th percentile beside the doubt's median.

    python bench/avoidance_diagnosis.py [--scenario random100] [--seeds 1,2,3] [--delay S --drop P] [--actuation p3at]
        [--doubt derived|derived-velocity|derived-read|assumed]
"""

from __future__ import annotations

import argparse
import tempfile
from collections import Counter
from dataclasses import replace
import sys
from pathlib import Path

import numpy as np
from msgspec.structs import replace as replace_spec

import roverbed.onboard as onboard
import roverbed.sim.lockstep as lockstep
from roverbed.analysis.metrics import run_metrics
from roverbed.runlog import read_log
from roverbed.sim import load_scenario, simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_avoidance import _set_doubt, add_doubt_args  # noqa: E402  (the same --doubt and --unsure-rad)

EVERY = 5          # record every fifth control tick
SPEED_BANDS = ((0.05, 0.08), (0.08, 0.12), (0.12, 0.2), (0.2, 0.3))


def _record(sc, path: Path) -> dict:
    """Run ``sc`` into ``path`` with the avoidance's inputs and outputs recorded (module doc)."""
    rec = {k: [] for k in ("tick", "doubt", "infeasible", "blocked", "detour", "pos", "heading", "turned", "done",
                           "command", "speed", "source")}
    last = {}
    filt, avoid = onboard.safety_filter, lockstep.onboard_avoid

    def safety_filter(cfg, ids, position, heading, command, **kw):
        res = filt(cfg, ids, position, heading, command, **kw)
        det = kw.get("detour")
        last.update(doubt=np.array(kw["heading_error_rad"]), infeasible=res.infeasible.copy(),
                    blocked=res.blocked.copy(), detour=None if det is None else np.array(det))
        return res

    n = [0]

    def onboard_avoid(config, av, before, state, out, nb, dt, goal=None):
        st, o = avoid(config, av, before, state, out, nb, dt, goal=goal)
        n[0] += 1
        if n[0] % EVERY == 0 and o.ran.all():
            rec["tick"].append(n[0])
            for k in ("doubt", "infeasible", "blocked"):
                rec[k].append(last[k])
            rec["detour"].append(last["detour"] if last["detour"] is not None else np.full((o.ran.size, 2), np.nan))
            rec["pos"].append(np.array(o.position))
            rec["heading"].append(np.array(o.heading))
            rec["turned"].append(np.array(st.turned))
            rec["done"].append(np.array(o.done, dtype=bool))
            rec["command"].append(np.array(o.command))
            rec["speed"].append(np.hypot(o.velocity[:, 0], o.velocity[:, 1]))
            rec["source"].append(np.zeros(o.ran.size, np.int8) if st.heading_source is None
                                 else np.array(st.heading_source))
        return st, o

    onboard.safety_filter, lockstep.onboard_avoid = safety_filter, onboard_avoid
    try:
        simulate(sc, path)
    finally:
        onboard.safety_filter, lockstep.onboard_avoid = filt, avoid
    return {k: np.array(v) for k, v in rec.items()}


def _truth(log, ids):
    tr = log.messages["/rover/truth"]
    order = [list(tr[0]["rover"]).index(i) for i in ids]
    t = np.array([m["t"] for m in tr])
    xy = np.stack([np.array([np.asarray(m["x"], float)[order] for m in tr]),
                   np.array([np.asarray(m["y"], float)[order] for m in tr])], axis=2)
    head = np.array([np.asarray(m["heading"], float)[order] for m in tr])
    return t, xy, head


def _wrap(a):
    return np.abs((a + np.pi) % (2 * np.pi) - np.pi)


def diagnose(sc, path: Path) -> tuple[list[str], dict]:
    rec = _record(sc, path)
    log = read_log(path)
    plan = log.messages["/rover/plan"][0]
    ids = list(plan["rover"])
    wp = np.asarray(plan["waypoints"], dtype=float).reshape(len(ids), -1, 2)
    goal = wp[np.arange(len(ids)), np.asarray(plan["count"]) - 1]
    m = run_metrics(log)
    reached = {int(k): v["reached_time_s"] for k, v in m["rovers"].items()}
    t, xy, head = _truth(log, ids)
    # the recorded ticks' instants (the first tick at 0) and the truth sampled at them
    t_rec = (rec["tick"] - 1) * float(log.messages["/run"][0]["loop_period_s"])
    err = _wrap(rec["heading"] - head[np.clip(np.searchsorted(t, t_rec - 1e-9), 0, len(t) - 1)])
    cfg = sc.avoidance_resolved.config()
    classes = []
    for i, rid in enumerate(ids):
        if np.isfinite(reached[rid]):
            continue
        dg = np.hypot(*(xy[:, i] - goal[i]).T)
        i50, i100 = np.searchsorted(t, t[-1] - 50), np.searchsorted(t, t[-1] - 100)
        travel = np.hypot(*np.diff(xy[i50:, i], axis=0).T).sum()
        end = xy[-1, i]
        wall = np.inf if cfg.area is None else min(end[0] - cfg.area[0], cfg.area[1] - end[0], end[1] - cfg.area[2],
                                                   cfg.area[3] - end[1])
        disc = min([np.hypot(*(end - np.array(d[:2]))) - d[2] for d in cfg.keep_out] or [np.inf])
        others = np.arange(len(ids)) != i
        gap = np.hypot(*(xy[-1, others] - end).T)
        near = gap < 1.3
        stuck_near = int((near & ~rec["done"][-1, others]).sum())
        last = t_rec >= t_rec[-1] - 50
        on_detour = float(np.isfinite(rec["detour"][last, i, 0]).mean())
        if rec["done"][-1, i]:
            c = "done far"
        elif dg[i100] - dg[-1] > 0.5:
            c = "nearer"
        elif travel < 0.3 and (wall < 0.9 or disc < 0.5):
            c = "wall, heading lost" if err[-1, i] > np.radians(30) else "wall"
        elif travel < 0.3:
            c = "knot" if stuck_near else "frozen"
        else:
            c = "moving, on detours" if on_detour > 0.3 else "moving"
        classes.append(c)
        print(f"  rover {rid:>3} {c:<19} {dg[-1]:5.2f} m from its goal, travelled {travel:5.2f} m in 50 s; "
              f"wall {wall:4.2f} m, disc {disc:5.2f} m, nearest rover {gap.min():4.2f} m; heading off {np.degrees(err[-1, i]):5.1f}°, doubt "
              f"{np.degrees(rec['doubt'][-1, i]):5.1f}°; boxed {rec['infeasible'][last, i].mean():.2f}, blocked "
              f"{rec['blocked'][last, i].mean():.2f}, detour {on_detour:.2f}", flush=True)
    driving = ~rec["done"]
    over = err > rec["doubt"]
    cover = {"samples": int(over.size), "on its way": int(driving.sum()), "over, on its way": int((over & driving).sum()),
             "over, parked": int((over & ~driving).sum()),
             "over, on its way, read from velocity": int((over & driving & (rec["source"] == 1)).sum()),
             "over, on its way, read from the track": int((over & driving & (rec["source"] == 2)).sum()),
             "over, on its way, carried": int((over & driving & (rec["source"] == 0)).sum()),
             "on its way, read from velocity": int((driving & (rec["source"] == 1)).sum()),
             "on its way, read from the track": int((driving & (rec["source"] == 2)).sum()),
             "over by 0.3 rad, on its way": int(((err > rec["doubt"] + 0.3) & driving).sum()),
             # how large the doubt is on the way: unsure (the centre's barriers in the first solve), at π
             "doubt over the unsure bound, on its way": int(((rec["doubt"] > cfg.unsure_above_rad)
                                                              & driving).sum()),
             "doubt over 0.4 rad, on its way": int(((rec["doubt"] > 0.4) & driving).sum()),
             "doubt at pi, on its way": int(((rec["doubt"] >= np.pi - 1e-9) & driving).sum()),
             # where the time on the way goes: samples on the way blocked, boxed, on a detour, slower than 0.05 m/s
             "blocked": int((rec["blocked"] & driving).sum()), "boxed": int((rec["infeasible"] & driving).sum()),
             "on a detour": int((np.isfinite(rec["detour"][..., 0]) & driving).sum()),
             "commanded below 0.05 m/s": int(((rec["command"][..., 0] < 0.05) & driving).sum())}
    # headings read from the velocity on the way, by the estimated speed: how many, the true error's
    # 99.9th percentile, the doubt's median (kept as lists: the seeds' samples pooled in main)
    for source, name in ((1, "velocity"), (2, "track")):
        read = driving & (rec["source"] == source)
        for lo, hi in SPEED_BANDS:
            m = read & (rec["speed"] >= lo) & (rec["speed"] < hi)
            cover[f"read {lo}-{hi} m/s from the {name}"] = (err[m].tolist(), rec["doubt"][m].tolist())
    return classes, cover


def spin_drift() -> dict:
    """How far a P3-AT's centre moves while it turns on the spot (V = 0, ΔV = ±0.7 m/s, the sign
    changed every 2 s, for 20 s), the largest of four rovers, m, for each of ``SkidSteer``'s models
    (its speed loop's errors act on both sides)."""
    from roverbed.vehicles.skid_steer import MODELS, SkidSteer

    out = {}
    for model in MODELS:
        v = SkidSteer(model=model)
        s = v.initial_state(np.zeros((4, 3)), np.random.default_rng(1))
        far = 0.0
        for k in range(400):
            s = v.move(s, np.tile([0.0, 0.7 if (k // 40) % 2 == 0 else -0.7], (4, 1)), 0.05)
            far = max(far, float(np.hypot(s[:, 0], s[:, 1]).max()))
        out[model] = round(far, 4)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="random100")
    ap.add_argument("--seeds", default="1")
    ap.add_argument("--delay", type=float, default=0.0)
    ap.add_argument("--drop", type=float, default=0.0)
    ap.add_argument("--actuation", choices=("ideal", "p3at"), default=None,
                    help="the vehicle's [vehicle] actuation (default: the scenario's)")
    add_doubt_args(ap)
    a = ap.parse_args()
    _set_doubt(a.doubt, a.unsure_rad)
    print(f"a rover turning on the spot for 20 s: its centre moved up to {spin_drift()} m")
    total, cover_all, pooled = Counter(), Counter(), {}
    with tempfile.TemporaryDirectory() as tmp:
        for seed in [int(s) for s in a.seeds.split(",")]:
            sc = load_scenario(f"avoid_{a.scenario}").with_seed(seed).with_avoidance(True)
            sc = replace(sc, avoidance=replace_spec(sc.avoidance, extra_delay_s=a.delay, drop_ratio=a.drop))
            if a.actuation is not None:
                sc = replace(sc, vehicle=replace_spec(sc.vehicle, actuation=a.actuation))
            print(f"avoid_{a.scenario} seed {seed}:", flush=True)
            classes, cover = diagnose(sc, Path(tmp) / f"{seed}.mcap")
            total.update(classes)
            bands = {k: cover.pop(k) for k in list(cover) if k.startswith("read ")}
            cover_all.update(cover)
            for k, (e, d) in bands.items():
                pooled.setdefault(k, ([], []))
                pooled[k][0].extend(e)
                pooled[k][1].extend(d)
            print(f"  never reached {len(classes)}: {dict(Counter(classes))}; true heading error beyond the doubt: "
                  f"{cover}", flush=True)
    print(f"all seeds: never reached {sum(total.values())}: {dict(total)}")
    print(f"  true heading error beyond the doubt: {dict(cover_all)}")
    print("  headings read on the way (from the velocity, from the track), by estimated speed: samples, true error's 99.9th "
          "percentile, the doubt's median (rad)")
    for k, (e, d) in pooled.items():
        if e:
            print(f"    {k}: {len(e)}, {np.percentile(e, 99.9):.3f}, {np.median(d):.3f}")


if __name__ == "__main__":
    main()
