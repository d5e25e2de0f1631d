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
