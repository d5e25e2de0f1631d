"""``roverbed run SCENARIO.toml --out DIR``: one lockstep simulation, recorded, measured from its
log, summarised.

Writes ``DIR/run.mcap`` (the run log), ``DIR/metrics.json`` (``{"scenario", "seed", "mode",
"duration_s", "rovers_count", "avoidance", "settling_band_m", "rendezvous", "rovers": {id: {metric: value}},
"fleet": {...}, "pairs": {...}}``; the summary gives the fleet's miss distance and arrival spread
only when the mission is a rendezvous),
the same for the same seed) and the
figures ``DIR/track.png`` and ``DIR/velocity.png`` (and ``DIR/altitude.png`` for a vehicle that
leaves the floor). Without ``--out`` the log goes to a temporary
directory and only the summary is printed. ``--planner module:Class`` runs that planner instead of
the scenario's ``[planner]``; ``--no-avoidance`` turns the rovers' collision avoidance off (the
scenario's ``[avoidance]``, on by default for two rovers or more); a planner's fault (it raised, or answered what is not a list of valid
plan updates) stops the rovers, is recorded, and after the log and metrics are written (with
``"planner_error"``) the command exits 1 with one line naming the planner and its fault. A fault
of the rovers' control law (``[controller] class``) is handled the same way: every rover stops
where it is, ``/onboard/error`` and ``"controller_error"`` say what the law did, exit 1.
"""

from __future__ import annotations

import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from .._output import Output, format_table
from .._validate import InputError
from ..analysis.metrics import run_metrics
from ..planning import Planner
from ..plugins import make_object
from ..runlog import read_log
from ..sim import Scenario, Simulation, simulate

__all__ = ["run_scenario", "run_and_measure", "measure_log", "METRIC_COLUMNS"]

METRIC_COLUMNS = ("settling_time_s", "overshoot_m", "crosstrack_rms_m", "crosstrack_max_m", "closure_error_m",
                  "mean_speed_mps", "arrival_time_s", "reached_time_s")
ALTITUDE_COLUMNS = ("altitude_settling_time_s", "altitude_rms_m")
"""Shown too for a vehicle that leaves the floor (its metrics have them)."""


def measure_log(scenario: Scenario, log_path: Path, planner_error: str | None = None,
                controller_error: str | None = None) -> dict:
    """The metrics of the run of ``scenario`` recorded in ``log_path`` (metrics.json's content):
    what ran, the metrics from the log, and ``planner_error`` / ``controller_error`` when the
    planner or the rovers' control law failed."""
    m = {"scenario": scenario.name, "seed": scenario.seed, "mode": scenario.estimator.mode,
         "duration_s": scenario.duration_s, "rovers_count": len(scenario.rovers), "avoidance": scenario.avoidance_on,
         **run_metrics(read_log(log_path))}
    if planner_error is not None:
        m["planner_error"] = planner_error
    if controller_error is not None:
        m["controller_error"] = controller_error
    return m


def run_and_measure(scenario: Scenario, log_path: Path, *, progress=None) -> tuple[dict, float]:
    """Simulate ``scenario`` into ``log_path``; return the metrics computed from that log (with what
    ran) and the run's real-time factor (kept apart: a seed reproduces the metrics, not the wall clock).
    ``progress``: a stream to show a long run's progress on (:func:`simulate_with_progress`)."""
    res = simulate(scenario, log_path) if progress is None else simulate_with_progress(scenario, log_path, progress)
    return measure_log(scenario, log_path, res.planner_error, res.controller_error), res.real_time_factor


PROGRESS_AFTER_S = 2.0
"""A run shows its progress once it has taken this long (wall clock), s."""


def simulate_with_progress(scenario: Scenario, log_path: Path, stream, *, after_s: float = PROGRESS_AFTER_S):
    """:func:`roverbed.sim.simulate`, the same run window by window, showing how far it is once it
    has taken ``after_s`` s — the time simulated, the rovers done, the rate (simulated s per wall
    s): on a terminal one line rewritten in place (at most once a second), elsewhere (a log) a
    line per tenth of the duration."""
    tty = hasattr(stream, "isatty") and stream.isatty()
    t0 = time.perf_counter()
    shown, tenth, width = 0.0, 0, 0

    def line(sim, now) -> str:
        done = sum(m == "finished" for m in sim.modes())
        return (f"{scenario.name}: {sim.t:.0f} of {scenario.duration_s:g} s simulated "
                f"({100 * sim.t / scenario.duration_s:.0f} %), {done}/{len(scenario.rovers)} rovers done, "
                f"{sim.t / max(now - t0, 1e-9):.0f}x real time, {now - t0:.0f} s")
    with Simulation(scenario, log_path) as sim:
        while sim.step_window():
            now = time.perf_counter()
            if now - t0 < after_s:
                continue
            done = sim.t / scenario.duration_s
            if tty and (not shown or now - shown >= 1.0):
                text = line(sim, now)
                stream.write(f"\r{text:<{width}}")  # as wide as the last: nothing of it left
                stream.flush()
                width = len(text)
                shown = now
            elif not tty and int(10 * done) > tenth:
                tenth = int(10 * done)
                stream.write(line(sim, now) + "\n")
                stream.flush()
    if tty and shown:
        stream.write("\r" + " " * width + "\r")
        stream.flush()
    return sim.result()


def _summary(m: dict) -> str:
    first = next(iter(m["rovers"].values()), {})
    columns = METRIC_COLUMNS + tuple(c for c in ALTITUDE_COLUMNS if c in first)
    rows = [(rid, *[v[c] for c in columns]) for rid, v in m["rovers"].items()]
    text = format_table(rows, ("rover",) + columns)
    if m["rovers_count"] > 1:
        f = m["fleet"]
        if m.get("rendezvous"):  # a rendezvous mission's figures; of unrelated paths they mean nothing
            text += (f"\nrendezvous: miss_distance_m {f['miss_distance_m']:.4g}, "
                     f"arrival_spread_s {f['arrival_spread_s']:.4g}")
        text += (f"\nseparation: min_separation_m {f['min_separation_m']:.4g} (centre to centre), collisions "
                 f"{f['collisions']}; avoidance {'on' if m.get('avoidance') else 'off'}")
    return text


def run_scenario(path: str, *, out: str | None = None, seed: int | None = None, duration: float | None = None,
                 planner: str | None = None, stream=None, avoidance: bool | None = None,
                 ideal_vehicle: bool = False) -> int:
    """The ``run`` command: load, simulate, record, measure, print; returns the exit code (1: the
    planner failed). ``avoidance`` True/False turns collision avoidance on/off (None: the scenario's);
    ``ideal_vehicle`` runs the P3-AT without its actuation (wheels that take each command at once)."""
    stream = stream or sys.stdout
    sc = Scenario.load(path)
    if ideal_vehicle:
        sc = sc.with_ideal_vehicle()
    if avoidance is not None:
        sc = sc.with_avoidance(avoidance)
    if planner is not None:
        sc = sc.with_planner(planner)
        make_object(sc.planner.cls, where="--planner", expect=Planner)   # refused before anything runs
    if seed is not None:
        if seed < 0:
            raise InputError(f"--seed must be non-negative, got {seed}")
        sc = sc.with_seed(seed)
    if duration is not None:
        from ..schema.mission import MAX_DURATION_S

        if not 0 < duration <= MAX_DURATION_S:  # NaN too: the mission file's bound holds here as well
            raise InputError(f"--duration must be within (0, {MAX_DURATION_S:g}] s, got {duration:g}")
        sc = replace(sc, duration_s=float(duration))
    output = Output(out)
    with tempfile.TemporaryDirectory() as tmp:
        log_path = (output.dir if output.dir is not None else Path(tmp)) / "run.mcap"
        # progress on a terminal only: a log or a pipe gets the summary alone
        m, rtf = run_and_measure(sc, log_path, progress=sys.stderr if sys.stderr.isatty() else None)
        output.add_metrics(m)
        print(f"{sc.name}: {len(sc.rovers)} rover(s), {sc.duration_s:g} s, mode {m['mode']}, seed {sc.seed}, "
              f"{rtf:.0f}x real time; settling band {m['settling_band_m']:g} m", file=stream)
        print(_summary(m), file=stream)
        if output.dir is not None:
            from ..analysis.sim_figures import altitude_figure, has_altitude, track_figure, velocity_figure
            log = read_log(log_path)
            output.save_figure(track_figure(log), "track")
            output.save_figure(velocity_figure(log), "velocity")
            if has_altitude(log):
                output.save_figure(altitude_figure(log), "altitude")
            print(f"wrote {log_path}, {output.path('metrics.json')} and {len(output.figures)} figures", file=stream)
    faults = [m[k] for k in ("planner_error", "controller_error") if m.get(k) is not None]
    for fault in faults:
        print(f"roverbed run: {' '.join(fault.split())}", file=sys.stderr)
    return 1 if faults else 0


THESIS_VALUES = {
    "line30": {"settling_time_s": 4.0, "mean_speed_mps": 0.25},
    "line45": {"settling_time_s": 4.1, "mean_speed_mps": 0.25},
    "width040": {"settling_time_s": 6.0},
    "octagon": {"settling_time_s": 4.0, "closure_error_m": 0.0, "mean_speed_mps": 0.25},
    "octagon2": {"settling_time_s": 4.0, "closure_error_m": 0.0},
    "rendezvous": {},
    "proportional_failure": {},
}
"""What the thesis reports for each shipped experiment (3.2–3.3, 2.3.2): settling "about 4.0 s / 4.1 s"
counted from plotted points, "about 6 s" with L = 0.4, the octagon "ends up exactly at its origin" at
"approximately 0.25 m/s". Not every metric has a thesis value."""


def compare(experiment: str, scenarios_dir: str | Path, work_dir: str | Path, *, seed: int | None = None) -> dict:
    """Run ``<experiment>_thesis.toml`` and ``<experiment>_roverbed.toml`` from ``scenarios_dir``,
    recording into ``work_dir``, and tabulate ``{metric: {"thesis", "roverbed_thesis_mode",
    "roverbed"}}`` for the first rover, plus the fleet metrics of a rendezvous (all from the logs)."""
    out: dict[str, dict] = {}
    for conf, key in (("thesis", "roverbed_thesis_mode"), ("roverbed", "roverbed")):
        sc = Scenario.load(Path(scenarios_dir) / f"{experiment}_{conf}.toml")
        if seed is not None:
            sc = sc.with_seed(seed)
        m, _ = run_and_measure(sc, Path(work_dir) / f"{experiment}_{conf}.mcap")
        first = next(iter(m["rovers"].values()))
        values = dict(first)
        if m["rovers_count"] > 1 and m.get("rendezvous"):
            values.update(m["fleet"])
        for name, v in values.items():
            out.setdefault(name, {"thesis": THESIS_VALUES.get(experiment, {}).get(name)})[key] = v
    return out
