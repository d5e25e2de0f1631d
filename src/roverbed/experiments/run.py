"""``roverbed run SCENARIO.toml --out DIR``: one lockstep simulation, recorded, measured from its
log, summarised.

Writes ``DIR/run.mcap`` (the run log), ``DIR/metrics.json`` (``{"scenario", "seed", "mode",
"real_time_factor", "settling_band_m", "rovers": {id: {metric: value}}, "fleet": {...}}``) and the
figures ``DIR/track.png`` and ``DIR/velocity.png``. Without ``--out`` the log goes to a temporary
directory and only the summary is printed.
"""

from __future__ import annotations

import sys
import tempfile
from dataclasses import replace
from pathlib import Path

from .._output import Output, format_table
from .._validate import InputError
from ..analysis.metrics import run_metrics
from ..runlog import read_log
from ..sim import Scenario, simulate

__all__ = ["run_scenario", "run_and_measure", "METRIC_COLUMNS"]

METRIC_COLUMNS = ("settling_time_s", "overshoot_m", "crosstrack_rms_m", "crosstrack_max_m", "closure_error_m",
                  "mean_speed_mps", "arrival_time_s")


def run_and_measure(scenario: Scenario, log_path: Path) -> dict:
    """Simulate ``scenario`` into ``log_path`` and return the metrics computed from that log (plus
    what ran and how fast)."""
    res = simulate(scenario, log_path)
    m = run_metrics(read_log(log_path))
    return {"scenario": scenario.name, "seed": scenario.seed, "mode": scenario.estimator.mode,
            "duration_s": scenario.duration_s, "rovers_count": len(scenario.rovers),
            "real_time_factor": res.real_time_factor, **m}


def _summary(m: dict) -> str:
    rows = [(rid, *[v[c] for c in METRIC_COLUMNS]) for rid, v in m["rovers"].items()]
    text = format_table(rows, ("rover",) + METRIC_COLUMNS)
    if m["rovers_count"] > 1:
        f = m["fleet"]
        text += f"\nfleet: miss_distance_m {f['miss_distance_m']:.4g}, arrival_spread_s {f['arrival_spread_s']:.4g}"
    return text


def run_scenario(path: str, *, out: str | None = None, seed: int | None = None, duration: float | None = None,
                 stream=None) -> int:
    """The ``run`` command: load, simulate, record, measure, print; returns the exit code."""
    stream = stream or sys.stdout
    sc = Scenario.load(path)
    if seed is not None:
        if seed < 0:
            raise InputError(f"--seed must be non-negative, got {seed}")
        sc = sc.with_seed(seed)
    if duration is not None:
        if not duration > 0:
            raise InputError(f"--duration must be positive, got {duration:g}")
        sc = replace(sc, duration_s=float(duration))
    output = Output(out)
    with tempfile.TemporaryDirectory() as tmp:
        log_path = (output.dir if output.dir is not None else Path(tmp)) / "run.mcap"
        m = run_and_measure(sc, log_path)
        output.add_metrics(m)
        print(f"{sc.name}: {len(sc.rovers)} rover(s), {sc.duration_s:g} s, mode {m['mode']}, seed {sc.seed}, "
              f"{m['real_time_factor']:.0f}x real time; settling band {m['settling_band_m']:g} m", file=stream)
        print(_summary(m), file=stream)
        if output.dir is not None:
            from ..analysis.sim_figures import track_figure, velocity_figure
            log = read_log(log_path)
            output.save_figure(track_figure(log), "track")
            output.save_figure(velocity_figure(log), "velocity")
            print(f"wrote {log_path}, {output.path('metrics.json')} and {len(output.figures)} figures", file=stream)
    return 0
