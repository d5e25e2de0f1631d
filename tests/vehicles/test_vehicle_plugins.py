"""Vehicles as plug-ins: ``[vehicle] class`` and ``params`` in a mission, built through the Vehicle protocol."""

import textwrap

import numpy as np
import pytest

from roverbed._validate import InputError
from roverbed.sim import Scenario, scenario_from_dict
from roverbed.vehicles import SkidSteer

ROVER = [{"start": [4.0, 3.0, 0.0], "waypoints": [[7.0, 3.0]]}]

CRAFT = textwrap.dedent('''
    import numpy as np

    from roverbed.vehicles import CommandLimits


    class Drifter:
        """Moves at its commanded velocity (vx, vy); ``gain`` scales it."""

        state_dim = 3
        command_dim = 2

        def __init__(self, gain=1.0, tags=()):
            if gain <= 0:
                raise ValueError("gain must be positive")
            self.gain = gain
            self.tags = list(tags)

        @property
        def limits(self):
            return CommandLimits(1.0)

        def initial_state(self, pose, rng=None):
            return np.array(pose, dtype=float).reshape(-1, 3)

        def move(self, state, command, dt):
            out = state.copy()
            out[:, :2] += self.gain * np.asarray(command)[:, :2] * np.reshape(dt, (-1, 1))
            return out

        def evolve(self, state, command, dt, rng=None):
            return state.copy()

        def step(self, state, command, dt, rng=None):
            return self.evolve(self.move(state, command, dt), command, dt, rng)


    class NotAVehicle:
        def __init__(self, **kw):
            pass
''')


@pytest.fixture
def craft_dir(tmp_path):
    (tmp_path / "craft.py").write_text(CRAFT, encoding="utf-8")
    return tmp_path


def _load(path, vehicle: str) -> Scenario:
    path.write_text(f"[vehicle]\n{vehicle}\n[[rover]]\nstart = [4.0, 3.0, 0.0]\nwaypoints = [[7.0, 3.0]]\n",
                    encoding="utf-8")
    return Scenario.load(path)


def test_a_relative_vehicle_file_is_resolved_against_the_mission_and_built_with_its_params(craft_dir, monkeypatch):
    sub = craft_dir / "missions"
    sub.mkdir()
    monkeypatch.chdir(sub)   # the working directory is not where the file is looked for
    sc = _load(craft_dir / "m.toml", 'class = "craft.py:Drifter"\nparams = { gain = 2.0, tags = ["a", "b"] }')
    assert sc.vehicle.cls == f"{(craft_dir / 'craft.py').resolve()}:Drifter"
    car = sc.vehicle.vehicle()
    assert type(car).__name__ == "Drifter" and car.gain == 2.0 and car.tags == ["a", "b"]
    # it moves as its own law says: 2 × (0.5, 0) m/s for 1 s
    moved = car.move(car.initial_state([[1.0, 1.0, 0.0]]), np.array([[0.5, 0.0]]), 1.0)
    assert moved[0, :2] == pytest.approx([2.0, 1.0])
    assert sc.vehicle.label.endswith("craft.py:Drifter")


def test_a_module_vehicle_class_and_the_builtin_one():
    sc = scenario_from_dict({"rover": ROVER, "vehicle": {"class": "roverbed.vehicles:SkidSteer",
                                                         "params": {"slip": False, "disturbance": False}}})
    car = sc.vehicle.vehicle()
    assert isinstance(car, SkidSteer) and not car.slip and not car.disturbance
    plain = scenario_from_dict({"rover": ROVER}).vehicle
    assert plain.label == "slip" and plain.vehicle().slip and plain.vehicle().disturbance


@pytest.mark.parametrize("vehicle, match", [
    ('class = "craft.py:Drifter"\nmodel = "slip"', r"m\.toml: vehicle\.model: a P3-AT field, refused with class"),
    ('class = "craft.py:Drifter"\ndisturbance = false', r"m\.toml: vehicle\.disturbance: a P3-AT field"),
    ('params = { gain = 2.0 }', r"m\.toml: vehicle\.params: keyword arguments of `class`, which is not given"),
    ('class = "craft.py:Nowhere"', r"m\.toml: vehicle\.class: .*craft\.py has no 'Nowhere'"),
    ('class = "nothere.py:Drifter"', r"m\.toml: vehicle\.class: no such file .*nothere\.py"),
    ('class = "no_such_module_xyz:Drifter"', r"m\.toml: vehicle\.class: no module named 'no_such_module_xyz'"),
    ('class = "Drifter"', r"m\.toml: vehicle\.class: expected 'module:Name' or 'file\.py:Name'"),
    ('class = "craft.py:Drifter"\nparams = { gain = -1.0 }',
     r"m\.toml: vehicle\.class: .*Drifter\(gain=\.\.\.\) failed \(ValueError: gain must be positive\)"),
    ('class = "craft.py:Drifter"\nparams = { wings = 2 }', r"m\.toml: vehicle\.class: .*unexpected keyword"),
    ('class = "craft.py:NotAVehicle"', r"m\.toml: vehicle\.class: .*NotAVehicle does not implement Vehicle"),
    ('class = "craft.py:Drifter"\nparams = { gain = { a = 1 } }',
     r"m\.toml: vehicle\.params: expected true or false, an integer, a number, a string or a list"),
    ('class = "craft.py:Drifter"\nparams = { "1st" = 1 }',
     r"m\.toml: vehicle\.params: '1st' is not a keyword argument's name"),
    ('klass = "craft.py:Drifter"', r"m\.toml: vehicle: unknown field 'klass' \(did you mean 'class'\?\)"),
    ('class = 3', r"m\.toml: vehicle\.class: expected a string, got 3"),
])
def test_vehicle_plugin_errors_name_the_field(craft_dir, vehicle, match):
    with pytest.raises(InputError, match=match):
        _load(craft_dir / "m.toml", vehicle)


def test_params_are_bounded(craft_dir):
    many = ", ".join(f"k{i} = 1" for i in range(65))
    with pytest.raises(InputError, match=r"vehicle\.params: expected a table of at most 64 entries"):
        _load(craft_dir / "m.toml", f'class = "craft.py:Drifter"\nparams = {{ {many} }}')
    with pytest.raises(InputError, match=r"vehicle\.params.*at most 1000 items"):
        _load(craft_dir / "m.toml", f'class = "craft.py:Drifter"\nparams = {{ tags = {list(range(1001))} }}')
