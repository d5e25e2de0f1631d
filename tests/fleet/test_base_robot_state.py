"""The base records what each rover says of its robot (battery, motors, stall, bump, fault) on
/fleet/state, and NaN / null for a rover whose sender does not report them."""

import math

import numpy as np

from roverbed.fleet.base import BaseStation, read_fleet_log
from roverbed.fleet.messages import RoverState
from roverbed.sim.scenario import load_scenario

from fleetprocs import FakeBus, write_mission

T0 = 1_000.0


def state(rid, **robot):
    return RoverState(rid, T0 + 3.0, np.array([2.0, 2.0]), np.zeros(2), 0.0, "stopped", "ok", 0.01, None, 0, 0,
                      0.0, 0.0, 0.0, reason="robot: no SIP for 0.6 s" if robot else None, **robot)


def test_the_robots_report_is_recorded_per_rover_and_missing_reports_are_nan(tmp_path):
    rovers = [dict(id=1, x=2.0, y=2.0, h=0.0, wp="[[3.0, 2.0]]"), dict(id=2, x=2.0, y=4.0, h=0.0, wp="[[3.0, 4.0]]")]
    sc = load_scenario(str(write_mission(tmp_path / "m.toml", rovers)))
    bus = FakeBus()
    bus.reasons = []
    base = BaseStation(bus, sc, tmp_path / "out", lead_s=2.0, clock=lambda: T0)
    handler = bus.handlers["roverbed/t/rover/*/state"]
    handler("roverbed/t/rover/1/state", state(1, battery_v=12.5, motors_enabled=False, stalled=True, bumped=False,
                                              robot_fault="robot: no SIP for 0.6 s"))
    handler("roverbed/t/rover/2/state", state(2))
    base.record()
    base.writer.close()
    tab = read_fleet_log(tmp_path / "out").table("/fleet/state")
    assert tab["battery_v"][0, 0] == 12.5 and math.isnan(tab["battery_v"][0, 1])
    assert tab["motors_enabled"][0, 0] == 0.0 and tab["stalled"][0, 0] == 1.0 and tab["bumped"][0, 0] == 0.0
    assert np.isnan([tab[k][0, 1] for k in ("motors_enabled", "stalled", "bumped")]).all()
    fault = tab["robot_fault"][0]
    assert fault[0] == "robot: no SIP for 0.6 s" and not isinstance(fault[1], str) and math.isnan(fault[1])  # null
