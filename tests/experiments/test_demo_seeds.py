"""The demo's rover rows over seeds: medians and ranges of runs made directly, one per seed."""

import math

import numpy as np

from roverbed._output import Output
from roverbed.analysis.metrics import run_metrics
from roverbed.experiments.demo import SPREAD_METRICS, SPREAD_SEEDS, _seed_spread
from roverbed.runlog import read_log
from roverbed.sim import Scenario, simulate
from roverbed.sim.scenario import SCENARIOS_DIR


def test_the_demos_seed_spread_is_the_median_and_range_of_runs_made_directly(tmp_path):
    name, seeds = "line30_thesis", list(range(4, 4 + SPREAD_SEEDS))
    direct = {}
    for s in seeds:
        simulate(Scenario.load(SCENARIOS_DIR / f"{name}.toml").with_seed(s), tmp_path / f"{s}.mcap")
        direct[s] = run_metrics(read_log(tmp_path / f"{s}.mcap"))
    # the demo's own run of its seed is handed over; the other seeds are swept
    spread, section = _seed_spread(Output(tmp_path / "out"), [name], seeds[0], {name: direct[seeds[0]]})
    for m in SPREAD_METRICS:
        want = [direct[s]["rovers"]["1"][m] for s in seeds]
        got = spread["line30"][m]
        assert got["seeds"] == seeds
        entry = got["roverbed_thesis_mode"]
        assert entry["values"] == [None if math.isnan(v) else v for v in want]
        fin = [v for v in want if math.isfinite(v)]
        assert entry["median"] == float(np.median(fin)) and entry["min"] == min(fin) and entry["max"] == max(fin)
    assert section.tables[0].rows and section.figures
