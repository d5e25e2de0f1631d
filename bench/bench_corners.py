"""Corners: the octagon's cross-track RMS, roverbed configuration against the thesis configuration,
over seeds 1–5, with the vehicle's actuation (acceleration ramps; latency and speed loop as shipped: none) on in both;
and the ±30°/±45° line transients, both signs.

Rows: the thesis configuration as shipped (its waypoint switch on passing); the roverbed
configuration as shipped (turn anticipation, ``controller.turn_radius_m``); the roverbed
configuration with anticipation off; and, for the record, each with the ideal vehicle.
Target: roverbed / thesis ≤ 0.5 on the median of the 5 seeds.

    python bench/bench_corners.py [--seeds N] [--lines]
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import copy
import sys
import tempfile
import tomllib
from pathlib import Path

import numpy as np

from roverbed.analysis.metrics import run_metrics
from roverbed.runlog import read_log
from roverbed.sim import scenario_from_dict, simulate
from roverbed.sim.scenario import SCENARIOS_DIR


def shipped(name: str) -> dict:
    return tomllib.loads((SCENARIOS_DIR / f"{name}.toml").read_text(encoding="utf-8"))


def metrics(data: dict, seed: int) -> dict:
    d = copy.deepcopy(data)
    d["seed"] = seed
    with tempfile.TemporaryDirectory() as tmp:
        simulate(scenario_from_dict(d, d["name"]), Path(tmp) / "run.mcap")
        return run_metrics(read_log(Path(tmp) / "run.mcap"))["rovers"]["1"]


def variant(name: str, *, actuation: str | None = None, anticipation: bool | None = None, start_deg=None) -> dict:
    d = shipped(name)
    if actuation is not None:
        d.setdefault("vehicle", {})
        d["vehicle"] = {k: v for k, v in d["vehicle"].items() if k == "model"} | {"actuation": actuation}
    if anticipation is False:
        d["controller"].pop("turn_radius_m", None)
    if start_deg is not None:
        r = d["rover"][0]
        r["start"] = [r["start"][0], r["start"][1], start_deg]
    return d


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--lines", action="store_true", help="also the ±30°/±45° line transients")
    ap.add_argument("--ideal", action="store_true", help="also the ideal vehicle's rows")
    a = ap.parse_args(argv)
    seeds = range(1, a.seeds + 1)
    rows = [("thesis config, p3at actuation", variant("octagon_thesis", actuation="p3at")),
            ("roverbed config, p3at, anticipation", variant("octagon_roverbed", actuation="p3at")),
            ("roverbed config, p3at, no anticipation", variant("octagon_roverbed", actuation="p3at",
                                                               anticipation=False))]
    if a.ideal:
        rows += [("thesis config, ideal vehicle", variant("octagon_thesis", actuation="ideal")),
                 ("roverbed config, ideal, anticipation", variant("octagon_roverbed", actuation="ideal"))]
    print(f"octagon cross-track RMS (mm), seeds {seeds.start}-{seeds.stop - 1}; max |d| and closure (mm) medians")
    med = {}
    for label, data in rows:
        ms = [metrics(data, s) for s in seeds]
        rms = np.array([m["crosstrack_rms_m"] for m in ms]) * 1e3
        med[label] = float(np.median(rms))
        print(f"  {label:<42} " + " ".join(f"{x:6.1f}" for x in rms) + f"  | median {med[label]:6.1f}"
              f"  max {np.median([m['crosstrack_max_m'] for m in ms]) * 1e3:6.1f}"
              f"  closure {np.median([m['closure_error_m'] for m in ms]) * 1e3:5.1f}"
              f"  settle {np.median([m['settling_time_s'] for m in ms]):5.2f} s", flush=True)
    t = med[rows[0][0]]
    for label in (rows[1][0], rows[2][0]):
        print(f"ratio {label} / thesis: {med[label] / t:.2f} (target <= 0.50)")
    if a.lines:
        print("line transients, p3at actuation: settling (1 cm band) s / overshoot mm / max |d| mm, medians")
        for name in ("line30", "line45"):
            for conf in ("thesis", "roverbed"):
                base = shipped(f"{name}_{conf}")
                for sign in (1, -1):
                    start = sign * abs(base["rover"][0]["start"][2])
                    ms = [metrics(variant(f"{name}_{conf}", actuation="p3at", start_deg=start), s) for s in seeds]
                    print(f"  {name} {conf:<9} start {start:+5.0f}°: "
                          f"{np.median([m['settling_time_s'] for m in ms]):5.2f} s  "
                          f"{np.median([m['overshoot_m'] for m in ms]) * 1e3:5.1f}  "
                          f"{np.median([m['crosstrack_max_m'] for m in ms]) * 1e3:6.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
