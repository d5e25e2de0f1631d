"""The main job: the thesis's experiments in simulation, one report.

``roverbed demo --out DIR`` runs every experiment, shows progress, prints the table that matters
and writes ``DIR/report.html`` (self-contained), its PNG figures and ``DIR/metrics.json``, shaped
``{experiment: {metric: {thesis, roverbed_thesis_mode, roverbed}}}``.

Each experiment is a *step*: a function of (Output, seed) returning a :class:`StepResult` — the
report section, its comparison rows and its detailed metrics.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from .._output import Output, _jsonable, format_table
from .._progress import Progress
from ..analysis.report import Section, comparison_rows, write_report
from ..igps.room import default_room
from . import sensor


@dataclass
class StepResult:
    section: Section
    comparison: dict[str, dict]
    details: dict = field(default_factory=dict)


def _same(thesis, value) -> dict:
    """A row where roverbed's two configurations coincide (the sensor does not depend on them)."""
    return {"thesis": thesis, "roverbed_thesis_mode": value, "roverbed": value}


def step_scatter(o: Output, seed: int) -> StepResult:
    from ..analysis import igps_figures

    room = default_room()
    res = sensor.scatter(room, sensor.default_point(room), seed=seed)
    m = res["metrics"]
    fig = o.save_figure(igps_figures.scatter_figure(res), "fig1-2_stationary_scatter")
    by = m["by_rate_hz"]
    comp = {"std_x_mm": _same(0.5848, m["std_x_mm"]), "std_y_mm": _same(0.1254, m["std_y_mm"]),
            "std_z_mm": _same(None, m["std_z_mm"]), "max_spread_mm": _same("< 3.2", m["max_spread_mm"]),
            "std_x_2hz_mm": _same(0.536, by["2"]["std_x_mm"]), "std_y_2hz_mm": _same(0.113, by["2"]["std_y_mm"]),
            "std_x_10hz_mm": _same(0.565, by["10"]["std_x_mm"]), "std_y_10hz_mm": _same(0.127, by["10"]["std_y_mm"])}
    notes = (f"A still receiver at ({', '.join(f'{v:g}' for v in m['point_m'])}) m in the default room, sampling "
             "for one minute at 2, 5 and 10 Hz. The scatter is elongated along x because the two transmitters' rays "
             "cross at a shallow angle there. roverbed averages the rotation noise over the revolutions of each "
             "sample as the error budget says, so its scatter grows with the rate more than the thesis's did.")
    return StepResult(Section("stationary_scatter", "Stationary scatter", "thesis Figure 1-2, 1.1.5", notes,
                              [fig] if fig else []), {"stationary_scatter": comp}, {"stationary_scatter": m})


def step_distance(o: Output, seed: int) -> StepResult:
    from ..analysis import igps_figures

    res = sensor.distance_test(default_room(), seed=seed)
    m = res["metrics"]
    fig = o.save_figure(igps_figures.distance_figure(res), "distance_test")
    comp = {"mean_error_mm": _same(2.0, m["mean_error_mm"]), "max_error_mm": _same(None, m["max_error_mm"]),
            "mean_error_vs_truth_mm": _same(None, m["mean_error_vs_truth_mm"])}
    notes = ("20 cm, 50 cm and 1 m along three lines at 0°, 45° and 90° to the transmitters' baseline, three "
             "trials each. As in the thesis the reference is a distance measured by hand between floor marks, with "
             "the receiver set over each mark by hand; the error against the true distance is the iGPS's own share.")
    return StepResult(Section("distance_test", "Distance test", "thesis 1.1.5", notes, [fig] if fig else []),
                      {"distance_test": comp}, {"distance_test": m})


def step_budget(o: Output, seed: int) -> StepResult:
    from ..analysis import igps_figures

    room = default_room()
    res = sensor.budget_report(room, sensor.default_point(room), 10.0)
    m = res["metrics"]
    fig = o.save_figure(igps_figures.budget_map_figure(res["maps"]), "error_budget_map")
    pe = m["position_error"]
    comp = {"rss_linear_mm": _same(0.04, m["rss_linear_receiver_mm"]),
            "rss_azimuth_arcsec": _same(2.99, m["rss_azimuth_arcsec"]),
            "rss_elevation_arcsec": _same(2.37, m["rss_elevation_arcsec"]),
            "rss_measurement_arcsec": _same(5.07, m["rss_measurement_arcsec"]),
            "total_two_transmitters_mm": _same("about 1", pe["thesis"]["total_mm"]),
            "total_four_transmitters_10hz_mm": _same(0.12, pe["four"]["total_mm"])}
    notes = ("Table 1.1's root-sum-square totals, and the budget propagated through the fix's geometry at the "
             "scatter point for the default room (two transmitters) and a four-transmitter room, at 10 Hz.")
    return StepResult(Section("error_budget", "Error budget", "thesis Table 1.1, 1.1.4", notes, [fig] if fig else []),
                      {"error_budget": comp}, {"error_budget": m})


STEPS: list[tuple[str, Callable[[Output, int], StepResult]]] = [
    ("stationary scatter (Figure 1-2)", step_scatter),
    ("distance test (1.1.5)", step_distance),
    ("error budget (Table 1.1)", step_budget),
]


def run_demo(*, out=None, seed: int = 1) -> int:
    o = Output(out if out is not None else "out/demo")
    t0 = time.perf_counter()
    comparison: dict[str, dict] = {}
    sections: list[Section] = []
    details: dict = {}
    with Progress(len(STEPS), "roverbed demo") as progress:
        for name, step in STEPS:
            progress.step(name)
            r = step(o, seed)
            comparison.update(r.comparison)
            sections.append(r.section)
            details.update(r.details)
            o.metrics = dict(comparison)
            o.write_metrics()  # after every step: nothing measured is lost if a later one fails
    elapsed = time.perf_counter() - t0
    (o.dir / "details.json").write_text(json.dumps(_jsonable(details), indent=1), encoding="utf-8")
    report = write_report(o.dir / "report.html", "roverbed: the thesis's experiments in simulation", comparison,
                          sections, subtitle=f"seed {seed}; {elapsed:.1f} s on this machine",
                          footer="Every number in the roverbed columns was computed by this run.")
    print(f"\nroverbed demo — the thesis against roverbed ({elapsed:.1f} s)")
    print(format_table([r for r in comparison_rows(comparison)],
                       ("experiment", "metric", "thesis", "roverbed (thesis config)", "roverbed")))
    print(f"\nwrote {report}, {o.dir / 'metrics.json'} and {len(o.figures)} figures")
    return 0

