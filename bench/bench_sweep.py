"""`roverbed sweep` on this machine: a 200-cell sweep on one worker and on two, its wall time,
rate and speed-up (target: two workers ≥ 1.8× one), with the CPU time spent and the machine's
load beside them (a shared machine's wall times are not an idle machine's).

The sweep: ``line30_roverbed`` (its own 40 s, or cut to ``--duration`` s: with 4-s cells the
fixed costs outside the cells weigh most), ``controller.speed_mps`` at four values × seeds 1–50.
Each run is the command ``roverbed sweep`` in a process of its own, as a user runs it (imports,
the pool's start-up and the compiled code's first calls included in its wall and CPU times):
``--workers 1`` runs the cells in that process, ``--workers 2`` on a process pool. ``--ray``
also runs it on a local Ray instance of two CPUs. The tables of all the runs are compared: the
same cells give the same numbers.

    python bench/bench_sweep.py [--seeds 50] [--duration 4] [--ray]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import tomli_w

SPEEDS = [0.2, 0.25, 0.3, 0.35]


def _one(spec: Path, out: Path, args: list[str]) -> dict:
    """``roverbed sweep`` as a user runs it, in a process of its own (imports, pool start-up and
    all): its wall time, the CPU time of it and its workers, and what the cells spent."""
    load0 = os.getloadavg()[0]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "roverbed.cli", "sweep", str(spec), "--out", str(out), *args],
                   check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    cells = [json.loads(p.read_text()) for p in sorted((out / "cells").glob("*.json"))]
    return {"wall": wall, "cpu": cpu, "cells_cpu": sum(c["cpu_s"] for c in cells), "cells": len(cells),
            "failed": sum("error" in c for c in cells), "load": (load0 + os.getloadavg()[0]) / 2,
            "table": (out / "results.csv").read_text()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=50, help="seeds 1..N per speed (default 50: 200 cells)")
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated seconds per cell (default: the scenario's own, 40)")
    ap.add_argument("--ray", action="store_true", help="also on a local Ray instance of two CPUs")
    a = ap.parse_args(argv)
    n = len(SPEEDS) * a.seeds
    length = "the scenario's own length" if a.duration is None else f"{a.duration:g} s"
    print(f"sweep: line30_roverbed, {length} per cell, {len(SPEEDS)} speeds x {a.seeds} seeds = {n} cells; "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at the start")
    runs = {}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        spec = tmp / "sweep.toml"
        spec.write_text(tomli_w.dumps({"name": "bench", "scenarios": ["line30_roverbed"],
                                       "seeds": {"first": 1, "last": a.seeds},
                                       "grid": {"controller.speed_mps": SPEEDS},
                                       **({} if a.duration is None else {"set": {"duration_s": a.duration}})}))
        engines = [("1 worker", ["--workers", "1"]), ("2 workers", ["--workers", "2"])]
        if a.ray:
            engines.append(("Ray, 2 CPUs", ["--ray", "local", "--workers", "2"]))
        for name, args in engines:
            r = runs[name] = _one(spec, tmp / name.replace(" ", "_").replace(",", ""), args)
            whose = "the driver's alone (Ray's workers are not its children)" if "--ray" in args else "in all"
            print(f"{name:12s}: {r['wall']:6.1f} s wall, {r['cells'] / r['wall']:5.2f} cells/s; CPU {r['cpu']:6.1f} s "
                  f"{whose} ({r['cells_cpu']:.1f} s in the cells, {1e3 * r['cells_cpu'] / r['cells']:.0f} ms a cell); "
                  f"{r['failed']} failed; mean load {r['load']:.2f}")
    one, two = runs["1 worker"], runs["2 workers"]
    print(f"speed-up, 2 workers over 1: {one['wall'] / two['wall']:.2f}x wall (target >= 1.8x); "
          f"the two workers busy {two['cells_cpu'] / (2 * two['wall']):.0%} of the wall time in cells; "
          f"CPU per cell {1e3 * two['cells_cpu'] / two['cells']:.0f} ms against {1e3 * one['cells_cpu'] / one['cells']:.0f} "
          f"ms on one")
    # what an idle machine would show, from CPU times: one worker is one busy process (its wall =
    # its CPU); two workers spend their run's CPU outside the cells (imports, checks, the results)
    # one after another, and the cells' CPU on two cores side by side
    serial = two["cpu"] - two["cells_cpu"]
    idle_two = serial + two["cells_cpu"] / 2
    print(f"from CPU times (an idle machine): 1 worker {one['cpu']:.1f} s, 2 workers {serial:.1f} s outside the "
          f"cells + {two['cells_cpu']:.1f}/2 s in them = {idle_two:.1f} s: speed-up {one['cpu'] / idle_two:.2f}x")
    same = all(r["table"] == one["table"] for r in runs.values())
    print(f"tables: {'identical' if same else 'DIFFERENT'} across {', '.join(runs)}")
    print(f"load average at the end {os.getloadavg()[0]:.2f} (a load above {os.cpu_count()} means other work "
          f"shared these CPUs)")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
