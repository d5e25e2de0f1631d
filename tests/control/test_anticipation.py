"""Turn anticipation (the arc tangent to both legs of a corner) and the braked final stop."""

import math

import numpy as np
import pytest

from roverbed.control import ControllerConfig, Plan, run_closed_loop
from roverbed.vehicles import SkidSteer

L58 = 150 / 257


def config(**kw):
    return ControllerConfig.designed(L58, loop_dt=0.05, poles=(-1.5, -1.5), max_intercept_rad=math.pi / 4,
                                     acceptance_radius_m=0.0, **kw)


@pytest.mark.parametrize("turn_deg", [90.0, -45.0])
def test_the_rover_drives_the_arc_tangent_to_both_legs(turn_deg):
    r = 0.5
    psi = math.radians(turn_deg)
    corner = np.array([3.0, 0.0])
    end = corner + 3.0 * np.array([math.cos(psi), math.sin(psi)])
    car = SkidSteer(slip=False, width_m=L58, disturbance=False)          # the width the feedforward assumes
    # a leg before the corner, so that both halves of its arc are driven (the first waypoint's has no leg before)
    plan = Plan.from_lists([[(1.0, 0.0), corner, end]])
    run = run_closed_loop(car, config(turn_radius_m=r), plan, [[0.0, 0.0, 0.0]], duration_s=20.0, loop_hz=20.0)
    # the arc by geometry: tangent points D = R tan(|ψ|/2) either side of the corner, centre R off the first leg
    dist = r * math.tan(abs(psi) / 2)
    centre = corner + np.array([-dist, math.copysign(r, psi)])
    xy = run.pose[:, 0, :2]
    u2 = (end - corner) / 3.0
    u1 = np.array([1.0, 0.0])
    on_arc = ((xy - corner) @ u1 >= -dist + 0.05) & ((xy - corner) @ u2 <= dist - 0.05) & (run.t > 5.0)
    assert on_arc.sum() > 10
    off = np.abs(np.hypot(*(xy[on_arc] - centre).T) - r)
    assert off.max() < 0.01                                  # within 1 cm of the arc (it enters it at a step of curvature)
    assert np.abs(run.cross_track[-100:, 0]).max() < 1e-3    # and back on the second leg


def test_anticipation_halves_the_octagons_cross_track_with_the_actuated_vehicle():
    side = [[7.33, 3.49], [6.455, 6.239], [3.892, 7.564], [1.142, 6.689], [-0.183, 4.126], [0.693, 1.377]]
    plan = Plan.from_lists([side])
    rms = {}
    for r in (0.0, 0.6):
        run = run_closed_loop(SkidSteer(actuation=True, disturbance=False), config(turn_radius_m=r), plan,
                              [[6.005, 0.927, math.radians(62.66)]], duration_s=60.0, loop_hz=20.0)
        moving = ~run.done[:-1, 0]
        rms[r] = float(np.sqrt(np.mean(run.cross_track[moving, 0] ** 2)))
    assert rms[0.6] <= 0.5 * rms[0.0]


def test_braking_stands_the_actuated_rover_on_its_final_waypoint_not_a_stopping_distance_past_it():
    plan = Plan.from_lists([[(3.0, 0.0)]])
    closure = {}
    for a in (0.0, 0.25):
        run = run_closed_loop(SkidSteer(actuation=True, disturbance=False), config(stop_decel_mps2=a), plan,
                              [[0.0, 0.0, 0.0]], duration_s=20.0, loop_hz=20.0)
        closure[a] = float(np.hypot(*(run.pose[-1, 0, :2] - [3.0, 0.0])))
    v = 0.25   # without braking: the stop from V after the waypoint, V(τ + T) + V²/(2a) = 0.129 m
    assert closure[0.0] == pytest.approx(v * 0.1 + v * v / 0.6, abs=0.02)
    assert closure[0.25] < 0.01    # braking at 0.25 with the wheels' lead of latency + lag allowed for


def test_braking_with_instant_wheels_stops_within_millimetres():
    run = run_closed_loop(SkidSteer(slip=False, disturbance=False), config(stop_decel_mps2=0.25),
                          Plan.from_lists([[(3.0, 0.0)]]), [[0.0, 0.0, 0.0]], duration_s=20.0, loop_hz=20.0)
    assert np.hypot(*(run.pose[-1, 0, :2] - [3.0, 0.0])) < 0.005
