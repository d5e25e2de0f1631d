"""The base relays every rover's latest state for the rovers' collision avoidance, and records the
contacts of the world's true poses."""

import numpy as np

from roverbed.analysis.metrics import footprint_radii
from roverbed.fleet.base import BaseStation, read_fleet_log
from roverbed.fleet.messages import RoverState, Truth
from roverbed.sim.scenario import load_scenario
from roverbed.vehicles import P3AT

from fleetprocs import FakeBus, write_mission

T0 = 1_000.0
ROVERS = [dict(id=1, x=2.0, y=2.0, h=0.0, wp="[[3.0, 2.0]]"), dict(id=4, x=2.0, y=4.0, h=0.0, wp="[[3.0, 4.0]]"),
          dict(id=9, x=2.0, y=6.0, h=0.0, wp="[[3.0, 6.0]]")]


def state(rid, t, xy, v=(0.0, 0.0), mode="running"):
    return RoverState(rid, t, np.array(xy, dtype=float), np.array(v, dtype=float), 0.0, mode, "ok", 0.01, None, 0, 1,
                      0.2, 0.0, 0.0)


def base_of(tmp_path):
    sc = load_scenario(str(write_mission(tmp_path / "m.toml", ROVERS)))
    bus = FakeBus()
    bus.reasons = []
    return BaseStation(bus, sc, tmp_path / "out", lead_s=2.0, clock=lambda: T0), bus


def test_the_relay_holds_each_rovers_newest_state_with_a_position_and_its_footprint(tmp_path):
    base, bus = base_of(tmp_path)
    on = bus.handlers["roverbed/t/rover/*/state"]
    on("roverbed/t/rover/1/state", state(1, T0 + 1.0, (2.0, 2.0)))
    on("roverbed/t/rover/1/state", state(1, T0 + 1.05, (2.1, 2.0), v=(0.25, 0.0)))
    on("roverbed/t/rover/9/state", state(9, T0 + 1.02, (5.0, 6.0), v=(0.0, -0.1), mode="finished"))
    on("roverbed/t/rover/4/state", state(4, T0 + 1.04, (np.nan, np.nan), mode="idle"))  # no estimate yet
    nb = base.neighbour_states(T0 + 1.1)
    base.writer.close()
    assert nb.rovers.tolist() == [1, 9] and nb.t == T0 + 1.1
    np.testing.assert_array_equal(nb.t_state, [T0 + 1.05, T0 + 1.02])
    np.testing.assert_array_equal(nb.position, [[2.1, 2.0], [5.0, 6.0]])
    np.testing.assert_array_equal(nb.velocity, [[0.25, 0.0], [0.0, -0.1]])
    np.testing.assert_array_equal(nb.radius, [P3AT.footprint_radius_m] * 2)
    assert nb.max_speed_mps == P3AT.max_wheel_speed_mps
    assert nb.done.tolist() == [False, True]  # rover 9 finished its plan: it keeps its place


def test_the_base_records_contacts_of_the_true_poses_and_the_footprints(tmp_path):
    base, bus = base_of(tmp_path)
    on = bus.handlers["roverbed/t/world/truth"]
    touch = 2 * P3AT.footprint_radius_m
    for k, gap in enumerate((1.0, touch - 0.05, touch - 0.02, 1.0)):  # rovers 1 and 4 touch, then part
        on("roverbed/t/world/truth", Truth(T0 + 3.0 + 0.1 * k, np.array([1, 4, 9]),
                                           np.array([[2.0, 2.0, 0.0], [2.0 + gap, 2.0, 0.0], [2.0, 9.0, 0.0]])))
    base.record()
    base.writer.close()
    log = read_fleet_log(tmp_path / "out")
    events = [e[:3] + (round(e[3], 6),) for m in log.messages["/rover/contact"]
              for e in zip(m["event"], m["rover_a"], m["rover_b"], m["separation_m"])]
    assert events == [("begin", 1, 4, round(touch - 0.05, 6)), ("end", 1, 4, 1.0)]
    np.testing.assert_allclose(footprint_radii(log), [P3AT.footprint_radius_m] * 3, atol=1e-6)  # µm in the log
