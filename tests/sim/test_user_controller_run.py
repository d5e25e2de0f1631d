"""A researcher's control law named in a mission (``[controller] class = "file.py:Class"``), defined
in this test file and not in the package: it runs through ``roverbed run`` and drives a rover to its
waypoint as its closed form says (judged from the log's truth); bad ``class`` or ``params`` are
errors naming the field; a law that raises in the simulator is an error naming it.

This file is also loaded by the rover programs of the live tests (tests/fleet), as a user's law
file would be: it imports nothing but numpy, pytest and roverbed."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from roverbed._validate import InputError
from roverbed.control import ControlStep, advance_plan

HERE = Path(__file__).resolve()


class PurePursuit:
    """Steers straight at the waypoint it drives to, ``ΔV = gain·V·wrap(bearing − heading)``
    (|ΔV| ≤ 0.3 m/s), at each rover's plan speed (``speed_mps`` where the plan has none); the
    waypoint is reached within ``acceptance_radius_m``, and a rover whose plan is done stands."""

    command_dim = 2

    def __init__(self, gain=2.0, speed_mps=0.25, acceptance_radius_m=0.1):
        if not gain > 0:
            raise ValueError(f"gain must be positive, got {gain}")
        self.gain, self.speed_mps, self.acceptance_radius_m = float(gain), float(speed_mps), acceptance_radius_m

    def initial_state(self, count):
        return None

    def step(self, plan, plan_state, estimate, state):
        ps = advance_plan(plan, plan_state, estimate.position, acceptance_radius_m=self.acceptance_radius_m,
                          switch_on_passing=False)
        d = ps.target_point(plan) - estimate.position
        bearing = np.arctan2(d[:, 1], d[:, 0])
        error = (bearing - estimate.heading + np.pi) % (2 * np.pi) - np.pi
        v = plan.speeds(self.speed_mps)
        dv = np.clip(self.gain * v * error, -0.3, 0.3)
        command = np.where(ps.done[:, None], 0.0, np.column_stack([v, dv]))
        return ControlStep(command, ps, None, bearing, np.full(v.shape, np.nan))


class Exploding(PurePursuit):
    """Raises once a rover has driven ``after_m`` from x = 4 (a law with a bug)."""

    def __init__(self, after_m=0.5, **kw):
        super().__init__(**kw)
        self.after_m = after_m

    def step(self, plan, plan_state, estimate, state):
        if (estimate.position[:, 0] > 4.0 + self.after_m).any():
            raise ZeroDivisionError("the law divided by zero")
        return super().step(plan, plan_state, estimate, state)


class NotALaw:
    """Has no step: not a Controller."""

    command_dim = 2


MISSION = """
name = "pursuit"
duration_s = {duration}
[sensor]
rate_hz = 20.0
[estimator]
mode = "timestamped"
[controller]
class = "{cls}"
speed_mps = {speed}
acceptance_radius_m = 0.1
{params}
[vehicle]
model = "plain"
disturbance = false
[[rover]]
start = [4.0, 3.0, 0.0]
waypoints = [[7.0, 3.0]]
"""


def write_mission(directory: Path, cls: str, *, speed=0.2, duration=20.0, params="params = { gain = 2.0 }",
                  extra="") -> Path:
    """A one-rover mission in ``directory`` driving the law ``cls`` 3 m along +x from (4, 3)."""
    path = directory / "pursuit.toml"
    path.write_text(MISSION.format(cls=cls, speed=speed, duration=duration, params=params) + extra)
    return path


def _relative(tmp_path: Path) -> str:
    return os.path.relpath(HERE, tmp_path)


def test_the_mission_names_the_class_relative_to_itself_and_it_is_made_absolute_at_load(tmp_path):
    from roverbed.sim import Scenario

    sc = Scenario.load(write_mission(tmp_path, f"{_relative(tmp_path)}:PurePursuit"))
    assert sc.controller.cls == f"{HERE}:PurePursuit"  # what the plan messages carry to the rover programs
    assert sc.onboard.controller.cls == f"{HERE}:PurePursuit"
    law = sc.onboard_config().control_law
    assert type(law).__name__ == "PurePursuit"
    # the [controller] table's speed and radius reach the constructor that names them, params the rest
    assert (law.gain, law.speed_mps, law.acceptance_radius_m) == (2.0, 0.2, 0.1)
    np.testing.assert_array_equal(sc.plan().speed, [0.2])


def test_a_law_of_this_file_drives_to_its_waypoint_in_distance_over_speed_through_roverbed_run(tmp_path, capsys):
    from roverbed.cli import main
    from roverbed.runlog import read_log

    out = tmp_path / "out"
    mission = write_mission(tmp_path, f"{_relative(tmp_path)}:PurePursuit", speed=0.2)
    assert main(["run", str(mission), "--out", str(out)]) == 0
    log = read_log(out / "run.mcap")
    run = log.messages["/run"][0]
    assert run["law"] == f"{HERE.name}:PurePursuit" and run["kv"] is None
    truth = log.table("/rover/truth", ["time", "x", "y"])
    t, x, y = (np.asarray(truth[k], dtype=float).ravel() for k in ("time", "x", "y"))
    dist = np.hypot(7.0 - x, 3.0 - y)
    arrived = t[np.argmax(dist <= 0.1)]
    # it faces its waypoint: straight at V over the 3 m less the acceptance radius, after its first
    # fix and the estimate's lag (a few sensor periods) — the closed form (3 − 0.1)/0.2 = 14.5 s
    # (measured over seeds 1–5: 14.56–14.59 s)
    assert arrived == pytest.approx((3.0 - 0.1) / 0.2, abs=0.15)
    assert np.abs(y - 3.0).max() < 0.01                     # straight: the estimate's noise, no more (≤ 0.2 mm)
    assert 0.07 < dist[-1] < 0.1 + 0.2 * 0.05                # it stopped where it was done (within a tick)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["rovers"]["1"]["arrival_time_s"] == pytest.approx((3.0 - 0.1) / 0.2, abs=0.3)


def test_a_law_that_raises_in_the_simulator_stops_the_rovers_is_recorded_and_run_exits_1(tmp_path):
    from roverbed.runlog import read_log
    from roverbed.sim import Scenario, simulate

    mission = write_mission(tmp_path, f"{HERE}:Exploding", duration=6.0)
    res = simulate(Scenario.load(mission), tmp_path / "run.mcap")
    assert res.controller_error.startswith(f"controller {HERE.name}:Exploding: step raised ZeroDivisionError: "
                                           "the law divided by zero")
    log = read_log(tmp_path / "run.mcap")
    (err,) = log.messages["/onboard/error"]
    assert err["error"] == res.controller_error
    # the world went on being recorded to the end, and the rover stood still from the fault on
    truth = log.messages["/rover/truth"]
    assert truth[-1]["time"][0] == pytest.approx(6.0, abs=0.06)
    after = [m["x"][0] for m in truth if m["time"][0] > err["t"] + 0.06]
    assert after and max(after) - min(after) < 1e-6
    assert 4.5 <= after[-1] <= 4.6  # it stopped just past the 0.5 m after which the law raises
    cli = subprocess.run([sys.executable, "-m", "roverbed.cli", "run", str(mission), "--out", str(tmp_path / "o")],
                         capture_output=True, text=True, timeout=120)
    assert cli.returncode == 1
    assert cli.stderr.strip().splitlines() == [f"roverbed run: {res.controller_error}"]
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["controller_error"] == res.controller_error


@pytest.mark.parametrize("cls, params, extra, words", [
    ("nowhere.py:PurePursuit", "", "", "controller.class: no such file"),
    ("{here}:Nope", "", "", "controller.class: {name} has no 'Nope'"),
    ("{here}:NotALaw", "", "", "controller.class: {here}:NotALaw does not implement Controller"),
    ("{here}:PurePursuit", "params = { gain = -1.0 }", "", r"controller.class: .*failed \(ValueError: gain must be"),
    ("{here}:PurePursuit", "params = { gian = 2.0 }", "", r"controller.class: .*failed \(TypeError: .*'gian'"),
    ("{here}", "", "", "controller.class: expected 'module:Name' or 'file.py:Name'"),
    ("no_such_module_here:Law", "", "", "controller.class: no module named 'no_such_module_here'"),
    ("{here}:PurePursuit", "kv = 4.8", "", "controller.kv: a setting of the built-in law, meaningless with `class`"),
    ("{here}:PurePursuit", 'law = "proportional"', "", "controller.law: a setting of the built-in law"),
    ("{here}:PurePursuit", "params = { gain = { a = 1 } }", "", "controller.params: expected true or false, an "
                                                                  "integer, a number, a string or a list"),
    ("{here}:PurePursuit", "params = { speed_mps = 0.3 }", "", "controller.params: give speed_mps as "
                                                                "controller.speed_mps"),
    ("{here}:PurePursuit", 'params = { "not a name" = 1 }', "", "controller.params: 'not a name' is not"),
    ("{here}:PurePursuit", "params = { gain = [%s] }" % ", ".join(["1"] * 1001), "",
     "controller.params: expected a list of at most 1000 items"),
])
def test_bad_class_or_params_are_input_errors_naming_the_field(tmp_path, cls, params, extra, words):
    from roverbed.sim import Scenario

    path = write_mission(tmp_path, cls.format(here=HERE), params=params, extra=extra)
    with pytest.raises(InputError, match=f"pursuit.toml: {words.format(here=HERE, name=HERE)}"):
        Scenario.load(path)


def test_params_need_a_class_and_a_class_is_not_the_built_in_law(tmp_path):
    from roverbed.schema.mission import ControllerSpec
    from roverbed.sim import Scenario

    path = tmp_path / "m.toml"
    path.write_text("[controller]\nparams = { gain = 2.0 }\n[[rover]]\nstart = [4, 3, 0]\nwaypoints = [[7, 3]]\n")
    with pytest.raises(InputError, match="m.toml: controller.params: keyword arguments of `class`, which is not given"):
        Scenario.load(path)
    with pytest.raises(ValueError, match="class: .* is a law of its own"):
        ControllerSpec(cls=f"{HERE}:PurePursuit").config(0.05)
    assert math.isclose(ControllerSpec().controller(0.05).speed_mps, 0.25)  # no class: the built-in settings
