"""Reports from run logs: ``roverbed report LOG… --out DIR``, and the rover experiments of the demo.

Everything here is computed from the logs — metrics by :mod:`roverbed.analysis.metrics`, figures
by :mod:`roverbed.analysis.sim_figures` — so a recorded real run gets the same report as a
simulated one. Logs of the same experiment in its two configurations, named
``<experiment>_thesis`` and ``<experiment>_roverbed`` (the scenario name in the log), form one row
group of the comparison; any other log is an experiment of its own, shown in the roverbed column.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from .._output import Output, format_table
from .._validate import InputError
from ..analysis.metrics import DEFAULT_BAND_M, SETTLING_FRACTIONS, extract_track, run_metrics, settling_times
from ..analysis.report import Section, Table, comparison_rows, write_report
from ..runlog import read_log
from .run import THESIS_VALUES

__all__ = ["ROVER_EXPERIMENTS", "experiment_of", "report_from_logs", "run_report"]

ROVER_EXPERIMENTS = {
    "line30": ("Line transient, 30° offset", "thesis Figures 3-3/3-4, 3.2.1"),
    "line45": ("Line transient, 45° offset", "thesis Figures 3-5/3-6, 3.2.1"),
    "width040": ("Controller for L = 0.4 on the real rover", "thesis Figures 2-10/2-11, 2.3.2"),
    "octagon": ("Octagon", "thesis Figures 3-7/3-8, 3.2.2"),
    "rendezvous": ("Two-rover rendezvous", "thesis Figure 3-9, 3.3.1"),
    "octagon2": ("Two-rover octagon", "thesis Figure 3-10, 3.3.2"),
    "proportional_failure": ("Proportional guidance circling a waypoint", "thesis 2.3.3"),
}
"""The rover experiments of the demo: scenario stem → (title, thesis reference)."""

THESIS_FIGURES = {
    "line30": ("Figure 3-3", "Figure 3-4", "the rover settles on the line in about 4.0 s, as the model predicts",
               "about 4.0 s", "the nominal 0.25 m/s, with a little noise from the synchronisation"),
    "line45": ("Figure 3-5", "Figure 3-6", "the rover settles on the line in about 4.1 s", "about 4.1 s",
               "the nominal 0.25 m/s, with a little noise from the synchronisation"),
    "width040": ("Figure 2-10", None, "with the controller for L = 0.4 m the transient settles in about 6 s instead "
                 "of 4 s", "about 6 s", ""),
    "octagon": ("Figure 3-7", "Figure 3-8", "the rover crosses the centre of each waypoint and ends exactly at its "
                "origin, settling in about 4 s after each 45° turn", "about 4 s per turn",
                "about 0.25 m/s, the seven turns distinct, spikes from the synchronisation"),
    "rendezvous": ("Figure 3-9", None, "the two rovers, from separate parts of the room, drive to coordinates near "
                   "each other at about the same time", "", ""),
    "octagon2": ("Figure 3-10", None, "one rover follows the other round the octagon (the leader blue, the follower "
                 "green), both ending where they started, settling in about 4 s per turn", "about 4 s per turn", ""),
    "proportional_failure": (None, None, "the proportional law (eq. 2.24) circles a waypoint that needs a turn of "
                             "more than 90° and never arrives (2.3.3)", "", ""),
}
"""What to compare each rover experiment's figures with: (the thesis's path figure, its velocity
figure, what it reports of the path, of the settling time, of the velocity)."""

_CONFIG = {"roverbed_thesis_mode": "thesis configuration", "roverbed": "roverbed configuration"}


def _captions(exp: str, name: str, column: str, m: dict, line: bool) -> dict[str, str]:
    """Captions of one log's three figures (by file stem): what each shows, what to compare it with;
    ``line``: the run is one rover on one leg (its path figure has the cross-track panel)."""
    title = ROVER_EXPERIMENTS.get(exp, (exp, ""))[0]
    fig, vfig, path, settle, speed = THESIS_FIGURES.get(exp, (None, None, "", "", ""))
    first_id, first = next(iter(m["rovers"].items()))
    band = m["settling_band_m"]
    who = f"{title}, {_CONFIG.get(column, column)}"
    value = first.get("settling_time_s", float("nan"))
    measured = (f"{value:.2f} s" if math.isfinite(value) else "never settled") + f" at ±{band * 100:g} cm (rover {first_id})"
    compare_path = f" Compare thesis {fig}: {path}." if fig else (f" Compare the thesis: {path}." if path else "")
    several = len(m["rovers"]) > 1
    paths = ("the x–y paths of the rovers, true (line; the first thick and pale, the next thin and dashed over "
             "it) and estimated (markers)" if several else "the x–y path, true (line) and estimated (dots)")
    compare_settle = (f" Compare the thesis's settling time, {settle}" + (f", counted from the plotted points of {fig}"
                                                                           if fig else "") + "."
                      if settle else " The thesis gives no settling time for this run.")
    return {
        f"{name}_track": (f"{who}: {paths}, waypoints ○ and start ▲, at room scale"
                          + ("; below, the same path in the line's frame with the cross-track error in mm, the "
                             "settling band shaded" if line else "") + "." + compare_path),
        f"{name}_crosstrack": (f"{who}: the cross-track error against time (mm, + left of the leg) of rover "
                               f"{first_id}{' (and the second rover)' if several else ''}, the ±{band * 100:g} cm "
                               "settling band shaded, dotted where a new leg begins; the settling time is the last "
                               f"exit from the band on the worst leg: {measured}." + compare_settle),
        f"{name}_velocity": (f"{who}: the estimated velocity (x, y) and the velocity differenced from consecutive "
                             f"estimated positions, with the speed, of rover {first_id}; mean speed "
                             f"{first.get('mean_speed_mps', float('nan')):.3f} m/s."
                             + (f" Compare thesis {vfig}: {speed}." if vfig else "")),
    }


_COLUMN = {"thesis": "roverbed_thesis_mode", "roverbed": "roverbed"}
_SHOW = ("settling_time_s", "settling_time_2pct_s", "settling_time_5pct_s", "overshoot_m", "crosstrack_rms_m",
         "crosstrack_max_m", "closure_error_m", "mean_speed_mps", "arrival_time_s", "miss_distance_m", "arrival_spread_s")

DEFINITIONS = {
    "settling_time_s": f"last time outside ±{DEFAULT_BAND_M * 100:g} cm of the leg, from the leg's start; worst leg",
    "settling_time_2pct_s": "last time outside 2 % of the leg's peak |cross-track|; worst leg",
    "settling_time_5pct_s": "last time outside 5 % of the leg's peak |cross-track|; worst leg",
    "overshoot_m": "smaller of the largest excursions left and right of the leg; worst leg",
    "crosstrack_rms_m": "RMS of the cross-track error until arrival",
    "crosstrack_max_m": "largest |cross-track error| until arrival",
    "closure_error_m": "last position to the final waypoint",
    "mean_speed_mps": "distance driven over the time to arrival",
    "arrival_time_s": "first command with the plan done",
    "miss_distance_m": "at the last arrival, the largest distance of a rover from its final waypoint",
    "arrival_spread_s": "latest minus earliest arrival",
}
"""How each rover metric of the comparison is measured (:mod:`roverbed.analysis.metrics`), shown
beside it in the report."""

SETTLING_BANDS_M = (0.005, 0.01, 0.015, 0.02)
"""Absolute settling bands of the report's sensitivity table (m): the 1 cm of the comparison, ±50 %, and 2 cm."""


def experiment_of(name: str) -> tuple[str, str]:
    """(experiment, column) of a scenario name: ``octagon_thesis`` → (octagon, roverbed_thesis_mode)."""
    stem, _, conf = name.rpartition("_")
    if stem and conf in _COLUMN:
        return stem, _COLUMN[conf]
    return name, "roverbed"


def _clean(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


def report_from_logs(logs: Sequence[str | Path], o: Output) -> tuple[dict, list[Section], dict]:
    """Metrics and figures of each log (figures into ``o``): the comparison
    ``{experiment: {metric: {thesis, roverbed_thesis_mode, roverbed}}}``, one report section per
    experiment, and each log's full metrics."""
    from ..analysis.sim_figures import crosstrack_figure, track_figure, velocity_figure

    comparison: dict[str, dict] = {}
    figures: dict[str, list[Path]] = {}
    details: dict[str, dict] = {}
    by_definition: dict[str, dict[str, dict]] = {}
    vehicles: dict[str, dict[str, str]] = {}
    captions: dict[str, dict[str, str]] = {}
    for path in logs:
        log = read_log(path)
        name = log.metadata.get("scenario", Path(path).stem)
        exp, column = experiment_of(name)
        run = log.messages.get("/run") or [{}]
        vehicles.setdefault(exp, {})[column] = str(run[0].get("vehicle", "?"))
        m = run_metrics(log)
        sett = {k: _clean(float(v[0])) for k, v in
                settling_times(extract_track(log), bands_m=SETTLING_BANDS_M, fractions=SETTLING_FRACTIONS).items()}
        details[name] = {"log": str(path), "complete": log.complete, **m, "settling_by_definition_s": sett}
        by_definition.setdefault(exp, {})[column] = sett
        first = next(iter(m["rovers"].values()))
        values = dict(first)
        if len(m["rovers"]) > 1 and m["rendezvous"]:  # between rovers: only where the mission is a meeting
            values.update(m["fleet"])
        rows = comparison.setdefault(exp, {})
        for metric in _SHOW:
            if metric in values:
                row = rows.setdefault(metric, {"thesis": THESIS_VALUES.get(exp, {}).get(metric),
                                               "roverbed_thesis_mode": None, "roverbed": None,
                                               "definition": DEFINITIONS[metric]})
                row[column] = _clean(values[metric])
        band_m = m["settling_band_m"]
        plan = log.messages["/rover/plan"][0]
        line = len(plan["rover"]) == 1 and int(plan["count"][0]) == 1  # as track_figure decides its second panel
        captions.setdefault(exp, {}).update(_captions(exp, name, column, m, line))
        for kind, draw in (("track", lambda lg: track_figure(lg, band_m)),
                           ("crosstrack", lambda lg: crosstrack_figure(lg, band_m)), ("velocity", velocity_figure)):
            p = o.save_figure(draw(log), f"{name}_{kind}")
            if p is not None:
                figures.setdefault(exp, []).append(p)
    sections = []
    for exp in comparison:
        title, ref = ROVER_EXPERIMENTS.get(exp, (exp, ""))
        band = next((d["settling_band_m"] for d in details.values() if "settling_band_m" in d), None)
        notes = ("Metrics from the run logs of the thesis configuration (5 Hz loop under OS jitter, iGPS at 20 Hz, "
                 "thesis estimator and gains) and of roverbed's (time-stamped estimator, loop at the sensor rate, "
                 "gains designed for the identified width, bounded intercept).")
        if band is not None:
            notes += (f" Settling: the last time the cross-track error is outside ±{band * 100:g} cm on a leg — a "
                      "chosen band (the thesis counted its settling times from plotted points); the table below gives "
                      "the settling time at other bands, absolute and relative to the leg's peak error.")
        defs = by_definition.get(exp, {})
        keys = next(iter(defs.values()), {}).keys()
        table = Table("Settling time by definition, s (first rover; the 1 cm band is assumed)",
                      ("band", "roverbed, thesis configuration", "roverbed"),
                      [(f"±{k}" if k.endswith("cm") else f"{k} of the leg's peak", defs.get("roverbed_thesis_mode", {}).get(k),
                        defs.get("roverbed", {}).get(k)) for k in keys])
        if vehicles.get(exp):
            notes += " Vehicle model (slip/plain/icr; +p3at: command latency, the firmware's acceleration ramps " \
                     "and the speed loop's lag): " + ", ".join(
                         f"{ {'roverbed_thesis_mode': 'thesis configuration'}.get(c, c + ' configuration')} {v}"
                         for c, v in sorted(vehicles[exp].items())) + "."
        sections.append(Section(exp, title, ref, notes, figures.get(exp, []), [table] if keys else [],
                                captions.get(exp, {})))
    return comparison, sections, details


def run_report(logs: Sequence[str], *, out: str | None) -> int:
    """The ``report`` command."""
    if not logs:
        raise InputError("report: give at least one run log")
    o = Output(out)
    comparison, sections, details = report_from_logs(logs, o)
    o.add_metrics(comparison)
    print(format_table(comparison_rows(comparison),
                       ("experiment", "metric", "unit", "thesis", "roverbed (thesis config)", "roverbed")))
    incomplete = [n for n, d in details.items() if not d["complete"]]
    if incomplete:
        print(f"note: {', '.join(incomplete)}: log cut short, read up to where it stopped")
    if o.dir is not None:
        path = write_report(o.dir / "report.html", "roverbed: report from run logs", comparison, sections,
                            subtitle=", ".join(Path(p).name for p in logs))
        print(f"wrote {path}, {o.dir / 'metrics.json'} and {len(o.figures)} figures")
    return 0
