"""Stepping the lockstep simulator and planners in it: the stepped run is the same run, a re-plan
is driven (checked against the true track and the closed-form arrival), start times hold a rover,
a planner's faults stop the fleet and are recorded, and ``roverbed run`` exits non-zero."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from roverbed._validate import InputError
from roverbed.analysis.metrics import run_metrics
from roverbed.cli import main
from roverbed.planning import PlannerError, PlanUpdate
from roverbed.runlog import read_log
from roverbed.sim import Scenario, Simulation, scenario_from_dict, simulate
from roverbed.sim.scenario import SCENARIOS_DIR

QUIET = {"model": "plain", "disturbance": False}


def _line(mode="timestamped", duration=20.0, **over):
    d = {"duration_s": duration, "estimator": {"mode": mode},
         "controller": {"design_width_m": 150 / 257, "design_poles": [-1.5, -1.5]},
         "rover": [{"start": [4.0, 3.0, 0.0], "waypoints": [[7.0, 3.0]]},
                   {"start": [4.0, 6.0, 0.0], "waypoints": [[7.0, 6.0]]}]}
    d.update(over)
    return scenario_from_dict(d)


def _truth(path):
    tr = read_log(path).table("/rover/truth", ["time", "x", "y"])
    return tr["time"], np.stack([tr["x"], tr["y"]], axis=-1)


# -- stepping ------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["line30_thesis", "rendezvous_roverbed"])
def test_stepping_in_uneven_chunks_writes_the_same_log_as_simulate(tmp_path, name):
    sc = replace(Scenario.load(SCENARIOS_DIR / f"{name}.toml"), duration_s=6.0)
    res = simulate(sc, tmp_path / "whole.mcap")
    with Simulation(sc, tmp_path / "stepped.mcap") as sim:
        for t in (0.013, 0.7, 0.71, 1.0, 2.333, 2.4, 5.999, 9.0):   # 9 s: past the end, clipped
            sim.advance_to(t)
            assert sim.t >= min(t, 6.0) - 1e-9 and sim.t - t < sim.period
            sim.observe()                       # looking does not disturb the run
        assert not sim.step_window()            # the duration is simulated
    stepped = sim.result()
    assert (tmp_path / "whole.mcap").read_bytes() == (tmp_path / "stepped.mcap").read_bytes()
    np.testing.assert_array_equal(stepped.final_pose, res.final_pose)
    np.testing.assert_array_equal(stepped.arrival_time_s, res.arrival_time_s)
    assert stepped.windows == res.windows == 120 and stepped.planner_error is None


@pytest.mark.parametrize("mode", ["thesis", "timestamped"])
def test_observe_reports_the_logged_estimate_of_the_last_tick(tmp_path, mode):
    """The view is what the rovers logged at their last control tick (the log is a second
    record of the same outputs)."""
    sc = _line(mode, duration=3.0)
    with Simulation(sc, tmp_path / "r.mcap") as sim:
        first = sim.observe()                              # no estimate before the first fix:
        assert np.isnan(first.time).all()                  # the start poses, as placed
        np.testing.assert_array_equal(first.position, [[4.0, 3.0], [4.0, 6.0]])
        np.testing.assert_array_equal(first.heading, [0.0, 0.0])
        sim.advance_to(3.0)
        view = sim.observe()
    est = read_log(tmp_path / "r.mcap").table("/rover/estimate", ["time", "x", "y", "vx", "vy", "heading"])
    for i in range(2):
        last = np.flatnonzero(np.isfinite(est["time"][:, i]))[-1]
        assert view.time[i] == pytest.approx(est["time"][last, i], abs=1e-6)
        np.testing.assert_allclose(view.position[i], [est["x"][last, i], est["y"][last, i]], atol=1e-6)
        np.testing.assert_allclose(view.velocity[i], [est["vx"][last, i], est["vy"][last, i]], atol=1e-6)
        assert view.heading[i] == pytest.approx(est["heading"][last, i], abs=1e-6)
    assert view.mode == ("running", "running") and view.t == pytest.approx(3.0)
    assert list(view.n_waypoints) == [1, 1] and list(view.plan_revision) == [0, 0]
    np.testing.assert_array_equal(view.waypoints[1], [[7.0, 6.0]])


class Every:
    """Records the simulated times it is called at."""

    def __init__(self, period_s):
        self.period_s = period_s
        self.calls, self.started = [], []

    def start(self, view):
        self.started.append(view.t)

    def update(self, view):
        self.calls.append(view.t)
        return []


@pytest.mark.parametrize("period", [0.5, 0.12])
def test_planner_is_called_at_fixed_simulated_times(period):
    """start at 0, then update at the first window boundary at or after each multiple of the
    period: ceil(j p / T) T (T = 0.05 s), never twice at one boundary."""
    pl = Every(period)
    with Simulation(_line(duration=3.0), planner=pl) as sim:
        while sim.step_window():
            pass
    t_win = 0.05
    want = sorted({math.ceil(j * period / t_win - 1e-9) * t_win for j in range(1, 100)
                   if math.ceil(j * period / t_win - 1e-9) * t_win < 3.0 - 1e-9})
    assert pl.started == [0.0]
    np.testing.assert_allclose(pl.calls, want, atol=1e-9)


# -- a re-plan -----------------------------------------------------------------------------------

class Detour:
    """At t ≥ 4 s sends rover 1 to one new waypoint at 0.35 m/s."""

    period_s = 0.5
    goal = (6.5, 4.0)

    def __init__(self):
        self.sent_at = None

    def update(self, view):
        if view.t >= 4.0 and self.sent_at is None:
            self.sent_at = view.t
            return [PlanUpdate(1, np.array([self.goal]), speed=0.35)]
        return []


@pytest.mark.parametrize("mode", ["thesis", "timestamped"])
def test_replanned_rover_reaches_its_new_waypoint_at_the_closed_form_time(tmp_path, mode):
    sc = _line(mode, vehicle=QUIET)
    pl = Detour()
    with Simulation(sc, tmp_path / "r.mcap", planner=pl) as sim:
        while sim.step_window():
            pass
    res = sim.result()
    t_r = pl.sent_at
    assert t_r == pytest.approx(4.0)
    time, pos = _truth(tmp_path / "r.mcap")
    at = np.argmin(np.abs(time[:, 0] - t_r))
    here = pos[at, 0]
    dist = float(np.hypot(*(np.array(Detour.goal) - here)))
    # closed form: the straight distance from where it was over the new speed, less the acceptance
    # radius (0.1 m) it stops at; allowed: the 0.2 s thesis loop (or 0.05 s), the estimate's lag and
    # the 14° turn's extra path — 0.5 s
    want = t_r + (dist - 0.1) / 0.35
    assert res.arrival_time_s[0] == pytest.approx(want, abs=0.5)
    final = pos[-1, 0]
    assert np.hypot(*(final - Detour.goal)) < 0.1 + 0.06
    # rover 2 kept its mission plan
    assert np.hypot(*(pos[-1, 1] - [7.0, 6.0])) < 0.1 + 0.06
    log = read_log(tmp_path / "r.mcap")
    (u,) = log.messages["/planner/update"]
    assert u["rover"] == 1 and u["revision"] == 1 and u["waypoints"] == [list(Detour.goal)]
    assert u["speed"] == 0.35 and u["start_time"] == pytest.approx(t_r) and u["t"] == pytest.approx(t_r)
    cmd = log.table("/rover/command", ["time", "v"])
    after = cmd["time"][:, 0] > t_r + 0.25
    v = cmd["v"][after, 0]
    assert np.nanmax(v) == pytest.approx(0.35)        # the new speed is commanded
    # the metrics follow the re-plan: arrival at the new plan's end, closure to the new waypoint,
    # cross-track from the new leg (from the old one, y = 3, the rover ends 1 m off)
    m = run_metrics(log)["rovers"]["1"]
    assert m["arrival_time_s"] == pytest.approx(res.arrival_time_s[0], abs=1e-6)
    assert m["closure_error_m"] == pytest.approx(np.hypot(*(final - Detour.goal)), abs=1e-6)
    assert m["crosstrack_max_m"] < 0.1


class Faster:
    """At t ≥ 4 s rover 1's speed becomes 0.4 m/s, its plan kept (waypoints None)."""

    period_s = 0.5

    def __init__(self):
        self.sent_at = None

    def update(self, view):
        if view.t >= 4.0 and self.sent_at is None:
            self.sent_at = view.t
            return [PlanUpdate(1, None, speed=0.4)]
        return []


def test_a_speed_only_update_keeps_the_leg_and_changes_the_arrival_by_the_closed_form(tmp_path):
    sc = _line("timestamped", vehicle=QUIET)
    pl = Faster()
    with Simulation(sc, tmp_path / "f.mcap", planner=pl) as sim:
        origin0 = sim.ob.plan_state.origin.copy()
        while sim.step_window():
            if pl.sent_at is not None and not sim.ob.plan_state.done[0]:
                # the leg the rover is on is still the one from its start: progress kept
                np.testing.assert_array_equal(sim.ob.plan_state.origin[0], origin0[0])
    res = sim.result()
    time, pos = _truth(tmp_path / "f.mcap")
    at = np.argmin(np.abs(time[:, 0] - pl.sent_at))
    left = 7.0 - 0.1 - pos[at, 0, 0]   # along the same leg to the acceptance radius
    assert res.arrival_time_s[0] == pytest.approx(pl.sent_at + left / 0.4, abs=0.15)
    assert res.arrival_time_s[1] == pytest.approx((3.0 - 0.1) / 0.25, abs=0.15)   # rover 2 untouched
    log = read_log(tmp_path / "f.mcap")
    (u,) = log.messages["/planner/update"]
    assert u["waypoints"] == [] and u["speed"] == 0.4
    m = run_metrics(log)["rovers"]["1"]     # the metrics keep the leg too: one leg, no new one
    assert m["arrival_time_s"] == pytest.approx(res.arrival_time_s[0], abs=1e-6)
    assert m["closure_error_m"] < 0.1 + 0.06


def test_replan_refuses_an_invalid_update_and_the_view_shows_a_valid_one():
    with Simulation(_line(duration=1.0)) as sim:
        before = sim.observe()
        sim.replan(PlanUpdate(2, [(5.0, 6.0), (5.0, 8.0), (6.0, 8.0)], speed=0.2))
        view = sim.observe()
        assert list(view.plan_revision) == [0, 1] and list(view.n_waypoints) == [1, 3]
        np.testing.assert_array_equal(view.waypoints[1], [[5.0, 6.0], [5.0, 8.0], [6.0, 8.0]])
        np.testing.assert_array_equal(before.waypoints[1], [[7.0, 6.0]])     # an old view is kept
        assert view.waypoints[0] is before.waypoints[0] and not view.waypoints[0].flags.writeable
        with pytest.raises(PlannerError, match="no rover 7"):
            sim.replan(PlanUpdate(7, np.array([[1.0, 1.0]])))
        with pytest.raises(PlannerError, match="speed"):
            sim.replan(PlanUpdate(1, np.array([[1.0, 1.0]]), speed=5.0))


class StartLater:
    """At the start, gives rover 1 a plan to start at 5 s; records the modes it sees."""

    period_s = 0.5

    def __init__(self):
        self.modes = {}

    def start(self, view):
        return [PlanUpdate(1, np.array([[7.0, 3.0]]), start_time_s=5.0)]

    def update(self, view):
        self.modes[round(view.t, 6)] = view.mode[0]
        return []


@pytest.mark.parametrize("mode", ["thesis", "timestamped"])
def test_a_start_time_holds_the_rover_still_until_then(tmp_path, mode):
    sc = _line(mode)           # the slip model with its speed-loop errors: held still all the same
    pl = StartLater()
    with Simulation(sc, tmp_path / "r.mcap", planner=pl) as sim:
        while sim.step_window():
            pass
    time, pos = _truth(tmp_path / "r.mcap")
    before = time[:, 0] < 5.0
    np.testing.assert_array_equal(pos[before, 0], np.broadcast_to(pos[0, 0], pos[before, 0].shape))
    late = time[:, 0] > 6.0
    assert pos[late, 0, 0].max() > pos[0, 0, 0] + 0.2     # then it drives
    assert pos[time[:, 1] < 5.0, 1, 0].max() > 4.5        # rover 2 was not held
    assert pl.modes[4.5] == "armed" and pl.modes[5.5] == "running"
    assert sim.result().arrival_time_s[0] > 5.0 + 2.5 / 0.25 * 0.9
    log = read_log(tmp_path / "r.mcap")
    assert log.messages["/planner/update"][0]["start_time"] == 5.0


# -- a planner's faults --------------------------------------------------------------------------

class Faulty:
    """Behaves for 2 s, then faults as ``kind`` says."""

    period_s = 0.5

    def __init__(self, kind):
        self.kind = kind

    def update(self, view):
        if view.t < 2.0:
            return []
        if self.kind == "raise":
            raise RuntimeError("lost its map")
        if self.kind == "not_a_list":
            return {"rover": 1}
        if self.kind == "nan_waypoint":
            return [PlanUpdate(1, np.array([[5.0, math.nan]]))]
        return [PlanUpdate(99, np.array([[5.0, 5.0]]))]


FAULTS = {"raise": "raised RuntimeError: lost its map", "not_a_list": "expected a list of PlanUpdate",
          "nan_waypoint": "must be finite", "unknown_rover": "no rover 99"}


@pytest.mark.parametrize("mode", ["thesis", "timestamped"])
@pytest.mark.parametrize("kind", sorted(FAULTS))
def test_a_faulty_planner_stops_every_rover_and_is_recorded(tmp_path, kind, mode):
    sc = _line(mode, duration=6.0)            # the slip model: a zero command stands still exactly
    with Simulation(sc, tmp_path / "r.mcap", planner=Faulty(kind)) as sim:
        while sim.step_window():
            pass
        assert sim.modes() == ("stopped", "stopped")
    res = sim.result()
    assert FAULTS[kind] in res.planner_error and "Faulty" in res.planner_error
    log = read_log(tmp_path / "r.mcap")
    assert log.complete
    (err,) = log.messages["/planner/error"]
    assert err["t"] == pytest.approx(2.0) and err["error"] == res.planner_error
    time, pos = _truth(tmp_path / "r.mcap")
    assert time.shape[0] == 121                          # the whole run recorded: start + 120 windows
    moving = time[:, 0] < 2.0
    assert (np.hypot(*np.diff(pos[moving], axis=0).T) > 0).any()
    stopped = time[:, 0] > 2.0 + 0.05                     # after the next control period: still
    for i in range(2):
        p = pos[stopped, i]
        np.testing.assert_array_equal(p, np.broadcast_to(p[0], p.shape))
    assert np.isnan(res.arrival_time_s).all()           # stopping is not arriving
    cmd = log.table("/rover/command", ["time", "v", "dv"])
    late = cmd["time"] > 2.0
    assert (cmd["v"][late] == 0).all() and (cmd["dv"][late] == 0).all()
    with pytest.raises(PlannerError, match="stopped"):
        sim.replan(PlanUpdate(1, np.array([[5.0, 5.0]])))


def _mission(tmp_path, planner_table: str, duration=4.0) -> str:
    path = tmp_path / "m.toml"
    path.write_text(f"duration_s = {duration}\n[estimator]\nmode = \"timestamped\"\n"
                    "[[rover]]\nstart = [4, 3, 0]\nwaypoints = [[7, 3]]\n" + planner_table)
    return str(path)


@pytest.mark.parametrize("kind", sorted(FAULTS))
def test_run_with_a_faulty_planner_writes_log_and_metrics_and_exits_1(tmp_path, capsys, kind):
    table = f'[planner]\nclass = "{__file__}:Faulty"\nparams = {{kind = "{kind}"}}\n'
    out = tmp_path / "o"
    assert main(["run", _mission(tmp_path, table), "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "planner" in err[0] and "Faulty" in err[0] and FAULTS[kind] in err[0]
    m = json.loads((out / "metrics.json").read_text())
    assert FAULTS[kind] in m["planner_error"]
    log = read_log(out / "run.mcap")
    assert log.complete and len(log.messages["/rover/truth"]) == 81 and "/planner/error" in log.messages


def test_run_planner_option_overrides_the_mission_and_relative_files_load(tmp_path, capsys, monkeypatch):
    (tmp_path / "plans.py").write_text(
        "from roverbed.planning import PlanUpdate\n"
        "class Away:\n    period_s = 1.0\n    def __init__(self, x=5.0):\n        self.x = x\n"
        "    def update(self, view):\n        return [PlanUpdate(1, [(self.x, 3.0)])] if view.t == 1.0 else []\n")
    mission = _mission(tmp_path, '[planner]\nclass = "plans.py:Away"\nparams = {x = 4.5}\n')
    monkeypatch.chdir("/")                  # the mission's file is found next to the mission
    assert main(["run", mission, "--out", str(tmp_path / "a")]) == 0
    (u,) = read_log(tmp_path / "a" / "run.mcap").messages["/planner/update"]
    assert u["waypoints"] == [[4.5, 3.0]]
    monkeypatch.chdir(tmp_path)             # --planner: relative to the working directory, no params
    assert main(["run", mission, "--out", str(tmp_path / "b"), "--planner", "plans.py:Away"]) == 0
    (u,) = read_log(tmp_path / "b" / "run.mcap").messages["/planner/update"]
    assert u["waypoints"] == [[5.0, 3.0]]
    capsys.readouterr()
    assert main(["run", mission, "--planner", "plans.py:Nowhere"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--planner" in err[0] and "Nowhere" in err[0]


@pytest.mark.parametrize("table, words", [
    ('[planner]\nclass = "nope_no_module:X"\n', "m.toml: planner.class: no module named"),
    ('[planner]\nclas = "a:B"\n', "m.toml: planner: unknown field 'clas' (did you mean 'class'?)"),
    ('[planner]\nclass = "a:B"\nperiod_s = 0\n', "m.toml: planner.period_s: 0 is out of range"),
    ('[planner]\nclass = "a:B"\nparams = {when = 2024-01-01}\n', "m.toml: planner.params: expected JSON values"),
])
def test_planner_table_errors_name_the_file_and_field(tmp_path, capsys, table, words):
    assert main(["run", _mission(tmp_path, table)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err


def test_a_planner_without_period_is_refused():
    class NoPeriod:
        def update(self, view):
            return []

    with pytest.raises(InputError, match="Planner"):
        Simulation(_line(duration=1.0), planner=NoPeriod())
