"""Collision avoidance in the lockstep simulator, measured from the run logs: the shipped 4-rover
crossing keeps apart and arrives over seeds, collides without avoidance, and a symmetric head-on
standoff resolves."""

import json
from dataclasses import replace

import numpy as np
import pytest

from roverbed.analysis.metrics import run_metrics
from roverbed.cli import main
from roverbed.runlog import read_log
from roverbed.sim import Scenario, scenario_from_dict, simulate
from roverbed.sim.scenario import SCENARIOS_DIR
from roverbed.vehicles import P3AT

CONTACT_M = 2 * P3AT.footprint_radius_m


def _measured(sc, path):
    simulate(sc, path)
    return run_metrics(read_log(path))


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_four_rover_crossing_keeps_the_margin_and_every_rover_arrives(tmp_path, seed):
    sc = replace(Scenario.load(SCENARIOS_DIR / "avoid_crossing4.toml"), duration_s=60.0).with_seed(seed)
    assert sc.avoidance_on
    m = _measured(sc, tmp_path / "c.mcap")
    assert m["fleet"]["collisions"] == 0
    assert m["fleet"]["min_separation_m"] >= CONTACT_M + sc.avoidance.margin_m
    assert all(np.isfinite(r["arrival_time_s"]) for r in m["rovers"].values())   # no permanent deadlock
    assert "/rover/contact" not in read_log(tmp_path / "c.mcap").messages


def test_the_same_crossing_without_avoidance_collides(tmp_path):
    # through the command line, as a user turns it off: the paths cross at one point at one time
    path = SCENARIOS_DIR / "avoid_crossing4.toml"
    assert main(["run", str(path), "--no-avoidance", "--duration", "30", "--out", str(tmp_path)]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["avoidance"] is False
    assert m["fleet"]["collisions"] >= 4 and m["fleet"]["min_separation_m"] < 0.1
    assert "enabled = false" in read_log(tmp_path / "run.mcap").messages["/run"][0]["scenario"]


def test_a_symmetric_head_on_standoff_resolves_in_the_simulator(tmp_path):
    # noiseless angles, no static errors, no wheel errors, one sensor phase: the two rovers' runs
    # are mirror images, so only the filter's right-hand rule can break the standoff
    sc = scenario_from_dict({
        "duration_s": 60.0, "seed": 2, "sensor": {"noise_scale": 0.0, "static_errors": False},
        "estimator": {"mode": "timestamped", "accel_psd": 0.5},
        "controller": {"design_width_m": 0.58366, "design_poles": [-1.5, -1.5], "acceptance_radius_m": 0.1},
        "vehicle": {"model": "plain", "disturbance": False},
        "rover": [{"id": 1, "start": [5.0, 8.0, 0.0], "waypoints": [[11.0, 8.0]], "sensor_phase_s": 0.0},
                  {"id": 2, "start": [11.0, 8.0, 180.0], "waypoints": [[5.0, 8.0]], "sensor_phase_s": 0.0}]})
    m = _measured(sc, tmp_path / "h.mcap")
    assert m["fleet"]["collisions"] == 0 and m["fleet"]["min_separation_m"] >= CONTACT_M + 0.1
    arrival = [r["arrival_time_s"] for r in m["rovers"].values()]
    assert np.isfinite(arrival).all()
    assert max(arrival) > 6.0 / 0.25        # the detour took longer than the straight drive


def test_the_crossing_keeps_the_margin_with_states_heard_late_and_lost(tmp_path):
    # the filters hear every neighbour 0.1 s (two ticks) late, and 10 % of the updates never
    from msgspec.structs import replace as replace_spec

    sc = replace(Scenario.load(SCENARIOS_DIR / "avoid_crossing4.toml"), duration_s=50.0).with_seed(4)
    sc = replace(sc, avoidance=replace_spec(sc.avoidance, extra_delay_s=0.1, drop_ratio=0.1))
    m = _measured(sc, tmp_path / "d.mcap")
    assert m["fleet"]["collisions"] == 0
    assert m["fleet"]["min_separation_m"] >= CONTACT_M + sc.avoidance.margin_m
    assert all(np.isfinite(r["arrival_time_s"]) for r in m["rovers"].values())


def test_the_same_seed_gives_the_same_log_with_avoidance_walls_and_detours_on(tmp_path):
    # the deadlock breaker keeps its state per rover and draws nothing at random: two runs agree
    sc = replace(Scenario.load(SCENARIOS_DIR / "avoid_crossing4.toml"), duration_s=50.0).with_seed(2)
    for name in ("a.mcap", "b.mcap"):
        simulate(sc, tmp_path / name)
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()
