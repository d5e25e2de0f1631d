"""The main job: the thesis's experiments in simulation, one report.

For now the demonstration covers the sensor (chapter 1): the stationary scatter, the distance test
and the error budget.
"""

from __future__ import annotations

import time

from .._output import Output, format_table
from ..igps.room import default_room
from . import sensor


def run_demo(*, out=None, seed: int = 1) -> int:
    from ..analysis import igps_figures

    room = default_room()
    o = Output(out)
    t0 = time.perf_counter()
    steps = [("stationary scatter (Figure 1-2)", lambda: sensor.scatter(room, sensor.default_point(room), seed=seed)),
             ("distance test (1.1.5)", lambda: sensor.distance_test(room, seed=seed)),
             ("error budget (Table 1.1)", lambda: sensor.budget_report(room, sensor.default_point(room), 10.0))]
    results = {}
    for k, (name, step) in enumerate(steps, start=1):
        print(f"[{k}/{len(steps)}] {name} ...", flush=True)
        results[name] = step()
    sc = results[steps[0][0]]
    dt = results[steps[1][0]]
    bu = results[steps[2][0]]
    o.add_metrics(sc["metrics"], "stationary_scatter")
    o.add_metrics(dt["metrics"], "distance_test")
    o.add_metrics(bu["metrics"], "error_budget")
    o.save_figure(igps_figures.scatter_figure(sc), "fig1-2_stationary_scatter")
    o.save_figure(igps_figures.distance_figure(dt), "distance_test")
    s5 = sc["metrics"]
    pe = bu["metrics"]["position_error"]
    rows = [("scatter std x at 5 Hz, mm", 0.5848, s5["std_x_mm"]),
            ("scatter std y at 5 Hz, mm", 0.1254, s5["std_y_mm"]),
            ("scatter max spread, mm", "< 3.2", s5["max_spread_mm"]),
            ("distance test mean |error|, mm", 2.0, dt["metrics"]["mean_error_mm"]),
            ("  of which the iGPS's own (vs truth), mm", "", dt["metrics"]["mean_error_vs_truth_mm"]),
            ("budget total, 2 transmitters, mm", "about 1", pe["thesis"]["total_mm"]),
            ("budget total, 4 transmitters at 10 Hz, mm", 0.12, pe["four"]["total_mm"])]
    print(f"\nroverbed demo — thesis vs roverbed ({time.perf_counter() - t0:.1f} s)")
    print(format_table(rows, ("figure", "thesis", "roverbed")))
    if o.dir is not None:
        print(f"\nwrote {o.dir}/metrics.json and {len(o.figures)} figures")
    return 0
