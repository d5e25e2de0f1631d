"""Collision avoidance live: the shipped crossing and swap missions run by `roverbed live` (router,
world, rover programs and base as processes on this machine), every rover avoiding the others from
the states the base relays (signed), with a fraction of them dropped at random in each rover
program; collisions, the smallest centre distance, the rovers that never reached their goals
(``reached_time_s``: within 0.3 m) and the plans not done, read from the base's log (the world's
true poses), per seed (the mission's seed: the room's errors, the receivers' noise, the
vehicles' disturbances).

    python bench/bench_avoidance_live.py [--scenarios crossing4,swap20] [--seeds 3] [--loss 0.1]
                                         [--per-process 1,5]

``--per-process``: rovers per rover program, one figure per scenario (default 1 for crossing4,
5 for swap20: 4 programs of 5 batched rovers on this 2-core machine; a program's own rovers see
each other's estimates of the same step, the others' through the base). Each run takes the
mission's time plus about 10 s of start-up; run it on an idle machine (the loops run on the wall
clock).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import re
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np
import tomli_w

from roverbed.cli import main as roverbed
from roverbed.sim.scenario import SCENARIOS_DIR
from roverbed.vehicles import P3AT


def _run(name: str, seed: int, loss: float, per_process: int, tmp: Path) -> dict:
    data = tomllib.loads((SCENARIOS_DIR / f"avoid_{name}.toml").read_text())
    data["seed"] = seed
    mission = tmp / f"{name}-{seed}.toml"
    mission.write_text(tomli_w.dumps(data))
    out = tmp / f"{name}-{seed}"
    t0 = time.monotonic()
    with contextlib.redirect_stdout(io.StringIO()):
        rc = roverbed(["live", str(mission), "--out", str(out), "--neighbour-loss", str(loss),
                       "--per-process", str(per_process), "--lead", "3"])
    m = json.loads((out / "metrics.json").read_text())
    arrival = np.array([r["reached_time_s"] for r in m["rovers"].values()], dtype=float)
    done = np.array([r["arrival_time_s"] for r in m["rovers"].values()], dtype=float)
    dropped = sum(json.loads(re.findall(r"roverbed-stats (\{.*\})", p.read_text())[-1]).get("neighbours_dropped", 0)
                  for p in (out / "logs").glob("rover*.log"))
    return {"rc": rc, "collisions": m["fleet"]["collisions"], "min_sep": m["fleet"]["min_separation_m"],
            "lost": int(np.isnan(arrival).sum()), "undone": int(np.isnan(done).sum()), "last": float(np.nanmax(arrival)) if np.isfinite(arrival).any()
            else float("nan"), "dropped": dropped, "wall": time.monotonic() - t0, "margin": data["avoidance"]["margin_m"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="crossing4,swap20")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--loss", type=float, default=0.1, help="fraction of relayed neighbour states dropped")
    ap.add_argument("--per-process", default=None, help="rovers per program, one per scenario (default 1,5)")
    a = ap.parse_args()
    names = a.scenarios.split(",")
    per = [int(x) for x in a.per_process.split(",")] if a.per_process else [1 if n == "crossing4" else 5 for n in names]
    need = 2 * P3AT.footprint_radius_m
    print(f"live, {a.loss:.0%} of the relayed neighbour states dropped; seeds 1–{a.seeds}")
    print(f"{'scenario':<12}{'per prog.':>10}{'seed':>6}{'exit':>6}{'collisions':>12}{'min sep m':>11}"
          f"{'needed m':>10}{'not reached':>13}{'not done':>10}{'last reach s':>14}{'dropped':>9}{'wall s':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        for name, k in zip(names, per):
            rows = []
            for seed in range(1, a.seeds + 1):
                r = _run(name, seed, a.loss, k, Path(tmp))
                rows.append(r)
                print(f"{name:<12}{k:>10}{seed:>6}{r['rc']:>6}{r['collisions']:>12}{r['min_sep']:>11.3f}"
                      f"{need + r['margin']:>10.3f}{r['lost']:>13}{r['undone']:>10}{r['last']:>14.1f}{r['dropped']:>9}"
                      f"{r['wall']:>8.0f}",
                      flush=True)
            print(f"{name:<12}{'all':>10}{len(rows):>6}{max(r['rc'] for r in rows):>6}"
                  f"{sum(r['collisions'] for r in rows):>12}{min(r['min_sep'] for r in rows):>11.3f}"
                  f"{need + rows[0]['margin']:>10.3f}{sum(r['lost'] for r in rows):>13}"
                  f"{sum(r['undone'] for r in rows):>10}{max(r['last'] for r in rows):>14.1f}", flush=True)


if __name__ == "__main__":
    main()
