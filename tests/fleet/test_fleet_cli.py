"""The fleet commands in-process: bad input is one line and exit 2; ``live`` leaves the run and its metrics."""

import json

import numpy as np
import pytest

from roverbed.cli import main
from roverbed.runlog import read_log

from fleetprocs import write_mission


@pytest.mark.parametrize("argv, words", [
    (["base", "nowhere.toml", "--no-multicast"], "no such scenario file"),
    (["rover", "--id", "1", "--robot", "roomba", "--no-multicast"], "--robot roomba: unknown driver"),
    (["rover", "--id", "1", "--robot", "p3at", "--no-multicast"], "give the serial port"),
    (["rover", "--id", "1", "--positioning", "gps", "--no-multicast"], "--positioning gps: unknown driver"),
    (["rover", "--id", "1", "--positioning", "zenoh", "--no-multicast"], "give the key the fixes are published on"),
    (["rover", "--id", "1", "--positioning", "zenoh:lab/$x", "--no-multicast"], "give the key"),
    (["rover", "--id", "1", "--positioning", "odometry:x", "--no-multicast"], "--positioning odometry:x: unknown"),
    (["rover", "--id", "1", "--positioning", "odometry", "--no-multicast"], "a simulated body reports no odometry"),
    (["rover", "--id", "1", "--fix-timeout", "0", "--no-multicast"], "fix_timeout_s"),
    (["rover", "--id", "1", "--mode", "client", "--no-multicast"], "a client needs a router"),
    (["world", "default", "--no-multicast"], "give --mission"),
    (["world", "nowhere.toml", "--rovers", "2", "--no-multicast"], "nowhere.toml"),
    (["world", "default", "--rovers", "2", "--watchdog", "0", "--no-multicast"], "--watchdog 0: expected a time in"),
    (["world", "default", "--rovers", "2", "--watchdog", "nan", "--no-multicast"], "--watchdog nan: expected a time"),
    (["world", "default", "--rovers", "1", "--arcos", "8101", "--arcos-type", "roomba", "--no-multicast"],
     "--arcos-type: robot type 'roomba' unknown"),
    (["live", "nowhere.toml", "--out", "x"], "no such scenario file"),
    (["command", "explode"], "invalid choice"),
    (["rover", "--id", "3-1", "--no-multicast"], "--id 3-1: expected a rover id"),
    (["rover", "--id", "1,1", "--no-multicast"], "an id appears twice"),
    (["rover", "--id", "1-2", "--robot", "p3at:/dev/null", "--no-multicast"], "one real robot per rover program"),
    (["rover", "--id", "1", "--keys", "nokeys", "--no-multicast"], "nokeys: no fleet.toml"),
    (["base", "nowhere.toml", "--keys", "nokeys", "--no-multicast"], "no such scenario file"),
    (["keys", "init", "k", "--rovers", "x"], "--rovers x: expected a rover id"),
    (["keys", "init", "k", "--fleet", "a/b", "--rovers", "1"], "`fleet` must be a non-empty name"),
    (["keys", "add", "k", "--rovers", "1"], "k/base.key: no such key file"),
])
def test_bad_input_is_one_line_and_exit_2(argv, words, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "\n" not in err and "Traceback" not in err


def test_live_runs_a_mission_and_leaves_its_record(tmp_path, capsys):
    rovers = [dict(id=1, x=2.0, y=2.0, h=0.0, wp="[[3.0, 2.0]]"), dict(id=2, x=2.0, y=4.0, h=0.0, wp="[[3.0, 4.0]]")]
    mission = write_mission(tmp_path / "m.toml", rovers, duration=20.0)
    out = tmp_path / "out"
    assert main(["live", str(mission), "--out", str(out), "--lead", "1", "--timeout", "60"]) == 0
    text = capsys.readouterr().out
    assert "live run of test: 2 rovers" in text
    metrics = json.loads((out / "metrics.json").read_text())
    for rid in ("1", "2"):
        m = metrics["rovers"][rid]
        # 1 m at 0.25 m/s, aligned with the path: 4 s, and not much more
        assert 3.5 <= m["arrival_time_s"] < 7.0
        assert m["closure_error_m"] < 0.2  # real time on 2 cores: a late step overshoots
    log = read_log(out / "run.mcap")
    assert log.complete and {"/run", "/rover/plan", "/rover/estimate", "/rover/command", "/rover/truth",
                             "/fleet/state"} <= set(log.topics)
    for name in ("router", "world", "rover-1", "rover-2", "base"):
        assert (out / "logs" / f"{name}.log").exists()
    est = log.table("/rover/estimate", ["x", "y"])
    assert np.nanmax(est["x"]) == pytest.approx(3.0, abs=0.2)


ARCOS_MISSION = """
name = "arcos"
duration_s = 25.0
seed = {seed}
[estimator]
mode = "timestamped"
[controller]
design_width_m = 0.5837
max_differential_mps = 0.15
{vehicle}
[[rover]]
id = 1
start = [4.0, 3.0, 0.0]
waypoints = [[6.0, 3.0], [7.5, 3.6]]
"""
# a body that moves exactly as its wheels turn, on the firmware's own wheel base (2 / 0.0034 mm):
# what the robot's odometry sees is then all there is
IDEAL_BODY = "[vehicle]\nmodel = \"plain\"\nwidth_m = 0.588235294\ndisturbance = false"


@pytest.mark.parametrize("positioning, vehicle, closure_m", [
    # the world's iGPS through the real driver path: the stop is the robot's own deceleration ramp
    # (0.25 m/s at the firmware's rate, about 0.07–0.1 m), within the 0.1 m the issue asks for
    ("sim", "", 0.10),
    # odometry alone, on the body of the default vehicle model, would miss by what it cannot see (a per-run
    # speed scale of σ 3 % and slip: 29–233 mm over seeds 1–5, README); on a body without them the driver's
    # odometry path closes within the 0.1 m (53–63 mm over seeds 1–3)
    ("odometry", IDEAL_BODY, 0.10),
])
def test_live_drives_emulated_pioneers_through_the_real_driver(tmp_path, capsys, positioning, vehicle, closure_m):
    from roverbed.experiments.fleet import free_port

    mission = tmp_path / "arcos.toml"
    mission.write_text(ARCOS_MISSION.format(seed=1, vehicle=vehicle))
    out = tmp_path / "out"
    assert main(["live", str(mission), "--out", str(out), "--lead", "2", "--timeout", "60",
                 "--arcos", str(free_port()), "--arcos-positioning", positioning]) == 0
    m = json.loads((out / "metrics.json").read_text())["rovers"]["1"]
    assert m["closure_error_m"] < closure_m           # from the true poses the world recorded
    assert m["crosstrack_rms_m"] < 0.05               # it followed the legs
    assert 12.0 < m["arrival_time_s"] < 20.0          # 3.6 m at 0.25 m/s: 14.5 s, with the corner and the ramps
    world = (out / "logs" / "world.log").read_text()
    # spoken cleanly (no refused packet, no unknown command) and kept alive (the 2 s watchdog never fired)
    assert all(f'"{k}": 0' in world for k in ("bad_packets", "unknown", "bad_args", "watchdog_stops"))


PLANNER_FILE = """
class NoPeriod:
    def update(self, view):
        return []
"""


@pytest.mark.parametrize("argv, words", [
    (["command", "goto", "--rover", "1", "3", "2"], "the following arguments are required: --mission"),
    (["command", "goto", "--rover", "7", "3", "2", "--mission", "{m}"], "--rover 7: no rover 7 in mission test"),
    (["command", "goto", "--rover", "1", "30", "2", "--mission", "{m}"],
     "waypoint 0 (30, 2) is outside the room 'thesis' (x in [-1.5, 17.5], y in [-1.5, 17.5] m)"),
    (["command", "goto", "--rover", "1", "nan", "2", "--mission", "{m}"], "waypoint 0 (nan, 2) is not finite"),
    (["command", "goto", "--rover", "1", "3", "2", "--speed", "5", "--mission", "{m}"],
     "--speed 5: expected a speed in (0, 0.7] m/s"),
    (["command", "goto", "--rover", "1", "3", "2", "--wait", "0", "--mission", "{m}"], "--wait 0: expected a time"),
    (["command", "plan", "--rover", "1", "--mission", "{m}"], "give --waypoints"),
    (["command", "plan", "--rover", "1", "--waypoints", "3,2 4", "--mission", "{m}"], "'4' is not a waypoint x,y"),
    (["command", "plan", "--rover", "1", "--waypoints", " ", "--mission", "{m}"], "give waypoints as"),
    (["command", "plan", "--rover", "1", "--file", "{bad}", "--mission", "{m}"], "colour: not a field of a plan"),
    (["command", "plan", "--rover", "1", "--file", "nowhere.json", "--mission", "{m}"], "nowhere.json"),
    (["command", "stop", "3", "2"], "unrecognized arguments: 3 2"),
    (["base", "{m}", "--planner", "nowhere_at_all:Thing", "--no-multicast"], "--planner: no module named"),
    (["base", "{m}", "--planner", "{p}:Missing", "--no-multicast"], "has no 'Missing'"),
    (["base", "{m}", "--planner", "{p}:NoPeriod", "--no-multicast"], "does not implement Planner"),
    (["live", "{m}", "--out", "x", "--planner", "absent.py:P"], "--planner: no such file"),
])
def test_bad_plans_and_planners_are_one_line_and_exit_2(argv, words, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    m = write_mission(tmp_path / "m.toml", [dict(id=1, x=2.0, y=2.0, h=0.0, wp="[[3.0, 2.0]]")])
    (tmp_path / "bad.toml").write_text("waypoints = [[3.0, 2.0]]\ncolour = 'red'\n")
    (tmp_path / "planners.py").write_text(PLANNER_FILE)
    argv = [a.format(m=m, bad=tmp_path / "bad.toml", p=tmp_path / "planners.py") for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "\n" not in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()  # refused before anything started


def test_plan_waypoints_parse_from_text_and_from_toml_and_json_files(tmp_path):
    from roverbed.experiments.fleet import parse_waypoints, read_plan_file

    np.testing.assert_array_equal(parse_waypoints("1,2 3.5,-4;5e-1,6"), [[1, 2], [3.5, -4], [0.5, 6]])
    (tmp_path / "p.toml").write_text("waypoints = [[1.0, 2.0], [3, 4]]\nspeed = 0.2\n")
    (tmp_path / "p.json").write_text('{"waypoints": [[1, 2]]}')
    wp, speed = read_plan_file(str(tmp_path / "p.toml"))
    np.testing.assert_array_equal(wp, [[1, 2], [3, 4]])
    assert speed == 0.2
    wp, speed = read_plan_file(str(tmp_path / "p.json"))
    np.testing.assert_array_equal(wp, [[1, 2]])
    assert speed is None


def test_the_base_takes_the_missions_planner_with_its_params_and_period_unless_one_is_given(tmp_path, monkeypatch):
    from roverbed.examples.planners import ConsensusRendezvous, MovedWaypoint
    from roverbed.experiments.fleet import make_planner
    from roverbed.sim.scenario import load_scenario

    monkeypatch.chdir(tmp_path)
    m = write_mission(tmp_path / "m.toml", [dict(id=1, x=2.0, y=2.0, h=0.0, wp="[[3.0, 2.0]]")])
    with open(m, "a") as f:
        f.write('[planner]\nclass = "roverbed.examples.planners:MovedWaypoint"\n'
                'params = {rover = 1, at_s = 2.0, shift_m = [0.0, 1.0]}\nperiod_s = 0.25\n')
    sc = load_scenario(str(m))
    planner, period = make_planner(sc)
    assert isinstance(planner, MovedWaypoint) and planner.at_s == 2.0 and period == 0.25
    planner, period = make_planner(sc, "roverbed.examples.planners:ConsensusRendezvous")
    assert isinstance(planner, ConsensusRendezvous) and period is None  # its own period_s


def test_keys_init_makes_a_fleets_keys_once_and_each_program_loads_its_own(tmp_path, capsys):
    from roverbed.fleet.auth import load_credentials

    d = tmp_path / "keys"
    assert main(["keys", "init", str(d), "--fleet", "lab", "--rovers", "1-3"]) == 0
    said = capsys.readouterr().out
    assert "keys of fleet 'lab'" in said and "7 files written" in said  # fleet.toml, base, world, positioning, 3 rovers
    assert main(["keys", "init", str(d), "--fleet", "lab", "--rovers", "1-3"]) == 2  # never overwritten by mistake
    assert "keys already there (--force to overwrite them)" in capsys.readouterr().err
    assert main(["keys", "add", str(d), "--rovers", "4"]) == 0
    for role in ("base", "world", "positioning", [1, 2, 3, 4]):
        assert load_credentials(d, "lab", role).fleet == "lab"
    assert main(["rover", "--id", "1", "--keys", str(d), "--fleet", "other", "--no-multicast"]) == 2
    assert "keys of the fleet 'lab', not of 'other'" in capsys.readouterr().err
