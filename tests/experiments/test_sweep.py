"""`roverbed sweep`: the grid's cells, each cell's metrics against the simulator run directly,
resuming, refused specs, failing cells, and the same table from every engine."""

import csv
import io
import itertools
import math
import shutil
import tomllib
from pathlib import Path

import pytest
import tomli_w

from roverbed._validate import InputError
from roverbed.analysis.metrics import run_metrics
from roverbed.cli import main
from roverbed.experiments.sweep import load_spec, run_sweep, spec_from_dict
from roverbed.runlog import read_log
from roverbed.sim import Scenario, simulate
from roverbed.sim.scenario import SCENARIOS_DIR

DURATION_S = 5.0
SPEEDS = [0.2, 0.3]
SEEDS = [1, 2]
SCENARIO = "rendezvous_roverbed"  # two rovers: rover rows and fleet columns


def _spec_file(tmp_path: Path, **over) -> Path:
    spec = {"scenarios": [SCENARIO], "seeds": SEEDS, "set": {"duration_s": DURATION_S},
            "grid": {"controller.speed_mps": SPEEDS}}
    spec.update(over)
    path = tmp_path / "sweep.toml"
    path.write_text(tomli_w.dumps(spec))
    return path


def _table(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The tiny sweep (2 speeds × 2 seeds of a two-rover scenario, 5 s each), run in this process."""
    tmp = tmp_path_factory.mktemp("sweep")
    spec = _spec_file(tmp)
    progress = io.StringIO()
    res = run_sweep(spec, tmp / "out", workers=1, progress=progress)
    (tmp / "progress.txt").write_text(progress.getvalue())
    return spec, tmp / "out", res


# ---------------------------------------------------------------------------------------------
# the grid

def test_grid_expands_to_scenarios_times_points_times_seeds_with_each_cells_values(tmp_path):
    kps, acts, seeds = [2.0, 2.4, 3.0], ["ideal", "p3at"], range(3, 7)
    spec = spec_from_dict({"scenarios": ["line30_thesis", "octagon_thesis"], "seeds": {"first": 3, "last": 6},
                           "set": {"duration_s": 7.5, "rover.0.start": [4.0, 3.5, 10.0]},
                           "grid": {"controller.kp": kps, "vehicle.actuation": acts}}, "s.toml", tmp_path)
    assert len(spec.cells) == 2 * 3 * 2 * 4
    assert len(spec.configs) == 2 * 3 * 2
    want = set(itertools.product(["line30_thesis", "octagon_thesis"], kps, acts, seeds))
    got = set()
    for c in spec.cells:
        d = c.data
        assert d["controller"]["kp"] == dict(c.params)["controller.kp"]
        assert d["vehicle"]["actuation"] == dict(c.params)["vehicle.actuation"]
        assert d["seed"] == c.seed and d["duration_s"] == 7.5 and d["rover"][0]["start"] == [4.0, 3.5, 10.0]
        got.add((c.scenario, d["controller"]["kp"], d["vehicle"]["actuation"], c.seed))
    assert got == want
    # the scenario's own values stay where the grid does not reach
    orig = tomllib.loads((SCENARIOS_DIR / "line30_thesis.toml").read_text())
    assert spec.cells[0].data["controller"]["kv"] == orig["controller"]["kv"]
    assert [c.index for c in spec.cells] == list(range(len(spec.cells)))


@pytest.mark.parametrize("change, message", [
    ({"grid": {"controller.kpp": [1.0]}}, "controller.kpp"),
    ({"grid": {"controller.kp": [-1.0]}}, "controller.kp"),
    ({"grid": {"vehicle.actuation": ["ideal", "rocket"]}}, "vehicle.actuation"),
    ({"grid": {"controler.kp": [2.0]}}, "did you mean 'controller'"),
    ({"grid": {"controller.kp": []}}, "non-empty list"),
    ({"grid": {"rover.5.start": [[1.0, 1.0, 0.0]]}}, "an index of an array of 2"),
    ({"grid": {"duration_s.x": [1.0]}}, "is a value, not a table"),
    ({"grid": {"controller": {"kp": [2.0]}}}, "write a dotted key in quotes"),
    ({"grid": {"seed": [1, 2]}}, "seeds are the sweep's own field"),
    ({"seeds": [1, -2]}, "not an integer"),
    ({"seeds": [1, 1]}, "given twice"),
    ({"seeds": {"first": 5, "last": 2}}, "0 <= first <= last"),
    ({"scenarios": ["no_such_scenario"]}, "neither a file"),
    ({"metrics": ["settling_time"]}, "unknown metric 'settling_time'"),
    ({"seed": 3}, "unknown field 'seed'"),
    ({"seeds": {"first": 0, "last": 200_000}}, "at most"),
])
def test_a_bad_spec_is_refused_naming_the_field(tmp_path, change, message):
    path = _spec_file(tmp_path, **change)
    with pytest.raises(InputError) as e:
        load_spec(path)
    assert message in str(e.value) and "sweep.toml" in str(e.value)


def test_a_bad_grid_value_is_refused_before_any_cell_runs(tmp_path, capsys):
    path = _spec_file(tmp_path, grid={"controller.speed_mps": [0.2, 50.0]})
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "controller.speed_mps = 50.0" in err and "speed_mps" in err
    assert not (out / "cells").exists()


# ---------------------------------------------------------------------------------------------
# the cells' metrics

def test_the_command_keeps_each_cells_log_whose_metrics_are_the_tables(tmp_path, capsys):
    path = _spec_file(tmp_path, seeds=[3], grid={"controller.speed_mps": [0.25]})
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1", "--keep-logs"]) == 0
    printed = capsys.readouterr().out
    assert "1 cells" in printed and "0 failed" in printed
    direct = run_metrics(read_log(out / "logs" / "00000.mcap"))
    for r in _table(out / "results.csv"):
        assert float(r["crosstrack_rms_m"]) == direct["rovers"][r["rover"]]["crosstrack_rms_m"]


def test_each_cells_metrics_equal_the_simulator_and_run_metrics_run_directly(tiny, tmp_path):
    _, out, res = tiny
    assert (res.cells, res.run, res.skipped, res.failed) == (4, 4, 0, 0)
    rows = _table(out / "results.csv")
    assert len(rows) == 4 * 2  # cells × rovers
    base = tomllib.loads((SCENARIOS_DIR / f"{SCENARIO}.toml").read_text())
    for speed, seed in [(0.2, 1), (0.3, 2)]:
        # the cell's scenario written out by hand as a file and run through the ordinary path
        table = {**base, "duration_s": DURATION_S, "seed": seed, "controller": {**base["controller"],
                                                                               "speed_mps": speed}}
        path = tmp_path / f"cell_{speed}_{seed}.toml"
        path.write_text(tomli_w.dumps(table))
        simulate(Scenario.load(path), tmp_path / "direct.mcap")
        direct = run_metrics(read_log(tmp_path / "direct.mcap"))
        mine = [r for r in rows if float(r["controller.speed_mps"]) == speed and int(r["seed"]) == seed]
        assert sorted(r["rover"] for r in mine) == sorted(direct["rovers"])
        for r in mine:
            for name, want in direct["rovers"][r["rover"]].items():
                got = float(r[name])
                assert got == want or (math.isnan(got) and math.isnan(want)), (name, got, want)
            for name, want in direct["fleet"].items():
                got = float(r[f"fleet.{name}"])
                assert got == want or (math.isnan(got) and math.isnan(want)), (name, got, want)
            assert r["error"] == ""


def test_summary_holds_the_median_of_each_configurations_values(tiny):
    _, out, _ = tiny
    rows = _table(out / "results.csv")
    summary = _table(out / "summary.csv")
    for speed in SPEEDS:
        values = sorted(float(r["crosstrack_rms_m"]) for r in rows if float(r["controller.speed_mps"]) == speed)
        want = (values[1] + values[2]) / 2  # four values: two seeds × two rovers
        s = next(s for s in summary if s["configuration"] == f"{SCENARIO} controller.speed_mps={speed!r}"
                 and s["metric"] == "crosstrack_rms_m")
        assert float(s["median"]) == pytest.approx(want, rel=1e-12) and int(s["n"]) == 4
        assert float(s["min"]) == values[0] and float(s["max"]) == values[-1]
    assert (out / "distributions.png").stat().st_size > 0


def test_progress_counts_cells_to_the_total(tiny):
    spec, out, _ = tiny
    text = (out.parent / "progress.txt").read_text()
    assert "4/4 cells" in text and "cells/s" in text and "s left" in text


def test_the_parquet_table_holds_the_csv_tables_values(tiny, tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    spec, out, _ = tiny
    again = tmp_path / "again"
    shutil.copytree(out, again)
    run_sweep(spec, again, workers=1, progress=io.StringIO())  # nothing to run: the tables rewritten
    table = pq.read_table(again / "results.parquet").to_pylist()
    rows = _table(out / "results.csv")
    assert len(table) == len(rows)
    for t, r in zip(table, rows):
        assert t["seed"] == int(r["seed"]) and t["rover"] == r["rover"]
        assert t["controller.speed_mps"] == float(r["controller.speed_mps"])
        assert t["crosstrack_rms_m"] == float(r["crosstrack_rms_m"])


# ---------------------------------------------------------------------------------------------
# resuming

def test_a_rerun_simulates_only_the_cells_not_finished(tiny, tmp_path):
    spec, out, _ = tiny
    again = tmp_path / "again"
    shutil.copytree(out, again)
    (again / "cells" / "00001.json").unlink()                # never written
    (again / "cells" / "00002.json").write_text('{"key": ')   # cut short: run again
    res = run_sweep(spec, again, workers=1, progress=io.StringIO())
    assert (res.run, res.skipped) == (2, 2)
    assert (again / "results.csv").read_text() == (out / "results.csv").read_text()
    res = run_sweep(spec, again, workers=1, progress=io.StringIO())
    assert (res.run, res.skipped) == (0, 4)


def test_a_changed_spec_is_refused_unless_fresh(tiny, tmp_path):
    _, out, _ = tiny
    again = tmp_path / "again"
    shutil.copytree(out, again)
    changed = _spec_file(tmp_path, seeds=[1], grid={"controller.speed_mps": [0.2]})
    with pytest.raises(InputError, match="another sweep spec.*--fresh"):
        run_sweep(changed, again, workers=1)
    assert len(list((again / "cells").glob("*.json"))) == 4   # nothing discarded
    res = run_sweep(changed, again, workers=1, fresh=True, progress=io.StringIO())
    assert (res.cells, res.run, res.skipped) == (1, 1, 0)
    assert len(list((again / "cells").glob("*.json"))) == 1
    # the cell that both specs hold computes the same
    new = _table(again / "results.csv")
    old = [r for r in _table(out / "results.csv") if r["cell"] == "0"]
    assert [r["crosstrack_rms_m"] for r in new] == [r["crosstrack_rms_m"] for r in old]


def test_a_failing_cell_is_recorded_and_the_sweep_goes_on(tmp_path, monkeypatch):
    import roverbed.sim

    real = roverbed.sim.simulate

    def flaky(sc, log_path=None, **kw):
        if sc.seed == 2:
            raise RuntimeError("the motor caught fire")
        return real(sc, log_path, **kw)

    monkeypatch.setattr(roverbed.sim, "simulate", flaky)
    spec = _spec_file(tmp_path, grid={"controller.speed_mps": [0.25]})
    res = run_sweep(spec, tmp_path / "out", workers=1, progress=io.StringIO())
    assert (res.run, res.failed) == (2, 1)
    rows = _table(tmp_path / "out" / "results.csv")
    bad = [r for r in rows if r["seed"] == "2"]
    assert len(bad) == 1 and bad[0]["rover"] == "" and "RuntimeError: the motor caught fire" in bad[0]["error"]
    assert len([r for r in rows if r["seed"] == "1" and r["error"] == ""]) == 2
    # a rerun tries the failed cell again, and only it
    monkeypatch.setattr(roverbed.sim, "simulate", real)
    res = run_sweep(spec, tmp_path / "out", workers=1, progress=io.StringIO())
    assert (res.run, res.skipped, res.failed) == (1, 1, 0)


# ---------------------------------------------------------------------------------------------
# engines

def test_the_process_pool_gives_the_same_table_as_one_process(tiny, tmp_path):
    spec, out, _ = tiny
    res = run_sweep(spec, tmp_path / "pool", workers=2, progress=io.StringIO())
    assert res.run == 4
    assert (tmp_path / "pool" / "results.csv").read_text() == (out / "results.csv").read_text()


def test_ray_gives_the_same_table_as_one_process(tiny, tmp_path):
    ray = pytest.importorskip("ray")
    spec, out, _ = tiny
    ray.init(num_cpus=2, include_dashboard=False, logging_level="warning")  # a local instance, this test's own
    try:
        res = run_sweep(spec, tmp_path / "ray", ray="auto", progress=io.StringIO())
    finally:
        ray.shutdown()
    assert (res.run, res.failed) == (4, 0)
    assert (tmp_path / "ray" / "results.csv").read_text() == (out / "results.csv").read_text()
