"""The Testbed's live backend: a script that observes, sends, steps and closes on the live fleet
(router, world and rover programs as processes on loopback; the base in the test's process).
Truth is the simulated world's, from the run's log."""

from __future__ import annotations

import json

import numpy as np
import pytest

import roverbed
from roverbed._validate import InputError
from roverbed.runlog import read_log

from fleetprocs import write_mission

TWO = [dict(id=1, x=2.0, y=2.0, h=0.0, wp="[[3.0, 2.0]]"), dict(id=2, x=2.0, y=4.0, h=0.0, wp="[[3.0, 4.0]]")]
SET_POINT = (4.0, 3.0)


def test_a_script_sends_a_set_point_on_the_live_fleet_and_the_rover_reaches_it(tmp_path):
    mission = write_mission(tmp_path / "m.toml", TWO, duration=20.0)
    out = tmp_path / "out"
    views = []
    with roverbed.Testbed(str(mission), "live", out=out, period_s=0.2, lead_s=1.5) as tb:
        assert tb.rovers.tolist() == [1, 2]
        assert -1.5 <= tb.t < 0  # ready during the lead: the run's time is negative until its start
        with pytest.raises(InputError, match="speed must be in"):
            tb.send(1, SET_POINT, speed=3.0)
        while tb.step():
            v = tb.observe()
            views.append(v)
            if v.t >= 1.0 and v.plan_revision[v.index(1)] == 0:
                tb.send(1, SET_POINT)
        # the run ended because the base heard both rovers finish: a view taken now shows it (the
        # last one inside the loop may be a period older than that)
        final = tb.observe()
        metrics = tb.close()
    assert tb.metrics is metrics and metrics["planner_error"] is None
    t = np.array([v.t for v in views])
    assert t[0] < 0 and (np.diff(t) > 0.15).all()  # one step waits one period (0.2 s) of wall time
    before = [v for v in views if v.t < -0.05]
    # no rover drives before the start: each waits for its plan (its first heartbeat), then for the start
    assert before and all(m in ("idle", "armed") for v in before for m in v.mode), [v.mode for v in before]
    assert before[-1].mode == ("armed", "armed")
    sent = next(k for k, v in enumerate(views) if v.plan_revision[0] == 1)
    np.testing.assert_array_equal(views[sent].waypoints[0], [SET_POINT])
    assert final.mode == ("finished", "finished") and final.plan_revision.tolist() == [1, 0]
    log = read_log(out / "run.mcap")
    truth = log.table("/rover/truth", ["x", "y"])
    final = np.stack([truth["x"][-1], truth["y"][-1]], axis=1)
    assert np.hypot(*(final[0] - SET_POINT)) < 0.2  # the set point sent, not the mission's (3, 2)
    assert np.hypot(*(final[1] - (3.0, 4.0))) < 0.2
    (up,) = log.messages["/planner/update"]
    assert up["rover"] == 1 and up["waypoints"] == [list(SET_POINT)]
    # the metrics are the log's, as roverbed live writes them
    assert json.loads((out / "metrics.json").read_text())["rovers"]["2"]["closure_error_m"] < 0.2
    assert metrics["rovers"]["2"]["closure_error_m"] < 0.2
    # rover 1's are of its newest plan: its closure on the set point, its arrival after the update
    assert metrics["rovers"]["1"]["closure_error_m"] < 0.2 and metrics["rovers"]["1"]["arrival_time_s"] > up["t"]
    assert {"router.log", "world.log", "rover-1.log", "rover-2.log"} <= {p.name for p in (out / "logs").iterdir()}
