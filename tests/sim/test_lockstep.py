"""The lockstep simulator: determinism, timing of events, exact stop, batches, closed-loop response."""

import json
import math

import msgspec
import numpy as np
import pytest
from scipy.special import lambertw

from roverbed.analysis.metrics import extract_track, run_metrics
from roverbed.runlog import read_log
from roverbed.sim import Scenario, scenario_from_dict, simulate
from roverbed.sim.scenario import SCENARIOS_DIR

SCENARIOS = SCENARIOS_DIR
QUIET = {"model": "plain", "disturbance": False}


def _line(mode="timestamped", **over):
    d = {"duration_s": 20.0, "estimator": {"mode": mode},
         "controller": {"design_width_m": 150 / 257, "design_poles": [-1.5, -1.5], "acceptance_radius_m": 0.0},
         "rover": [{"start": [4.0, 3.0, 0.0], "waypoints": [[7.0, 3.0]]}]}
    d.update(over)
    return scenario_from_dict(d)


@pytest.mark.parametrize("name", ["line30_thesis", "rendezvous_roverbed"])
def test_same_seed_same_bytes_other_seed_differs(tmp_path, name):
    from dataclasses import replace
    sc = replace(Scenario.load(SCENARIOS / f"{name}.toml"), duration_s=4.0)
    paths = [tmp_path / f"{i}.mcap" for i in range(3)]
    simulate(sc, paths[0])
    simulate(sc, paths[1])
    simulate(sc.with_seed(sc.seed + 1), paths[2])
    a, b, c = (p.read_bytes() for p in paths)
    assert a == b
    assert a != c
    ma, mb, mc = (json.dumps(run_metrics(read_log(p))) for p in paths)   # NaN-safe comparison
    assert ma == mb
    assert ma != mc


def test_sensor_samples_at_own_phase_and_thesis_loop_never_faster(tmp_path):
    sc = _line("thesis", duration_s=10.0, rover=[
        {"start": [4.0, 3.0, 0.0], "waypoints": [[9.0, 3.0]], "sensor_phase_s": 0.01},
        {"start": [4.0, 5.0, 0.0], "waypoints": [[9.0, 5.0]], "sensor_phase_s": 0.037}])
    simulate(sc, tmp_path / "r.mcap")
    log = read_log(tmp_path / "r.mcap")
    fx = log.table("/rover/fix", ["time"])["time"]
    k = np.arange(fx.shape[0])
    np.testing.assert_allclose(fx, k[:, None] * 0.05 + [0.01, 0.037], atol=1e-12)
    tt = log.table("/rover/command", ["time"])["time"]
    for i in range(2):
        ticks = tt[np.isfinite(tt[:, i]), i]
        assert ticks.size >= 45
        assert np.diff(ticks).min() >= 0.2 - 1e-9        # clock-regulated: never faster than 5 Hz
    # truth is logged at the fix stamps
    truth = log.table("/rover/truth", ["time", "x", "y"])
    np.testing.assert_array_equal(truth["time"][1:], fx)
    # each rover's logged estimates follow its own true path (within the thesis loop's lag at 0.25 m/s)
    est = log.table("/rover/estimate", ["time", "x", "y"])
    for i in range(2):
        ok = np.isfinite(est["time"][:, i])
        tx = np.interp(est["time"][ok, i], truth["time"][:, i], truth["x"][:, i])
        ty = np.interp(est["time"][ok, i], truth["time"][:, i], truth["y"][:, i])
        assert np.hypot(est["x"][ok, i] - tx, est["y"][ok, i] - ty).max() < 0.06


@pytest.mark.parametrize("mode", ["thesis", "timestamped"])
def test_straight_line_reaches_and_stops(tmp_path, mode):
    sc = _line(mode, vehicle=QUIET)
    res = simulate(sc, tmp_path / "s.mcap")
    assert res.arrival_time_s[0] == pytest.approx(3.0 / 0.25, abs=0.5)
    tr = extract_track(read_log(tmp_path / "s.mcap"))
    after = tr.time[:, 0] > res.arrival_time_s[0] + 0.25
    p = tr.position[after, 0]
    np.testing.assert_array_equal(p, np.broadcast_to(p[0], p.shape))   # stopped exactly
    assert abs(p[0, 0] - 7.0) < 0.06 and abs(p[0, 1] - 3.0) < 0.005
    # with the speed loop's errors (≤ 3 mm/s per side) a stopped rover creeps at most that fast
    res2 = simulate(_line(mode), tmp_path / "s2.mcap")
    tr2 = extract_track(read_log(tmp_path / "s2.mcap"))
    after = tr2.time[:, 0] > res2.arrival_time_s[0] + 0.25
    p = tr2.position[after, 0]
    span = tr2.time[after, 0][-1] - tr2.time[after, 0][0]
    assert np.hypot(*(p[-1] - p[0])) <= 0.003 * span + 1e-9


def test_batch_equals_rovers_one_by_one(tmp_path):
    rovers = [{"start": [4.0, 3.0, 20.0], "waypoints": [[12.0, 3.0]], "sensor_phase_s": 0.005},
              {"start": [5.0, 8.0, -90.0], "waypoints": [[9.0, 9.0]], "sensor_phase_s": 0.02},
              {"start": [2.0, 5.0, 45.0], "waypoints": [[2.0, 12.0]], "sensor_phase_s": 0.041}]
    common = dict(duration_s=8.0, vehicle=QUIET, sensor={"noise_scale": 1e-4, "static_errors": False})
    simulate(_line(rover=rovers, **common), tmp_path / "all.mcap")
    batch = extract_track(read_log(tmp_path / "all.mcap"))
    for i, r in enumerate(rovers):
        simulate(_line(rover=[r], **common), tmp_path / f"{i}.mcap")
        one = extract_track(read_log(tmp_path / f"{i}.mcap"))
        np.testing.assert_allclose(batch.position[:, i], one.position[:, 0], atol=1e-6)
        np.testing.assert_allclose(batch.cross_track[:, i], one.cross_track[:, 0], atol=1e-6)


def test_closed_loop_matches_the_linear_design(tmp_path):
    # plain vehicle, noise-free wheels: cross-track after a 30° offset follows the designed double
    # pole p = −1.5: d(t) = ḋ₀ t e^{pt}, ḋ₀ = V sin 30°; peak ḋ₀/(−p e), |d| = band at −W₋₁(...)/(−p)
    sc = _line(rover=[{"start": [4.0, 3.0, 30.0], "waypoints": [[13.0, 3.0]]}], vehicle=QUIET)
    simulate(sc, tmp_path / "l.mcap")
    m = run_metrics(read_log(tmp_path / "l.mcap"))["rovers"]["1"]
    d0, p, band = 0.25 * math.sin(math.radians(30)), 1.5, 0.01
    assert m["crosstrack_max_m"] == pytest.approx(d0 / (p * math.e), rel=0.03)
    t_settle = -lambertw(-band * p / d0, -1).real / p
    assert m["settling_time_s"] == pytest.approx(t_settle, abs=0.15)
    assert m["overshoot_m"] < 0.002


def test_two_rover_runs_meet_and_lap(tmp_path):
    simulate(Scenario.load(SCENARIOS / "rendezvous_roverbed.toml"), tmp_path / "rv.mcap")
    m = run_metrics(read_log(tmp_path / "rv.mcap"))
    assert m["fleet"]["miss_distance_m"] < 0.05
    assert m["fleet"]["arrival_spread_s"] < 1.5
    # a real run has no truth: the same metrics from the rovers' own estimates agree to mm
    est = run_metrics(read_log(tmp_path / "rv.mcap"), source="/rover/estimate")
    for rid, r in m["rovers"].items():
        assert est["rovers"][rid]["closure_error_m"] == pytest.approx(r["closure_error_m"], abs=0.005)
        assert est["rovers"][rid]["crosstrack_rms_m"] == pytest.approx(r["crosstrack_rms_m"], abs=0.003)
    tr = extract_track(read_log(tmp_path / "rv.mcap"))
    last = tr.position[-1]
    assert np.hypot(*(last[0] - last[1])) == pytest.approx(np.hypot(0.25, 0.25), abs=0.06)   # met, 0.35 m apart
    for r in m["rovers"].values():
        assert r["closure_error_m"] < 0.05


def test_roverbed_configuration_does_better_on_the_octagon(tmp_path):
    out = {}
    for conf in ("thesis", "roverbed"):
        simulate(Scenario.load(SCENARIOS / f"octagon_{conf}.toml"), tmp_path / f"{conf}.mcap")
        out[conf] = run_metrics(read_log(tmp_path / f"{conf}.mcap"))["rovers"]["1"]
    assert out["roverbed"]["arrival_time_s"] == pytest.approx(8 * 2.885 / 0.25, rel=0.05)
    assert out["thesis"]["arrival_time_s"] < 110.0      # late: it swings wide at each corner
    # both on the actuated P3-AT: the thesis's law runs on at speed until it has passed its start and
    # stops from there (0.25 m/s: 0.129 m); the roverbed configuration brakes onto it
    assert out["thesis"]["closure_error_m"] > 0.1
    assert out["roverbed"]["closure_error_m"] < 0.05
    # turn anticipation against the switch at the waypoint: at most half the cross-track
    assert out["roverbed"]["crosstrack_rms_m"] < 0.5 * out["thesis"]["crosstrack_rms_m"]
    assert out["roverbed"]["crosstrack_max_m"] < out["thesis"]["crosstrack_max_m"]


def test_recorded_sweep_angles_reproduce_the_recorded_fixes(tmp_path):
    from roverbed.igps import default_room
    from roverbed.igps.fix import solve_fixes
    sc = _line("timestamped", duration_s=2.0, record_sensor=True, rover=[
        {"start": [4.0, 3.0, 0.0], "waypoints": [[9.0, 3.0]]}, {"start": [8.0, 9.0, 90.0], "waypoints": [[8.0, 14.0]]}])
    simulate(sc, tmp_path / "s.mcap")
    log = read_log(tmp_path / "s.mcap")
    sweep = log.table("/rover/sensor", ["sweep"])["sweep"]          # (K, R, M, 2)
    fix = log.table("/rover/fix", ["x", "y", "z"])
    k, r, m, _ = sweep.shape
    # without the per-sample angle covariance the weights differ a little: agree within 0.1 mm
    res = solve_fixes(default_room(), sweep.reshape(-1, m, 2), sigma=5e-5)
    assert res.ok.all()
    np.testing.assert_allclose(res.position[:, 0].reshape(k, r), fix["x"], atol=1e-4)
    np.testing.assert_allclose(res.position[:, 1].reshape(k, r), fix["y"], atol=1e-4)


def test_proportional_failure_scenario_orbits_and_ground_track_arrives(tmp_path):
    from dataclasses import replace
    sc = replace(Scenario.load(SCENARIOS / "proportional_failure_roverbed.toml"), duration_s=60.0)
    res = simulate(sc, tmp_path / "p.mcap")
    assert math.isnan(res.arrival_time_s[0])
    tr = extract_track(read_log(tmp_path / "p.mcap"))
    late = tr.time[:, 0] > 30.0
    r = np.hypot(*(tr.position[late, 0] - [5.8, 4.5]).T)
    assert r.min() > sc.controller.acceptance_radius_m and r.max() < 1.5      # circling the waypoint
    assert (tr.leg[late, 0] == 1).all()                                       # the first one was reached
    gt = replace(sc, controller=msgspec.structs.replace(sc.controller, law="ground_track"))
    assert simulate(gt, None).arrival_time_s[0] < 30.0
