"""The main job: the thesis's experiments in simulation, one report.

``roverbed demo --out DIR`` runs every experiment, shows progress, prints the table that matters
and writes ``DIR/report.html`` (self-contained), its PNG figures and ``DIR/metrics.json``, shaped
``{experiment: {metric: {thesis, roverbed_thesis_mode, roverbed}}}`` (the rover experiments'
settling time, cross-track RMS and closure with ``seeds``: their median and range over three
seeds, a built-in sweep).

Each experiment is a *step*: a function of (Output, seed) returning a :class:`StepResult` — the
report section, its comparison rows and its detailed metrics.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import json
import multiprocessing
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._json import plain
from .._output import Output, format_table
from .._progress import Progress
from ..analysis.report import Section, Table, comparison_rows, write_report
from ..igps.room import default_room
from . import inputs, sensor


@dataclass
class StepResult:
    section: Section
    comparison: dict[str, dict]
    details: dict = field(default_factory=dict)
    more_sections: list[Section] = field(default_factory=list)


def _same(thesis, value, definition: str) -> dict:
    """A row where roverbed's two configurations coincide (the sensor does not depend on them)."""
    return {"thesis": thesis, "roverbed_thesis_mode": value, "roverbed": value, "definition": definition}


def _inputs_table(rows: list[dict]) -> Table:
    return Table("Chosen inputs: the figure they move, at −50 % and +50 %", inputs.INPUT_COLUMNS,
                 inputs.input_table(rows))


def step_scatter(o: Output, seed: int) -> StepResult:
    from ..analysis import igps_figures

    room = default_room()
    res = sensor.scatter(room, sensor.default_point(room), seed=seed)
    m = res["metrics"]
    fig = o.save_figure(igps_figures.scatter_figure(res), "fig1-2_stationary_scatter")
    by = m["by_rate_hz"]
    at = f"still receiver at ({', '.join(f'{v:g}' for v in m['point_m'])}) m, 1 min"
    std5, std2, std10 = (f"sample std of the fixes at {r} Hz, {at}" for r in (5, 2, 10))
    comp = {"std_x_mm": _same(0.5848, m["std_x_mm"], std5), "std_y_mm": _same(0.1254, m["std_y_mm"], std5),
            "std_z_mm": _same(None, m["std_z_mm"], std5),
            "max_spread_mm": _same("< 3.2", m["max_spread_mm"], f"largest max − min along x, y or z at 5 Hz, {at}"),
            "std_x_2hz_mm": _same(0.536, by["2"]["std_x_mm"], std2), "std_y_2hz_mm": _same(0.113, by["2"]["std_y_mm"], std2),
            "std_x_10hz_mm": _same(0.565, by["10"]["std_x_mm"], std10),
            "std_y_10hz_mm": _same(0.127, by["10"]["std_y_mm"], std10)}
    chosen = inputs.scatter_inputs(room, sensor.default_point(room), seed)
    notes = (f"A still receiver at ({', '.join(f'{v:g}' for v in m['point_m'])}) m in the default room, sampling "
             "for one minute at 2, 5 and 10 Hz. The scatter is elongated along x because the two transmitters' rays "
             "cross at a shallow angle there. roverbed averages the rotation noise over the revolutions of each "
             "sample as the error budget says, so its scatter grows with the rate more than the thesis's did.")
    cap = {"fig1-2_stationary_scatter": (
        f"Left: the fixes of a still receiver at ({', '.join(f'{v:g}' for v in m['point_m'])}) m over one minute at "
        "5 Hz, in mm about their mean, with the 2σ ellipse; right: the standard deviations at 2, 5 and 10 Hz. "
        "Compare thesis Figure 1-2: at 5 Hz std 0.585 mm in x and 0.125 mm in y, never more than 3.2 mm across; "
        f"here {m['std_x_mm']:.3f} mm and {m['std_y_mm']:.3f} mm, {m['max_spread_mm']:.2f} mm across.")}
    return StepResult(Section("stationary_scatter", "Stationary scatter", "thesis Figure 1-2, 1.1.5", notes,
                              [fig] if fig else [], [_inputs_table(chosen)], cap), {"stationary_scatter": comp},
                      {"stationary_scatter": {**m, "inputs": chosen}})


def step_distance(o: Output, seed: int) -> StepResult:
    from ..analysis import igps_figures

    res = sensor.distance_test(default_room(), seed=seed)
    m = res["metrics"]
    fig = o.save_figure(igps_figures.distance_figure(res), "distance_test")
    tests = f"{m['tests']} tests of 20 cm, 50 cm, 1 m"
    comp = {"mean_error_mm": _same(2.0, m["mean_error_mm"], f"mean |iGPS − hand-measured distance|, {tests}"),
            "max_error_mm": _same(None, m["max_error_mm"], f"largest |iGPS − hand-measured distance|, {tests}"),
            "mean_error_vs_truth_mm": _same(None, m["mean_error_vs_truth_mm"],
                                            f"mean |iGPS − true distance|, {tests}")}
    chosen = inputs.distance_inputs(default_room(), seed)
    notes = ("20 cm, 50 cm and 1 m along three lines at 0°, 45° and 90° to the transmitters' baseline, three "
             "trials each. As in the thesis the reference is a distance measured by hand between floor marks, with "
             "the receiver set over each mark by hand; the error against the true distance is the iGPS's own share. "
             f"How well the hand measured ({sensor.HAND_MEASUREMENT_MM:g} mm) and placed ({sensor.PLACEMENT_MM:g} mm "
             "per axis) is assumed, not from the thesis, and it makes most of the error (below).")
    cap = {"distance_test": (
        "The error of each distance the iGPS measured (20 cm, 50 cm and 1 m along three lines, three trials each), "
        "against the distance measured by hand and against the true one. Compare thesis 1.1.5: a mean error of "
        f"2 mm against the hand measurements (1 mm expected); here {m['mean_error_mm']:.2f} mm, of which the "
        f"iGPS's own {m['mean_error_vs_truth_mm']:.2f} mm.")}
    return StepResult(Section("distance_test", "Distance test", "thesis 1.1.5", notes, [fig] if fig else [],
                              [_inputs_table(chosen)], cap),
                      {"distance_test": comp}, {"distance_test": {**m, "inputs": chosen}})


def step_budget(o: Output, seed: int) -> StepResult:
    from ..analysis import igps_figures

    room = default_room()
    res = sensor.budget_report(room, sensor.default_point(room), 10.0)
    m = res["metrics"]
    fig = o.save_figure(igps_figures.budget_map_figure(res["maps"]), "error_budget_map")
    pe = m["position_error"]
    rss = "root-sum-square of Table 1.1's rows"
    prop = "the budget propagated through the fix's geometry at the scatter point, 10 Hz"
    comp = {"rss_linear_mm": _same(0.04, m["rss_linear_receiver_mm"], rss + " (receiver rows)"),
            "rss_azimuth_arcsec": _same(2.99, m["rss_azimuth_arcsec"], rss),
            "rss_elevation_arcsec": _same(2.37, m["rss_elevation_arcsec"], rss),
            "rss_measurement_arcsec": _same(5.07, m["rss_measurement_arcsec"], rss),
            "total_two_transmitters_mm": _same("about 1", pe["thesis"]["total_mm"], prop),
            "total_four_transmitters_10hz_mm": _same(0.12, pe["four"]["total_mm"], prop + ", four.toml")}
    notes = ("Table 1.1's root-sum-square totals, and the budget propagated through the fix's geometry at the "
             "scatter point for the default room (two transmitters) and a four-transmitter room, at 10 Hz.")
    cap = {"error_budget_map": (
        "The error budget of Table 1.1 propagated through the fix's geometry: the predicted total position error "
        "(mm) over the floor of the thesis's two-transmitter room and of a four-transmitter room. Compare thesis "
        f"1.1.4: about 1 mm with two transmitters; here {pe['thesis']['total_mm']:.2f} mm at the scatter point, "
        f"{pe['four']['total_mm']:.2f} mm with four at 10 Hz (the thesis expects 0.12 mm).")}
    return StepResult(Section("error_budget", "Error budget", "thesis Table 1.1, 1.1.4", notes, [fig] if fig else [],
                              captions=cap),
                      {"error_budget": comp}, {"error_budget": m})


def _sub(o: Output, name: str, run: Callable[..., int], **kwargs) -> tuple[dict, list[Path]]:
    """Run an experiment's command function into DIR/name (its printed summary into summary.txt)
    and read back what it wrote."""
    sub = o.dir / name
    sub.mkdir(parents=True, exist_ok=True)
    with open(sub / "summary.txt", "w", encoding="utf-8") as f, contextlib.redirect_stdout(f):
        code = run(out=str(sub), **kwargs)
    if code != 0:
        raise RuntimeError(f"demo step {name} exited with {code}; see {sub / 'summary.txt'}")
    metrics = json.loads((sub / "metrics.json").read_text(encoding="utf-8"))
    figures = sorted(sub.glob("*.png"))
    o.figures.extend(figures)
    return metrics, figures


def _row(thesis, thesis_mode, roverbed, definition: str | None = None) -> dict:
    row = {"thesis": thesis, "roverbed_thesis_mode": thesis_mode, "roverbed": roverbed}
    if definition is not None:
        row["definition"] = definition
    return row


def step_estimator(o: Output, seed: int) -> StepResult:
    from . import estimator

    bode, f1 = _sub(o, "estimator_bode", estimator.run_bode, seed=seed)
    periods, f2 = _sub(o, "loop_periods", estimator.run_periods, seed=seed)
    velocity, f3 = _sub(o, "velocity_line", estimator.run_velocity, seed=seed)
    spikes, f4 = _sub(o, "velocity_spikes", estimator.run_spikes, seed=seed)
    delay, f5 = _sub(o, "velocity_delay", estimator.run_delay, seed=seed)
    pk, sf = spikes["peak_velocity_error_pct"], spikes["spike_factor"]
    tw = delay["velocity_lag_thesis_way_s"]
    peak_def = "largest |v̂ − v| after 10 s, % of 0.25 m/s"
    spike_def = "longest span between consecutive reads over the assumed 0.2 s (eq. 2.13)"
    lag_def = "direction of v̂ behind the true velocity's, at the loop's updates (1 m circle, 0.25 m/s, 20 Hz)"
    comp = {
        "estimator_bode": {"lc_current_gain": _row(None, bode["lc_current_gain"], bode["lc_current_gain"]),
                           "thesis_eq_2_12_gain": _row(bode["thesis_eq_2_12_value"], None, None,
                                                       "eq. 2.12 evaluated with the thesis's numbers"),
                           "velocity_lag_s": _row("0.2–0.3", bode["velocity_lag_s"], None,
                                                  "low-frequency phase of the filter's velocity response, as a delay "
                                                  "(no sample age)")},
        "loop_periods": {"late_period_fraction": _row(0.07, periods["late_period_fraction"], None,
                                                      "periods longer than 1/4.8 Hz, of 3000 (the model's hold "
                                                      "probability: 0.07)"),
                         "never_faster_than_5hz": _row(True, periods["never_faster_than_nominal"], None,
                                                       "shortest period ≥ 0.2 s")},
        "velocity_line": {"peak_velocity_error_pct": _row(None, velocity["peak_velocity_error_pct"]["thesis"],
                                                          velocity["peak_velocity_error_pct"]["timestamped"]),
                          "rms_velocity_error_pct": _row(None, velocity["rms_velocity_error_pct"]["thesis"],
                                                         velocity["rms_velocity_error_pct"]["timestamped"])},
        "velocity_spikes": {"spike_factor_5hz": _row(2.0, sf["5hz"]["measured"], None, spike_def + ", 5 Hz receiver"),
                            "spike_factor_20hz": _row(1.25, sf["20hz"]["measured"], None,
                                                      spike_def + ", 20 Hz receiver"),
                            "peak_velocity_error_pct_5hz": _row("up to 100", pk["thesis_5hz"], pk["timestamped_5hz"],
                                                                peak_def + ", 5 Hz receiver"),
                            "peak_velocity_error_pct_20hz": _row("up to 25", pk["thesis_20hz"],
                                                                 pk["timestamped_20hz"], peak_def + ", 20 Hz receiver")},
        "velocity_delay": {"velocity_lag_s": _row("0.2–0.3", delay["velocity_lag_s"]["thesis"],
                                                  delay["velocity_lag_s"]["timestamped"], lag_def),
                           "velocity_lag_thesis_way_s": _row("0.2–0.3", tw["thesis"]["mean"], tw["timestamped"]["mean"],
                                                             "the thesis's way: estimated positions centred on their "
                                                             "mean against the estimated velocity, zero crossings, "
                                                             "mean of x and y"),
                           "peak_velocity_error_pct": _row(None, delay["peak_velocity_error_pct"]["thesis"],
                                                           delay["peak_velocity_error_pct"]["timestamped"])},
    }
    chosen = inputs.periods_inputs(seed)
    notes = ("The thesis's filter (Qk = 1, Rk = 0.1, 0.2 s; gains from the Riccati equation — its eq. 2.12 does not "
             "follow from 2.11, so roverbed uses L = A·Lc) in its own loop: 5 Hz by the clock under an operating "
             "system that is sometimes late, reading the latest of a 20 Hz iGPS's samples. Skipped samples make the "
             "velocity spike by the factor of eq. 2.13. roverbed's time-stamped filter takes every sample at its own "
             "time stamp and does not spike.")
    vel = velocity["peak_velocity_error_pct"]
    cap = {
        "fig2_1_bode": ("Magnitude and phase of the thesis filter's position (p̂/y) and velocity (v̂/y) responses to "
                        "the measured position (δ = 0.2 s, Qk/Rk = 10). Compare thesis Figure 2-1: the same curves; "
                        "the velocity's low-frequency phase is a lag of "
                        f"{bode['velocity_lag_s']:.3f} s (thesis: 0.2–0.3 s)."),
        "fig2_2_periods": ("Histogram of the periods between the thesis loop's updates (5 Hz by the clock, under an "
                           "operating system that is sometimes late), with the 1/4.8 Hz line. Compare thesis Figure "
                           "2-2: about 7 % of periods longer than 1/4.8 Hz, none shorter than 0.2 s; here "
                           f"{100 * periods['late_period_fraction']:.1f} %."),
        "fig2_3_velocity": ("Estimated velocity and the velocity differenced from consecutive estimated positions, "
                            "on a straight line at constant speed (vx above zero, vy below). Compare thesis Figure "
                            "2-3, a noisy differenced velocity beside a smooth estimate; here the thesis mode's "
                            f"largest error is {vel['thesis']:.1f} %, the time-stamped mode's {vel['timestamped']:.1f} %."),
        "fig2_4_spikes": ("Top: the receiver's samples and the thesis loop's updates over the first 20 s (5 Hz "
                          "receiver), a triangle where a sample is skipped. Bottom: the speed error of both modes "
                          "with 5 Hz and 20 Hz receivers, the bounds of eq. 2.13 dotted. Compare thesis Figure 2-4: "
                          "spikes of up to 100 % with a 5 Hz receiver and up to 25 % with 20 Hz; here "
                          f"{pk['thesis_5hz']:.1f} % and {pk['thesis_20hz']:.1f} % in the thesis mode, "
                          f"{pk['timestamped_5hz']:.1f} % and {pk['timestamped_20hz']:.1f} % with time stamps."),
        "fig2_5_6_delay": ("Position and estimated velocity per axis on a 1 m circle at 0.25 m/s, normalised: the "
                           "velocity's zero crossings come late by its lag. Compare thesis Figures 2-5 and 2-6: a "
                           f"delay of 0.2–0.3 s; here {tw['thesis']['mean']:.3f} s measured the thesis's way (thesis "
                           f"mode), {tw['timestamped']['mean']:.3f} s with time stamps."),
    }
    sections = Section("estimator", "Estimation (chapter 2)", "thesis Figures 2-1 to 2-6, eq. 2.13, 4.2.2", notes,
                       f1 + f2 + f3 + f4 + f5, [_inputs_table(chosen)], cap)
    return StepResult(sections, comp, {"estimator": {"bode": bode, "periods": periods, "velocity": velocity,
                                                     "spikes": spikes, "delay": delay, "inputs": chosen}})


def step_control(o: Output, seed: int) -> StepResult:
    from . import control

    circle, f1 = _sub(o, "circle_test", control.run_circle_test, seed=seed)
    locus, f2 = _sub(o, "root_locus", control.run_root_locus)
    step, f3 = _sub(o, "step_response", control.run_step)
    width, f4 = _sub(o, "width_mismatch", control.run_width, seed=seed)
    c, rl, st, w = circle["circle_test"], locus["root_locus"], step["step"], width["width"]
    mismatch = w["designed_0p584_plant_0p40"]
    pole = "pole placement for a double pole at −1 rad/s"
    comp = {
        "circle_test": {"inverse_width_per_m": _row(257 / 150, c["inverse_width_lsq_per_m"], c["inverse_width_lsq_per_m"],
                                                    "least squares of |ω| = |ΔV|/L over 25 pairs × 3 runs"),
                        "effective_width_m": _row(0.58, c["effective_width_thesis_rule_m"], c["effective_width_lsq_m"],
                                                  "thesis configuration: the thesis's rule (one pair at 0.259 m/s); "
                                                  "roverbed: least squares")},
        "root_locus": {"kv": _row(4.8, rl["kv_thesis_width_0p6"], rl["kv"], pole + " (thesis: L = 0.6 m)"),
                       "kp": _row(2.4, rl["kv_thesis_width_0p6"] * 0.5, rl["kp"], pole + ", Kp = α·Kv, α = 0.5"),
                       "closed_loop_pole_radps": _row(-1.0, -1.0, rl["closed_loop_poles"][0][0], pole)},
        "step_response": {"settling_time_4_over_sigma_s": _row(4.0, st["step"]["rule_4_over_sigma_s"],
                                                               st["step"]["rule_4_over_sigma_s"],
                                                               "4/σ rule of the slowest pole"),
                          "settling_time_2pct_s": _row(None, st["step"]["settling_time_2pct_s"],
                                                       st["step"]["settling_time_2pct_s"],
                                                       "last time outside 2 % of the final value"),
                          "overshoot_fraction": _row(None, st["step"]["overshoot_fraction"],
                                                     st["step"]["overshoot_fraction"])},
        "width_mismatch": {"settling_time_4_over_sigma_L0p4_s": _row(6.0, mismatch["rule_4_over_sigma_s"], None,
                                                                     "4/σ rule of the slowest pole"),
                           "settling_time_2pct_L0p4_s": _row(None, mismatch["step"]["settling_time_2pct_s"], None,
                                                             "last time outside 2 % of the final value")},
    }
    chosen = inputs.circle_inputs(seed)
    notes = ("The P3-AT as a skid-steer vehicle whose tyres slip: it is 0.4 m wide but turns as if about 0.58 m wide. "
             "The circle test identifies the effective width from 25 pairs of V and ΔV, three runs each. The PD "
             "heading controller Kv(s + 0.5) is designed by pole placement for a double pole at −1 rad/s: Kv = 4.8 "
             "fits L = 0.6 m, L = 150/257 m needs 4.67. The thesis's \"settling 4 s vs 6 s\" is the 4/σ rule; the "
             "measured 2 % settling time is reported beside it.")
    cap = {
        "circle_test": ("Left: the turn rate against ΔV of every circle run, with the lines of L = 0.4 m, 150/257 m "
                        "and the fit; right: the observed speed against ΔV for each V. Compare thesis Figure 2-9 "
                        "(V = 0.259 m/s): 1/L = 257/150 = 1.713 1/m, L ≈ 0.58 m; here 1/L = "
                        f"{c['inverse_width_lsq_per_m']:.3f} 1/m, L = {c['effective_width_lsq_m']:.3f} m."),
        "root_locus": ("The closed-loop poles of V/(L s²)·Kv(s + α) as Kv grows, with the design's double pole at "
                       "−1 rad/s. Compare thesis Figure 2-13: Kv = 4.8, for L = 0.6 m; here Kv = "
                       f"{rl['kv']:.2f} for the identified width."),
        "step": ("Left: the response to a step of the commanded cross-track; right: 1 m sideways offsets, continuous "
                 "and sampled loops. Compare thesis Figure 2-14: settled in 4 s by the 4/σ rule; here the measured "
                 f"2 % settling time is {st['step']['settling_time_2pct_s']:.2f} s, the overshoot "
                 f"{100 * st['step']['overshoot_fraction']:.1f} %."),
        "width": ("Left: step responses with the controller designed for L = 0.4 m on a rover that turns as if "
                  "0.58 m wide, beside the matched design; right: 45° line transients on the true state. Compare "
                  "thesis Figures 2-11 and 2-10: about 6 s to settle instead of 4 s (the 4/σ rule); here "
                  f"{mismatch['rule_4_over_sigma_s']:.2f} s by that rule, "
                  f"{mismatch['step']['settling_time_2pct_s']:.2f} s measured (2 %)."),
    }
    return StepResult(Section("control", "Vehicle model and heading control (2.3)", "thesis Figures 2-9 to 2-14",
                              notes, f1 + f2 + f3 + f4, [_inputs_table(chosen)], cap), comp,
                      {"control": {"circle_test": c, "root_locus": rl, "step": st, "width": w, "inputs": chosen}})


def _simulate_one(path: str, log_path: str, seed: int) -> str:
    from ..sim import Scenario, simulate

    simulate(Scenario.load(path).with_seed(seed), log_path)
    return log_path


def _simulate_all(o: Output, names: list[str], seed: int) -> list[str]:
    """Run the shipped scenarios ``names`` at ``seed`` on two worker processes, each recorded to
    DIR/logs/<name>.mcap; returns the logs' paths in the same order."""
    from ..sim.scenario import SCENARIOS_DIR

    logs_dir = o.dir / "logs"
    logs_dir.mkdir(parents=True, exist_ok=True)
    jobs = [(str(SCENARIOS_DIR / f"{name}.toml"), str(logs_dir / f"{name}.mcap"), seed) for name in names]
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=min(2, os.cpu_count() or 1), mp_context=ctx) as pool:
        return list(pool.map(_simulate_one, *zip(*jobs)))


SPREAD_SEEDS = 3
"""The rover experiments' spread: this many seeds from the demo's (its own runs, and a built-in
sweep of the others)."""
SPREAD_METRICS = ("settling_time_s", "crosstrack_rms_m", "closure_error_m")
"""The metrics given as a median with its range over those seeds."""


def _seed_spread(o: Output, names: list[str], seed: int, runs: dict) -> tuple[dict, Section]:
    """The scenarios ``names`` at seeds ``seed`` … ``seed + SPREAD_SEEDS - 1``: the demo's own runs
    (``runs``: each scenario's metrics from its log) and the other seeds as a sweep
    (:mod:`roverbed.experiments.sweep`, two workers, into DIR/seeds); per experiment, metric and
    configuration ``{"median", "min", "max", "values"}`` of the first rover (the main table's), and a
    report section with their table and the sweep's distribution plots."""
    import io

    from .report import experiment_of
    from .sweep import run_sweep, spec_from_dict
    from ..sim.scenario import SCENARIOS_DIR

    seeds = list(range(seed, seed + SPREAD_SEEDS))
    spec = spec_from_dict({"name": "demo_seeds", "scenarios": names, "seeds": seeds[1:],
                           "metrics": list(SPREAD_METRICS)}, "demo", SCENARIOS_DIR)
    res = run_sweep(spec, o.dir / "seeds", workers=min(2, os.cpu_count() or 1), fresh=True,
                    progress=io.StringIO())
    first: dict[int, dict] = {}
    for row in res.rows:  # a cell's rows in its rovers' order: the first is the main table's rover
        first.setdefault(row["cell"], row)
    values: dict[str, dict[str, dict[str, list]]] = {}
    own = [{"scenario": name, **next(iter(runs[name]["rovers"].values()), {})} for name in names if name in runs]
    for row in own + list(first.values()):
        exp, column = experiment_of(row["scenario"])
        for m in SPREAD_METRICS:
            v = row.get(m)
            values.setdefault(exp, {}).setdefault(m, {}).setdefault(column, []).append(
                float("nan") if v is None else float(v))
    spread: dict[str, dict] = {}
    table_rows = []
    for exp, per in values.items():
        for m, cols in per.items():
            entry = {"seeds": seeds}
            for column, v in cols.items():
                a = np.asarray(v, dtype=float)
                fin = a[np.isfinite(a)]
                entry[column] = {"median": float(np.median(fin)) if fin.size else None,
                                 "min": float(fin.min()) if fin.size else None,
                                 "max": float(fin.max()) if fin.size else None,
                                 "values": [float(x) if np.isfinite(x) else None for x in a]}
            spread.setdefault(exp, {})[m] = entry
            table_rows.append((exp, m, *[_median_range(entry.get(c)) for c in ("roverbed_thesis_mode", "roverbed")]))
    figure = o.dir / "seeds" / "distributions.png"
    section = Section("rover_seeds", f"Rover experiments over seeds {seeds[0]}–{seeds[-1]}",
                      "a built-in sweep (roverbed sweep)",
                      f"Each rover experiment in both configurations at {len(seeds)} seeds (each a different draw of "
                      "the room's errors, the receivers' noise, the vehicles' disturbances and the sensor phase), "
                      "the first the main table's runs, the others as `roverbed sweep` runs them: the median and the "
                      "range of the first rover's metrics (the main table gives the first seed's). A rover that "
                      f"never settles counts as missing. The figure: the sweep's seeds {seeds[1]}–{seeds[-1]}, every "
                      "rover.",
                      [figure] if figure.exists() else [],
                      [Table(f"Median [min–max] over seeds {seeds[0]}–{seeds[-1]}",
                             ("experiment", "metric", "roverbed, thesis configuration", "roverbed"), table_rows)],
                      {"distributions": "Settling time, cross-track RMS and closure error of every rover at seeds "
                                        f"{seeds[1]}–{seeds[-1]}, one row per scenario: the box spans the quartiles, "
                                        "the dots are the runs; a rover that never settled is counted at the right."})
    if res.failed:
        section.notes += f" {res.failed} run(s) failed (counted as missing): DIR/seeds/results.csv has their errors."
    return spread, section


def _median_range(s: dict | None) -> str:
    if not s or s["median"] is None:
        return "–"
    return f"{s['median']:.4g} [{s['min']:.4g}–{s['max']:.4g}]"


def step_rovers(o: Output, seed: int) -> StepResult:
    """The rover experiments (chapter 3 and 2.3.2) in both configurations, each recorded as a run log;
    their metrics and figures are computed from the logs. Runs go to two worker processes. Each row
    of SPREAD_METRICS also gets ``"seeds"``: its median and range over SPREAD_SEEDS seeds
    (:func:`_seed_spread`)."""
    from .report import ROVER_EXPERIMENTS, report_from_logs

    names = [f"{exp}_{conf}" for exp in ROVER_EXPERIMENTS for conf in ("thesis", "roverbed")]
    logs = _simulate_all(o, names, seed)
    comparison, sections, details = report_from_logs(logs, o)
    spread, section = _seed_spread(o, names, seed, details)
    for exp, per in spread.items():
        for m, entry in per.items():
            if m in comparison.get(exp, {}):
                comparison[exp][m]["seeds"] = entry
    return StepResult(sections[0], comparison, {"rover_runs": details, "rover_seeds": spread},
                      sections[1:] + [section])


def step_beyond(o: Output, seed: int) -> StepResult:
    """Missions beyond the thesis (:mod:`roverbed.experiments.beyond`): planners at the base, other
    vehicles; each run in the lockstep simulator and measured from its log."""
    from .beyond import BEYOND, beyond_from_logs

    logs = dict(zip(BEYOND, _simulate_all(o, list(BEYOND), seed)))
    comparison, sections, details = beyond_from_logs(logs, o)
    return StepResult(sections[0], comparison, {"beyond_runs": details}, sections[1:])


GROUPS = {
    "estimator_bode": "The estimator's frequency response — thesis Figure 2-1, eq. 2.12",
    "loop_periods": "The loop's periods under the operating system — thesis Figure 2-2",
    "velocity_line": "Velocity on a straight line — thesis Figure 2-3",
    "velocity_spikes": "Synchronisation spikes — thesis Figure 2-4, eq. 2.13",
    "velocity_delay": "Velocity delay on a circle — thesis Figures 2-5 and 2-6",
    "circle_test": "Circle test and the effective width — thesis Figure 2-9",
    "root_locus": "Root locus and the PD design — thesis Figure 2-13",
    "step_response": "Step response — thesis Figure 2-14",
    "width_mismatch": "A controller for L = 0.4 m — thesis Figures 2-10 and 2-11",
}
"""Headings of the comparison's experiments that have no report section of their own (the
estimator's and the control's, shown in the sections "estimator" and "control")."""

STEPS: list[tuple[str, Callable[[Output, int], StepResult]]] = [
    ("stationary scatter (Figure 1-2)", step_scatter),
    ("distance test (1.1.5)", step_distance),
    ("error budget (Table 1.1)", step_budget),
    ("estimator (Figures 2-1 to 2-6)", step_estimator),
    ("vehicle and heading control (Figures 2-9 to 2-14)", step_control),
    ("rover experiments, both configurations (chapter 3)", step_rovers),
    ("beyond the thesis: planners, other vehicles", step_beyond),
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
            sections.extend(r.more_sections)
            details.update(r.details)
            o.metrics = dict(comparison)
            o.write_metrics()  # after every step: nothing measured is lost if a later one fails
    elapsed = time.perf_counter() - t0
    (o.dir / "details.json").write_text(json.dumps(plain(details), indent=1), encoding="utf-8")
    report = write_report(o.dir / "report.html", "roverbed: the thesis's experiments in simulation", comparison,
                          sections, subtitle=f"seed {seed}; {elapsed:.1f} s on this machine",
                          footer="Every number in the roverbed columns was computed by this run.", groups=GROUPS)
    print(f"\nroverbed demo — the thesis against roverbed ({elapsed:.1f} s)")
    print(format_table([r for r in comparison_rows(comparison)],
                       ("experiment", "metric", "unit", "thesis", "roverbed (thesis config)", "roverbed")))
    print(f"\nwrote {report}, {o.dir / 'metrics.json'} and {len(o.figures)} figures")
    return 0

