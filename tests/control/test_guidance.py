import numpy as np
import pytest

from roverbed.control import (ControllerConfig, Plan, advance_plan, controller_step, cross_track,
                              ground_track_heading, heading_from_velocity, proportional_heading, start_plan)


@pytest.mark.parametrize("angle", [0.0, 0.7, 2.0, -2.5, np.pi])
def test_cross_track_positive_left_of_the_leg(angle):
    u = np.array([np.cos(angle), np.sin(angle)])
    left = np.array([-u[1], u[0]])                    # u rotated 90° counter-clockwise
    a = np.array([1.0, 2.0])
    b = a + 5 * u
    pts = np.array([a + 2 * u + 0.3 * left, a + 2 * u - 0.3 * left, a + 7 * u + 0.1 * left])
    g = cross_track(pts, a, b)
    np.testing.assert_allclose(g.cross_track, [0.3, -0.3, 0.1], atol=1e-12)
    np.testing.assert_allclose(g.along_track, [2, 2, 7], atol=1e-12)
    assert g.length[0] == pytest.approx(5.0)
    assert np.cos(g.theta_ref[0] - angle) == pytest.approx(1.0)


def test_ground_track_steers_back_towards_the_path():
    # leg along +x; left of it (d > 0) the desired heading turns right (clockwise), and vice versa
    th = ground_track_heading(np.array([0.05, -0.05, 0.0]), 0.0, 0.25, 2.0, np.pi / 4)
    assert th[0] < 0 < th[1] and th[2] == 0
    # the desired course closes the gap: along θ_d the cross-track rate V sin(θ_d − θ_ref) opposes d
    assert np.sin(th[0]) * 0.05 < 0 and np.sin(th[1]) * -0.05 < 0
    # small errors follow eq. 2.31 with the sign for d positive left
    assert th[0] == pytest.approx(-0.05 / (2.0 * 0.25))


def test_intercept_is_bounded():
    lim = np.radians(50)
    d = np.array([-100.0, -1.0, 1.0, 100.0])
    th = ground_track_heading(d, 1.0, 0.25, 1.1, lim)
    np.testing.assert_allclose(np.abs(th - 1.0), lim)
    assert np.all(np.sign(1.0 - th) == np.sign(d))
    # standing still: the full bound, towards the path
    assert ground_track_heading(np.array([0.2]), 0.0, 0.0, 2.0, lim)[0] == pytest.approx(-lim)


def test_desired_heading_is_wrapped():
    th = ground_track_heading(np.array([-0.3]), np.pi - 0.1, 0.25, 2.0, np.pi / 4)
    assert -np.pi <= th[0] < np.pi
    assert np.cos(th[0] - (np.pi - 0.1 + 0.3 / (2.0 * 0.25))) == pytest.approx(1.0)


def test_proportional_heading_all_quadrants():
    p = np.zeros((4, 2))
    w = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=float)
    np.testing.assert_allclose(proportional_heading(p, w), np.radians([45, 135, -135, -45]))


def test_heading_from_velocity_keeps_fallback_when_slow():
    h = heading_from_velocity([[0.0, 0.25], [0.001, 0.0]], [1.0, 1.0])
    np.testing.assert_allclose(h, [np.pi / 2, 1.0])


def test_switch_within_acceptance_radius_and_on_passing():
    plan = Plan.from_lists([[(2.0, 0.0), (2.0, 2.0)]] * 3)
    st = start_plan(plan, np.zeros((3, 2)))
    # rover 0: 5 cm from the waypoint; rover 1: past the waypoint's perpendicular, 0.5 m off;
    # rover 2: neither
    pos = np.array([[1.96, 0.03], [2.05, 0.5], [1.5, 0.5]])
    a = advance_plan(plan, st, pos, acceptance_radius_m=0.1, switch_on_passing=True)
    np.testing.assert_array_equal(a.target, [1, 1, 0])
    np.testing.assert_allclose(a.origin[:2], [[2.0, 0.0], [2.0, 0.0]])
    b = advance_plan(plan, st, pos, acceptance_radius_m=0.1, switch_on_passing=False)
    np.testing.assert_array_equal(b.target, [1, 0, 0])
    # the final waypoint sets done, and done is kept
    c = advance_plan(plan, a, np.array([[2.0, 1.95], [2.0, 2.5], [0, 0]]), acceptance_radius_m=0.1,
                     switch_on_passing=True)
    np.testing.assert_array_equal(c.done, [True, True, False])
    np.testing.assert_array_equal(c.target, [1, 1, 0])


def test_a_pass_outside_the_band_is_no_arrival_and_restarts_the_leg():
    # leg (0, 0) -> (2, 0); rover 0 past the waypoint's perpendicular 0.3 m to the side, rover 1
    # 1.0 m to the side: with a 0.5 m band only rover 0 is done; rover 1's leg starts afresh from
    # where it is (toward the same waypoint); without a band (the thesis's rule) both are done
    plan = Plan.from_lists([[(2.0, 0.0)]] * 2)
    st = start_plan(plan, np.zeros((2, 2)))
    pos = np.array([[2.1, 0.3], [2.1, -1.0]])
    a = advance_plan(plan, st, pos, acceptance_radius_m=0.1, switch_on_passing=True, passing_band_m=0.5)
    np.testing.assert_array_equal(a.done, [True, False])
    np.testing.assert_allclose(a.origin, [[2.0, 0.0], [2.1, -1.0]])
    np.testing.assert_array_equal(a.target, [0, 0])
    assert advance_plan(plan, st, pos, acceptance_radius_m=0.1, switch_on_passing=True).done.all()
    # the compiled controller does the same, and steers rover 1 back toward the waypoint
    cfg = ControllerConfig(passing_band_m=0.5)
    out, b = controller_step(cfg, plan, st, pos, np.zeros(2))
    np.testing.assert_array_equal(b.done, a.done)
    np.testing.assert_allclose(b.origin, a.origin)
    assert out.speed[0] == 0.0 and out.speed[1] > 0.0
    assert np.cos(out.heading_desired[1] - np.arctan2(1.0, -0.1)) > np.cos(np.pi / 4) - 1e-9
    _, c = controller_step(ControllerConfig(), plan, st, pos, np.zeros(2))
    assert c.done.all()
    with pytest.raises(ValueError, match="passing_band_m"):
        ControllerConfig(passing_band_m=-1.0)


def test_controller_stops_at_the_final_waypoint():
    plan = Plan.from_lists([[(1.0, 0.0)], [(5.0, 0.0)]])
    cfg = ControllerConfig()
    st = start_plan(plan, np.zeros((2, 2)))
    out, st = controller_step(cfg, plan, st, np.array([[0.95, 0.0], [0.95, 0.0]]), np.zeros(2))
    np.testing.assert_array_equal(st.done, [True, False])
    np.testing.assert_allclose(out.command[0], [0.0, 0.0])
    assert out.speed[1] == cfg.speed_mps


def test_cascade_equals_pd_on_cross_track_for_small_angles():
    cfg = ControllerConfig.designed(150 / 257)
    alpha = 1 / cfg.tau_s
    plan = Plan.from_lists([[(10.0, 0.0)]])
    rng = np.random.default_rng(0)
    for _ in range(20):
        d, psi = rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01)
        out, _ = controller_step(cfg, plan, start_plan(plan, [[0.0, 0.0]]), [[0.0, d]], [psi])
        d_dot = cfg.speed_mps * np.sin(psi)
        assert out.differential[0] == pytest.approx(-cfg.kv * (d_dot + alpha * d), rel=1e-3, abs=1e-9)


def test_plan_validation():
    with pytest.raises(ValueError, match="`waypoints`"):
        Plan(np.zeros((2, 3)), np.array([1, 1]))
    with pytest.raises(ValueError, match="`count`"):
        Plan(np.zeros((2, 3, 2)), np.array([1, 4]))
    p = Plan.from_lists([[(1, 1)], [(1, 2), (3, 4)]])
    assert p.waypoints.shape == (2, 2, 2) and list(p.count) == [1, 2]
    with pytest.raises(ValueError, match="`law`"):
        ControllerConfig(law="pursuit")
    with pytest.raises(ValueError, match="`max_intercept_rad`"):
        ControllerConfig(max_intercept_rad=2.0)


@pytest.mark.parametrize("law", ["ground_track", "proportional"])
@pytest.mark.parametrize("passing", [None, True, False])
@pytest.mark.parametrize("per_rover_speed", [False, True])
def test_compiled_step_matches_the_numpy_composition(law, passing, per_rover_speed):
    from roverbed.control import PlanState
    from roverbed.control.controller import controller_step_reference
    rng = np.random.default_rng(3)
    b, k = 200, 4
    wps = rng.uniform(-3, 3, (b, k, 2))
    wps[:5, 1] = wps[:5, 0]                                 # zero-length legs
    speed = None
    if per_rover_speed:  # some rovers at their own speed (two above the wheel limit), the rest the controller's
        speed = np.where(rng.random(b) < 0.5, np.nan, rng.uniform(0.05, 0.8, b))
    plan = Plan(wps, rng.integers(1, k + 1, b), speed)
    target = np.minimum(rng.integers(0, k, b), plan.count - 1)
    origin = rng.uniform(-3, 3, (b, 2))
    origin[5:10] = wps[5:10, 0]
    st = PlanState(target, origin, rng.random(b) < 0.1)
    pos = rng.uniform(-3, 3, (b, 2))
    pos[10:20] = plan.waypoints[np.arange(10, 20), target[10:20]] + rng.normal(0, 0.05, (10, 2))
    heading = rng.uniform(-np.pi, np.pi, b)
    cfg = ControllerConfig(law=law, switch_on_passing=passing, max_differential_mps=0.4)
    a, sa = controller_step(cfg, plan, st, pos, heading)
    r, sr = controller_step_reference(cfg, plan, st, pos, heading)
    for name in ("speed", "differential", "cross_track", "saturated"):
        np.testing.assert_allclose(getattr(a, name), getattr(r, name), atol=1e-12, err_msg=name)
    np.testing.assert_allclose(np.cos(a.heading_desired - r.heading_desired), 1.0, atol=1e-12)
    np.testing.assert_array_equal(sa.target, sr.target)
    np.testing.assert_array_equal(sa.done, sr.done)
    np.testing.assert_allclose(sa.origin, sr.origin)


def test_a_rover_facing_its_leg_drives_at_its_plan_speed_or_the_controllers():
    # on the leg, heading along it: V is the rover's own speed (or the controller's where it has none), ΔV = 0
    plan = Plan.from_lists([[[5.0, 0.0]], [[5.0, 0.0]], [[5.0, 0.0]]], speed=[0.1, np.nan, 0.35])
    cfg = ControllerConfig(speed_mps=0.25)
    out, _ = controller_step(cfg, plan, start_plan(plan, np.zeros((3, 2))), np.zeros((3, 2)), np.zeros(3))
    np.testing.assert_allclose(out.speed, [0.1, 0.25, 0.35])
    np.testing.assert_allclose(out.differential, 0.0)
    with pytest.raises(ValueError, match="`speed`"):
        Plan.from_lists([[[1.0, 0.0]]], speed=[-0.1])
