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
    (["world", "default", "--rovers", "1", "--arcos", "8101", "--arcos-type", "roomba", "--no-multicast"],
     "--arcos-type: robot type 'roomba' unknown"),
    (["live", "nowhere.toml", "--out", "x"], "no such scenario file"),
    (["command", "explode"], "invalid choice"),
    (["rover", "--id", "3-1", "--no-multicast"], "--id 3-1: expected a rover id"),
    (["rover", "--id", "1,1", "--no-multicast"], "an id appears twice"),
    (["rover", "--id", "1-2", "--robot", "p3at:/dev/null", "--no-multicast"], "one real robot per rover program"),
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
    assert main(["live", str(mission), "--out", str(out), "--lead", "2", "--timeout", "60"]) == 0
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
[[rover]]
id = 1
start = [4.0, 3.0, 0.0]
waypoints = [[6.0, 3.0], [7.5, 3.6]]
"""


@pytest.mark.parametrize("positioning, closure_m", [
    # the world's iGPS through the real driver path: the stop is the robot's own deceleration ramp
    # (0.25 m/s at the firmware's rate, about 0.07–0.1 m), within the 0.1 m the issue asks for
    ("sim", 0.10),
    # odometry alone: it cannot see the body's per-run speed scale (σ 3 %, SkidSteer's model), so over the
    # 3.6 m path the closure may be 3σ · 3.6 m ≈ 0.32 m (measured: 29–233 mm over seeds 1–5)
    ("odometry", 0.35),
])
def test_live_drives_emulated_pioneers_through_the_real_driver(tmp_path, capsys, positioning, closure_m):
    from roverbed.experiments.fleet import free_port

    mission = tmp_path / "arcos.toml"
    mission.write_text(ARCOS_MISSION.format(seed=1))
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
