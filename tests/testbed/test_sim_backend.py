"""The Testbed on the lockstep simulator: a script's observe/send/step/close is deterministic, a
set point sent drives the rover there (truth from the log), the run ends when every rover is
done, a planner runs beside the script."""

import json

import numpy as np
import pytest

import roverbed
from roverbed._validate import InputError
from roverbed.planning import PlanUpdate
from roverbed.runlog import read_log
from roverbed.sim import scenario_from_dict

GOAL = (6.0, 6.5)


def _mission(**over):
    d = {"duration_s": 40.0, "seed": 3, "estimator": {"mode": "timestamped"},
         "controller": {"design_width_m": 150 / 257, "design_poles": [-1.5, -1.5]},
         "rover": [{"start": [3.0, 3.0, 0.0], "waypoints": [[9.0, 3.0]]},
                   {"start": [3.0, 9.0, 0.0], "waypoints": [[6.0, 9.0]]}]}
    d.update(over)
    return scenario_from_dict(d)


def _script(out, seed=None):
    """At 2 s, send rover 1 to GOAL; step until the run is over."""
    seen = []
    with roverbed.Testbed(_mission(), "sim", out=out, seed=seed, period_s=0.25) as tb:
        while tb.step():
            view = tb.observe()
            seen.append((view.t, view.mode[0]))
            if view.t >= 2.0 and view.plan_revision[0] == 0:
                tb.send(int(view.rovers[0]), GOAL, speed=0.3)
        t_end = tb.t
    return tb.metrics, seen, t_end


def test_a_script_is_deterministic_and_a_set_point_drives_the_rover_there(tmp_path):
    m1, seen1, t1 = _script(tmp_path / "a")
    m2, seen2, t2 = _script(tmp_path / "b")
    assert json.dumps(m1) == json.dumps(m2) and seen1 == seen2 and t1 == t2
    assert (tmp_path / "a" / "run.mcap").read_bytes() == (tmp_path / "b" / "run.mcap").read_bytes()
    assert json.loads((tmp_path / "a" / "metrics.json").read_text())["seed"] == 3
    m3, _, _ = _script(tmp_path / "c", seed=4)
    assert json.dumps(m3) != json.dumps(m1)
    # steps of 0.25 s: the run's time advances by whole sensor periods, at least the step
    ts = np.array([t for t, _ in seen1])
    np.testing.assert_allclose(np.diff(ts), 0.25, atol=1e-9)
    log = read_log(tmp_path / "a" / "run.mcap")
    tr = log.table("/rover/truth", ["x", "y"])
    final = np.array([tr["x"][-1, 0], tr["y"][-1, 0]])
    assert np.hypot(*(final - GOAL)) < 0.1 + 0.06          # the acceptance radius and a tolerance
    (u,) = log.messages["/planner/update"]
    assert u["rover"] == 1 and u["waypoints"] == [list(GOAL)] and u["speed"] == 0.3
    # the run ended when both rovers were done, before the 40 s duration
    assert seen1[-1][1] == "finished" or t1 < 40.0
    assert t1 < 40.0 and t1 >= np.nanmax([m1["rovers"][k]["arrival_time_s"] for k in ("1", "2")])


class Sequencer:
    """A planner: sends rover 2 on to a second point once it is finished."""

    period_s = 0.5

    def __init__(self):
        self.sent = False

    def update(self, view):
        i = view.index(2)
        if view.mode[i] == "finished" and not self.sent:
            self.sent = True
            return [PlanUpdate(2, np.array([[6.0, 11.0]]))]
        return []


def test_a_planner_beside_the_script_and_a_temporary_log(tmp_path):
    with roverbed.Testbed(_mission(duration_s=30.0), "sim", planner=Sequencer()) as tb:
        while tb.step():
            pass
    m = tb.metrics
    assert "planner_error" not in m
    assert m["rovers"]["2"]["arrival_time_s"] > 12.0 + 2.0 / 0.25 * 0.9   # 3 m, then 2 m more at 0.25 m/s


def test_a_planner_by_name_and_its_fault(tmp_path):
    with roverbed.Testbed(_mission(duration_s=10.0), "sim", out=tmp_path, planner=f"{__file__}:Broken") as tb:
        while tb.step():
            pass
        assert tb.t < 10.0                      # every rover stopped: the run is over
    assert "Broken" in tb.metrics["planner_error"] and "raised KeyError" in tb.metrics["planner_error"]
    assert "planner_error" in json.loads((tmp_path / "metrics.json").read_text())


class Broken:
    period_s = 1.0

    def update(self, view):
        if view.t >= 1.0:
            raise KeyError("x")
        return []


def test_send_refuses_a_bad_set_point_in_one_line():
    with roverbed.Testbed(_mission(duration_s=2.0), "sim") as tb:
        with pytest.raises(InputError, match="send: .*no rover 5"):
            tb.send(5, (1.0, 1.0))
        with pytest.raises(InputError, match="send: .*finite"):
            tb.send(1, (np.nan, 1.0))
    with pytest.raises(InputError, match="Testbed: planner"):
        roverbed.Testbed(_mission(duration_s=2.0), "sim", planner=42)
    with pytest.raises(InputError, match="no options besides out and planner, got lead_s"):
        roverbed.Testbed(_mission(duration_s=2.0), "sim", lead_s=1.0)
