"""The large-fleet sensor model in the closed loop and in the mission: a line run's cross-track error
and its filter's position error under the gaussian model agree with the full model's over six
seeds (and a noise level that is not the full model's does not); the default stays the full
model; what the gaussian model cannot do is refused."""

import tomllib

import numpy as np
import pytest

from roverbed._validate import InputError
from roverbed.runlog import read_log
from roverbed.sim import Simulation, scenario_from_dict, simulate
from roverbed.sim.scenario import SCENARIOS_DIR

SEEDS = range(1, 7)


def _line(seed, **sensor):
    d = tomllib.loads((SCENARIOS_DIR / "line30_roverbed.toml").read_text(encoding="utf-8"))
    d["seed"] = seed
    d["sensor"].update(sensor)
    return scenario_from_dict(d)


def _line_statistics(sc, settle_s=10.0):
    """The time-stamped line run (a 30° start onto y = 3 m): the RMS cross-track error of the true
    position once settled (t > settle_s, until the rover is done), and the RMS of its filter's
    position error (the estimate at each fix's time against the truth then; the first second
    left out), m."""
    sim = Simulation(sc)
    assert sim.compiled
    cross, est = [], []
    while sim.step_window():          # after a window: the truth and the filter both at the fix's time
        est.append(sim.ob.track.x[0, :2] - sim.stage.state[0, :2])
        if sim.t > settle_s and not sim.ob.plan_state.done[0]:
            cross.append(sim.stage.state[0, 1] - 3.0)
    est = np.array(est[20:])
    return float(np.sqrt(np.mean(np.square(cross)))), float(np.sqrt(np.mean(np.square(est))))


def _means(seeds=SEEDS, **sensor):
    s = np.array([_line_statistics(_line(seed, **sensor)) for seed in seeds])
    return s.mean(axis=0)


def test_line_run_under_the_gaussian_model_agrees_with_the_full_model():
    # Bands: the six seeds' mean cross-track RMS within 25 % (its seed-to-seed spread makes the
    # standard error of the difference of the two means 12 % paired by seed, 14 % unpaired), the
    # filter's position error RMS within 10 % (1.6 % paired, 5.4 % unpaired). Measured: cross-track 0.77 mm (full) and 0.80 mm (gaussian),
    # the filter's error 0.166 and 0.165 mm. A model with the noise off or doubled falls outside
    # both bands (noiseless: cross-track 0.18 mm, the filter's error 1e-8 m; the gaussian model
    # with the noise doubled, seeds 1-3 as run here: 1.62 and 0.34 mm).
    full, gauss = _means(model="full"), _means(model="gaussian")
    assert abs(gauss[0] - full[0]) <= 0.25 * full[0], (full, gauss)
    assert abs(gauss[1] - full[1]) <= 0.10 * full[1], (full, gauss)
    doubled = _means(SEEDS[:3], model="gaussian", noise_scale=2.0)
    assert abs(doubled[0] - full[0]) > 0.25 * full[0] and abs(doubled[1] - full[1]) > 0.10 * full[1]


def test_the_full_model_is_the_default():
    sim = Simulation(_line(1))
    assert sim.scenario.sensor.model == "full" and sim.stage.gaussian is None


def test_a_recorded_gaussian_run_logs_its_fixes(tmp_path):
    # recording runs on the reference path, where the gaussian fixes come from the same kernel
    d = tomllib.loads((SCENARIOS_DIR / "line30_roverbed.toml").read_text(encoding="utf-8"))
    d["duration_s"] = 2.0
    d["sensor"]["model"] = "gaussian"
    sc = scenario_from_dict(d)
    res = simulate(sc, tmp_path / "run.mcap")
    fix = read_log(res.log_path).table("/rover/fix")
    assert len(fix["t"]) == 40
    assert np.isfinite(fix["x"]).all() and (fix["status"] == 6).all()   # UNCHECKED: two transmitters
    truth = read_log(res.log_path).table("/rover/truth")
    assert np.abs(fix["x"] - truth["x"][1:]).max() < 5e-3                # fixes where the rover is


def test_what_the_gaussian_model_cannot_do_is_refused():
    rover = [{"start": [5.0, 5.0, 0.0], "waypoints": [[6.0, 5.0]]}]
    with pytest.raises(InputError, match="record_sensor"):
        scenario_from_dict({"rover": rover, "record_sensor": True, "sensor": {"model": "gaussian"}})
    with pytest.raises(InputError, match="sensor.model"):
        scenario_from_dict({"rover": rover, "sensor": {"model": "fast"}})
    d = tomllib.loads((SCENARIOS_DIR / "blimp_square.toml").read_text(encoding="utf-8"))
    d["sensor"]["model"] = "gaussian"
    blimp = scenario_from_dict(d)
    with pytest.raises(InputError, match="sensor.model: .* leaves the floor"):
        Simulation(blimp)
