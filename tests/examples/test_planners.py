"""The example planners and their metrics, against closed forms and simulated ground truth."""

import math
from pathlib import Path

import numpy as np
import pytest

from roverbed.analysis.metrics import run_metrics
from roverbed.examples.metrics import formation_error, gathering
from roverbed.examples.planners import (ConsensusRendezvous, LeaderFollower, MovedWaypoint, TimedRendezvous,
                                        remaining_path_m)
from roverbed.planning import FleetView, check_updates
from roverbed.runlog import RunLog, read_log
from roverbed.sim import load_scenario, simulate


def _view(t, position, heading, waypoints, mode="running", target=None, velocity=None):
    r = len(position)
    return FleetView(t=t, rovers=np.arange(1, r + 1), time=np.full(r, t), position=np.asarray(position, float),
                     velocity=np.zeros((r, 2)) if velocity is None else np.asarray(velocity, float),
                     heading=np.asarray(heading, float), mode=(mode,) * r,
                     target=np.zeros(r, int) if target is None else np.asarray(target), n_waypoints=np.array(
                         [len(w) for w in waypoints]), plan_revision=np.zeros(r, int),
                     waypoints=tuple(np.asarray(w, float) for w in waypoints))


def test_remaining_path_is_the_polyline_from_the_rover_through_the_waypoints_left():
    assert remaining_path_m([0, 0], [[3, 4], [3, 10], [0, 10]], 0) == pytest.approx(5 + 6 + 3)
    assert remaining_path_m([3, 7], [[3, 4], [3, 10], [0, 10]], 1) == pytest.approx(3 + 3)


def test_timed_rendezvous_schedules_every_path_to_the_same_arrival_time():
    # paths of 5 m and 10 m: T = 1.1 · 10 / 0.25 = 44 s, so 5/44 and 10/44 m/s
    p = TimedRendezvous(speed_mps=0.25, margin=1.1)
    ups = check_updates(p.start(_view(0.0, [[0, 0], [0, 0]], [0, 0], [[[3, 4]], [[6, 8]]])), [1, 2], 0.7)
    assert p.arrival_s == pytest.approx(44.0)
    assert [u.speed for u in ups] == pytest.approx([5 / 44, 10 / 44])
    # 20 s later rover 1 is 1 m behind its schedule: it is sent the speed that makes it up
    late = _view(20.0, [[0.6 * (5 / 44 * 20 - 1) / 1.0, 0.8 * (5 / 44 * 20 - 1)], [6 * 20 / 44, 8 * 20 / 44]], [0, 0],
                 [[[3, 4]], [[6, 8]]])
    ups = {u.rover: u for u in check_updates(p.update(late), [1, 2], 0.7)}
    assert ups[1].speed == pytest.approx((5 - (5 / 44 * 20 - 1)) / 24)
    assert 2 not in ups  # on schedule: nothing re-sent


def test_leader_follower_slots_are_offsets_in_the_leaders_frame():
    p = LeaderFollower(leader=1, offsets={2: [-1.0, 1.0]}, lookahead_m=0.5)
    view = _view(5.0, [[4.0, 4.0], [3.0, 2.6]], [math.pi / 2, 0.0], [[[4, 9]], [[3, 3]]],
                 velocity=[[0.0, 0.25], [0.0, 0.25]])
    slot = p.slots(view)[2]
    np.testing.assert_allclose(slot, [4.0 - 1.0, 4.0 - 1.0])  # 1 m behind (−y), 1 m to its left (−x)
    (u,) = check_updates(p.update(view), [1, 2], 0.7)
    np.testing.assert_allclose(u.waypoints[0], slot + [0.0, 0.5])  # the lookahead along the leader's heading
    assert u.speed == pytest.approx(0.25 + 0.5 * 0.4)  # the follower is 0.4 m behind its slot along the heading


def test_consensus_sends_each_rover_towards_the_others_and_stops_short_of_the_centre():
    p = ConsensusRendezvous(gain=0.5, spacing_m=0.5, done_m=0.6)
    pos = [[0, 0], [4, 0], [0, 4], [4, 4]]
    ups = {u.rover: u for u in check_updates(p.update(_view(1.0, pos, [0] * 4, [[[0, 0]]] * 4)), [1, 2, 3, 4], 0.7)}
    others = (np.sum(pos, axis=0) - pos[0]) / 3
    np.testing.assert_allclose(ups[1].waypoints[0], 0.5 * (np.array(pos[0]) + others))
    near = [[1.8, 1.8], [2.2, 1.8], [1.8, 2.2], [2.2, 2.2]]
    assert p.update(_view(2.0, near, [0] * 4, [[[0, 0]]] * 4)) == [] and p.gathered


def test_moved_waypoint_moves_the_last_point_of_what_is_left():
    p = MovedWaypoint(rover=1, at_s=3.0, shift_m=[0.0, 1.0])
    wp = [[1, 0], [2, 0], [3, 0]]
    assert p.update(_view(2.0, [[0.5, 0]], [0], [wp])) == []
    (u,) = p.update(_view(3.0, [[1.5, 0]], [0], [wp], target=[1]))
    np.testing.assert_allclose(u.waypoints, [[2, 0], [3, 1]])
    assert p.update(_view(4.0, [[1.5, 0]], [0], [wp])) == []


def test_timed_rendezvous_mission_arrives_together_at_seed_1(tmp_path):
    # the shipped mission in the simulator (truth from the simulated bodies, metrics from the log)
    simulate(load_scenario("rendezvous_timed"), tmp_path / "r.mcap")
    m = run_metrics(read_log(tmp_path / "r.mcap"))
    assert m["fleet"]["arrival_spread_s"] <= 0.05
    assert m["fleet"]["miss_distance_m"] <= 0.03


def _truth_log(times, poses) -> RunLog:
    """A log of true poses only: poses (K, R, 3)."""
    msgs = [{"t": float(t), "rover": [1, 2], "time": [float(t)] * 2, "x": list(p[:, 0]), "y": list(p[:, 1]),
             "heading": list(p[:, 2])} for t, p in zip(times, poses)]
    return RunLog(Path("synthetic.mcap"), {}, {"/rover/truth": msgs})


def test_formation_error_is_the_followers_distance_from_its_slot():
    t = np.arange(0, 10.0, 0.5)
    leader = np.stack([0.25 * t, np.zeros_like(t), np.zeros_like(t)], axis=1)
    follower = leader + [-1.0, 1.0 + 0.3, 0.0]  # 0.3 m to the left of its slot, always
    e = formation_error(_truth_log(t, np.stack([leader, follower], axis=1)), 1, {"2": [-1.0, 1.0]})
    assert e["formation_rms_m"] == pytest.approx(0.3) and e["formation_max_m"] == pytest.approx(0.3)


def test_gathering_reports_the_spread_about_the_centroid_and_when_it_fell_below():
    t = np.arange(0, 10.0, 1.0)
    a = np.stack([4 - 0.3 * t, np.zeros_like(t), np.zeros_like(t)], axis=1)   # from 4 m to 1.3 m
    g = gathering(_truth_log(t, np.stack([a, -a], axis=1)), within_m=2.0)
    assert g["final_spread_m"] == pytest.approx(4 - 0.3 * 9)
    assert g["gathered_s"] == pytest.approx(7.0)  # 4 − 0.3 t ≤ 2 first at t = 7
