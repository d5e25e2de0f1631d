"""Scenario files: every shipped scenario loads; errors name the field."""


import pytest

from roverbed._validate import MAX_FILE_BYTES, InputError
from roverbed.sim import Scenario, scenario_from_dict
from roverbed.sim.scenario import SCENARIOS_DIR

SCENARIOS = sorted((SCENARIOS_DIR).glob("*.toml"))

BASE = {"rover": [{"start": [4.0, 3.0, 30.0], "waypoints": [[8.0, 3.0]]}]}


def _with(**over):
    d = {k: v for k, v in BASE.items()}
    d.update(over)
    return d


def test_every_shipped_scenario_loads_and_each_thesis_experiment_comes_in_both_configurations():
    assert len(SCENARIOS) >= 14
    names = {p.stem for p in SCENARIOS}
    for p in SCENARIOS:
        sc = Scenario.load(p)
        assert sc.name == p.stem
        assert sc.text == p.read_text(encoding="utf-8")
        kind = p.stem.rsplit("_", 1)[1]
        if kind not in ("thesis", "roverbed"):  # beyond the thesis: no thesis configuration to pair with
            continue
        other = p.stem.rsplit("_", 1)[0] + ("_roverbed" if kind == "thesis" else "_thesis")
        assert other in names
        assert sc.estimator.mode == ("thesis" if kind == "thesis" else "timestamped")


def test_thesis_configuration_values():
    sc = Scenario.load(next(p for p in SCENARIOS if p.stem == "line30_thesis"))
    cfg = sc.onboard_config()
    assert sc.sensor.rate_hz == 20.0 and sc.loop_period_s == 0.2 and sc.estimator.jitter
    assert cfg.controller.kv == 4.8 and cfg.controller.tau_s == pytest.approx(2.0)   # Kp = 2.4
    rb = Scenario.load(next(p for p in SCENARIOS if p.stem == "line30_roverbed"))
    assert rb.loop_period_s == pytest.approx(0.05)


def test_the_passing_band_is_the_thesis_rule_without_avoidance_and_half_a_metre_with_it():
    import math

    from roverbed.schema.mission import AVOIDANCE_PASSING_BAND_M

    two = {"rover": [{"start": [4.0, 3.0, 0.0], "waypoints": [[8.0, 3.0]]},
                     {"start": [4.0, 6.0, 0.0], "waypoints": [[8.0, 6.0]]}]}
    on = scenario_from_dict(two, "two.toml")                              # avoidance on: two rovers
    assert on.avoidance_on and on.onboard_config().controller.passing_band_m == AVOIDANCE_PASSING_BAND_M == 0.5
    off = scenario_from_dict({**two, "avoidance": {"enabled": False}}, "two.toml")
    assert math.isinf(off.onboard_config().controller.passing_band_m)
    own = scenario_from_dict({**two, "controller": {"passing_band_m": 2.0}}, "two.toml")
    assert own.onboard_config().controller.passing_band_m == 2.0
    assert math.isinf(Scenario.load(SCENARIOS_DIR / "line30_thesis.toml").onboard_config().controller.passing_band_m)


@pytest.mark.parametrize("data, match", [
    (_with(controler={}), r"unknown field 'controler' \(did you mean 'controller'\?\)"),
    (_with(controller={"kv": "fast"}), r"controller\.kv: expected a number"),
    (_with(controller={"kv": 4.0, "design_width_m": 0.5}), r"controller\.kv: give either"),
    (_with(controller={"design_poles": [-1, -1]}), r"controller\.design_poles: needs design_width_m"),
    (_with(controller={"design_width_m": 0.58, "design_poles": [-1e-9, -1e-9]}),
     r"s\.toml: controller\.design_poles: poles must be within \[-20, -0\.01\] rad/s"),
    (_with(controller={"design_width_m": 0.58, "design_poles": [-1e9, -1e9]}), r"controller\.design_poles: poles"),
    (_with(controller={"max_intercept_deg": 120}), r"controller\.max_intercept_deg: 120 is out of range"),
    (_with(estimator={"mode": "timestamp"}), r"estimator\.mode: 'timestamp' is not one of .*did you mean 'timestamped'"),
    (_with(sensor={"rate_hz": 100}), r"sensor\.rate_hz: 100 is out of range"),
    (_with(vehicle={"model": "slip", "width_m": 0.4}), r"vehicle\.width_m: only the plain model"),
    (_with(duration_s=-1), r"duration_s: -1 is out of range"),
    ({"rover": [{"start": [1, 2], "waypoints": [[1, 1]]}]}, r"rover\[0\]\.start: expected a list of 3 numbers"),
    ({"rover": [{"start": [1, 2, 0], "waypoints": []}]}, r"rover\[0\]\.waypoints: expected a list"),
    ({"rover": [{"start": [1, 2, 0], "waypoints": [[1, "a"]]}]}, r"rover\[0\]\.waypoints\[0\]\[1\]: expected a finite number"),
    ({"rover": [{"start": [1, 2, 0], "waypoints": [[1, 1]], "id": 3},
                {"start": [1, 2, 0], "waypoints": [[1, 1]], "id": 3}]}, r"rover\[1\]\.id: 3 is used"),
    ({"rover": [{"start": [1, 2, 0], "waypoint": [[1, 1]]}]}, r"rover\[0\]: unknown field 'waypoint' \(did you mean"),
    ({"rover": [{"start": [1, 2, 0], "waypoints": [[1, 1]], "sensor_phase_s": 0.06}]},
     r"rover\[0\]\.sensor_phase_s: 0\.06 is out of range"),
    ({"rover": [{"start": [1e30, 2, 0], "waypoints": [[1, 1]]}]},
     r"s\.toml: rover\[0\]\.start: \(1e\+30, 2\) is off the room's floor x \[-1\.5, 17\.5\]"),
    ({"rover": [{"start": [1, 2, 0], "waypoints": [[1, 1], [30, 3]]}]}, r"rover\[0\]\.waypoints\[1\]: \(30, 3\) is off"),
    ({}, r"missing field 'rover'"),
    (_with(room="nowhere.toml"), r"room: no such room file 'nowhere\.toml'"),
])
def test_errors_name_the_field(data, match):
    with pytest.raises(InputError, match=match):
        scenario_from_dict(data, "s.toml")


def test_file_errors(tmp_path):
    with pytest.raises(InputError, match="no such scenario file"):
        Scenario.load(tmp_path / "missing.toml")
    with pytest.raises(InputError, match="not a regular file"):   # a device is never read (it has no end)
        Scenario.load("/dev/zero")
    with pytest.raises(InputError, match="not a regular file"):
        Scenario.load(tmp_path)
    huge = tmp_path / "huge.toml"
    with huge.open("wb") as f:   # a sparse file: larger than the limit, nothing written
        f.truncate(MAX_FILE_BYTES + 1)
    with pytest.raises(InputError, match="larger than 64 MiB"):
        Scenario.load(huge)
    bad = tmp_path / "bad.toml"
    bad.write_text("duration_s = = 3\n")
    with pytest.raises(InputError, match="bad.toml: not valid TOML"):
        Scenario.load(bad)
