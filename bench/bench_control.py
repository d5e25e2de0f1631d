"""Throughput of one loop tick (controller step + vehicle step) for 1 and 1000 rovers.

Prints the median latency of a tick, ticks per second, rover-ticks per second, and the real-time
factor of a 20 Hz loop (ticks per second / 20) for the controller alone, the vehicle alone and both.
"""

from __future__ import annotations

import time

import numpy as np

from roverbed.control import ControllerConfig, Plan, controller_step, start_plan
from roverbed.vehicles import SkidSteer

LOOP_HZ = 20.0


def _time(fn, repeats: int) -> float:
    """Median seconds per call over ``repeats`` batches of calls."""
    fn()
    samples = []
    for _ in range(repeats):
        n = 50
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        samples.append((time.perf_counter() - t0) / n)
    return float(np.median(samples))


def bench(b: int) -> list[tuple]:
    rng = np.random.default_rng(0)
    car = SkidSteer()
    cfg = ControllerConfig()
    starts = np.column_stack([rng.uniform(0, 10, b), rng.uniform(0, 10, b), rng.uniform(-np.pi, np.pi, b)])
    wps = rng.uniform(0, 10, (b, 8, 2))
    plan = Plan(wps, np.full(b, 8))
    state = car.initial_state(starts, rng)
    ps = start_plan(plan, starts[:, :2])
    out, ps = controller_step(cfg, plan, ps, state[:, :2], state[:, 2])
    cmd = out.command
    box = {"state": state, "ps": ps}

    def ctl():
        controller_step(cfg, plan, box["ps"], box["state"][:, :2], box["state"][:, 2])

    def veh():
        car.step(box["state"], cmd, 1 / LOOP_HZ, rng)

    def tick():
        o, box["ps"] = controller_step(cfg, plan, box["ps"], box["state"][:, :2], box["state"][:, 2])
        box["state"] = car.step(box["state"], o.command, 1 / LOOP_HZ, rng)

    rows = []
    for name, fn in (("controller_step", ctl), ("vehicle step", veh), ("controller + vehicle", tick)):
        s = _time(fn, 15)
        rows.append((b, name, s * 1e6, 1 / s, b / s, 1 / s / LOOP_HZ))
    return rows


def main() -> None:
    rows = bench(1) + bench(1000)
    head = ("rovers", "stage", "median µs/tick", "ticks/s", "rover-ticks/s", "real-time × at 20 Hz")
    widths = [8, 22, 16, 12, 15, 22]
    print("  ".join(h.ljust(w) for h, w in zip(head, widths)))
    for r in rows:
        cells = [str(r[0]), r[1], f"{r[2]:.1f}", f"{r[3]:.0f}", f"{r[4]:.3g}", f"{r[5]:.0f}"]
        print("  ".join(c.ljust(w) for c, w in zip(cells, widths)))


if __name__ == "__main__":
    main()
