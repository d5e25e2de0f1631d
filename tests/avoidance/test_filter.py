"""The safety filter: its QP against closed forms and a general solver, stale neighbours, and a
kinematic closed loop (exact arcs) in which rovers that would collide keep apart and arrive."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import minimize

from roverbed.avoidance import AvoidanceConfig, ContactTracker, Neighbours, nearest_separation, safety_filter
from roverbed.avoidance.filter import _solve
from roverbed.vehicles import P3AT, integrate_arc, wrap_angle

R0 = P3AT.footprint_radius_m
L = P3AT.effective_width_m


def _one(d, v, *, age=0.0, speed_nb=0.0, cfg=AvoidanceConfig()):
    """Rover 0 at the origin heading +x commanded (v, 0); neighbour 1 at (d, 0)."""
    nb = Neighbours(np.array([0, 1]), np.array([[0.0, 0.0], [d, 0.0]]), np.array([[v, 0.0], [speed_nb, 0.0]]),
                    np.array([0.0, age]), np.full(2, R0))
    return safety_filter(cfg, np.array([0]), np.zeros((1, 2)), np.zeros(1), np.array([[v, 0.0]]), width_m=L,
                         max_wheel_mps=0.7, radius=[R0], max_speed_mps=0.7, neighbours=nb)


def test_a_command_that_keeps_clear_passes_unchanged():
    res = _one(2.9, 0.25)                   # within range, far from its barrier
    assert res.command.tolist() == [[0.25, 0.0]] and not res.active[0]
    res = _one(10.0, 0.25)                  # out of range: not a neighbour
    assert res.command.tolist() == [[0.25, 0.0]]


@pytest.mark.parametrize("age, d", [(0.0, 1.2), (0.3, 1.45)])
def test_the_speed_toward_a_standing_neighbour_is_the_barriers_closed_form(age, d):
    # point ahead p = (l, 0); h = (d − l)² − D², D = 2r + margin + l + v_max·age; a standing
    # neighbour gets no share, so 2 (d − l) u_x ≤ γ h: the speed is γ h / (2 (d − l))
    cfg = AvoidanceConfig()
    l = cfg.lookahead_m
    reach = 2 * R0 + cfg.margin_m + l + 0.7 * age
    want = cfg.gain_per_s * ((d - l) ** 2 - reach ** 2) / (2 * (d - l))
    res = _one(d, 0.25, age=age)
    assert 0 < want < 0.25
    assert res.command[0, 0] == pytest.approx(want, rel=1e-9) and res.command[0, 1] == pytest.approx(0.0, abs=1e-12)
    # a moving neighbour takes half: the speed allowed is twice as close to the barrier's
    half = _one(d, 0.25, age=age, speed_nb=-0.2).command[0, 0]
    assert half == pytest.approx(min(0.25, want / 2), rel=1e-9)


def test_the_qp_finds_what_a_general_solver_finds():
    rng = np.random.default_rng(11)
    a = rng.normal(size=(40, 6, 2))
    b = rng.uniform(0.05, 1.0, (40, 6))       # u = 0 is feasible: every instance is
    ud = rng.normal(scale=2.0, size=(40, 2))
    u, feasible = _solve(a, b, ud)
    assert feasible.all()
    for i in range(40):
        ref = minimize(lambda x: ((x - ud[i]) ** 2).sum(), np.zeros(2), jac=lambda x: 2 * (x - ud[i]),
                       constraints=[{"type": "ineq", "fun": lambda x: b[i] - a[i] @ x, "jac": lambda x: -a[i]}],
                       method="SLSQP", options={"ftol": 1e-12, "maxiter": 200})
        np.testing.assert_allclose(u[i], ref.x, atol=1e-5)


def _drive(start, goal, cfg, *, avoid=True, dt=0.1, steps=800):
    """Rovers driving at 0.25 m/s toward their goals, steered by their heading error (a stand-in
    for the guidance), the filter between that command and exact arcs; neighbours' states fresh.
    Returns (min separation m, collisions, arrival times s)."""
    pose, goal = np.array(start, float), np.asarray(goal, float)
    r, ids = len(pose), np.arange(len(pose))
    vel, arrived = np.zeros((r, 2)), np.full(r, np.nan)
    tr, hits, sep = ContactTracker(np.full(r, R0)), 0, np.inf
    for k in range(steps):
        d = goal - pose[:, :2]
        done = np.hypot(*d.T) < 0.1
        arrived = np.where(np.isnan(arrived) & done, k * dt, arrived)
        if done.all():
            break
        he = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - pose[:, 2])
        cmd = np.stack([np.where(done, 0.0, 0.25), np.where(done, 0.0, np.clip(1.5 * L * he, -0.4, 0.4))], 1)
        if avoid:
            nb = Neighbours(ids, pose[:, :2].copy(), vel, np.zeros(r), np.full(r, R0))
            cmd = safety_filter(cfg, ids, pose[:, :2], pose[:, 2], cmd, width_m=L, max_wheel_mps=0.7,
                                radius=np.full(r, R0), max_speed_mps=0.7, neighbours=nb, driving=~done).command
        vel = cmd[:, :1] * np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], 1)
        pose = integrate_arc(pose, cmd[:, 0], cmd[:, 1] / L, dt)
        sep = min(sep, nearest_separation(pose[:, :2]))
        hits += len(tr.update(pose[:, :2]).begun)
    return sep, hits, arrived


def test_a_symmetric_head_on_standoff_resolves_without_contact():
    cfg = AvoidanceConfig()
    start, goal = [[3.0, 5.0, 0.0], [9.0, 5.0, np.pi]], [[9.0, 5.0], [3.0, 5.0]]
    sep, hits, arrived = _drive(start, goal, cfg)
    assert hits == 0 and sep >= 2 * R0 + cfg.margin_m - 0.01
    assert np.isfinite(arrived).all()                      # no permanent deadlock
    sep0, hits0, arrived0 = _drive(start, goal, cfg, avoid=False)
    assert hits0 == 1 and sep0 < 0.01                       # without the filter they drive through each other
    assert arrived.max() > arrived0.max()                   # the detour costs time


def test_four_rovers_crossing_at_one_point_at_once_keep_apart_and_arrive():
    cfg = AvoidanceConfig()
    ang = np.arange(4) * np.pi / 2
    start = np.stack([5 + 3 * np.cos(ang), 5 + 3 * np.sin(ang), ang + np.pi], 1)
    goal = np.stack([5 - 3 * np.cos(ang), 5 - 3 * np.sin(ang)], 1)
    sep, hits, arrived = _drive(start, goal, cfg)
    assert hits == 0 and sep >= 2 * R0 + cfg.margin_m - 0.01 and np.isfinite(arrived).all()
    assert _drive(start, goal, cfg, avoid=False)[1] > 0


def test_the_compiled_qp_agrees_with_the_numpy_one_feasible_or_not():
    from roverbed.avoidance.filter import _solve_numpy

    rng = np.random.default_rng(5)
    a = rng.normal(size=(200, 7, 2))
    a[:, 5] = 0.0                                # an unused row
    b = rng.uniform(-0.5, 1.0, (200, 7))          # some instances infeasible
    b[:, 5] = 1.0
    ud = rng.normal(scale=2.0, size=(200, 2))
    u, f = _solve(a, b, ud)
    u2, f2 = _solve_numpy(a, b, ud)
    assert (f == f2).all() and (~f).any() and f.any()
    np.testing.assert_allclose(u, u2, atol=1e-9)


def test_a_rover_unsure_of_its_heading_closes_on_a_neighbour_behind_at_most_at_the_barriers_rate():
    # neighbour standing at (−d, 0), behind the rover heading +x: with its heading known the rover
    # drives away unhindered; with it unknown (δ = π) the worst heading faces the neighbour, and
    # the centre's barrier 2 d V ≤ γ_c (d² − D²), D = 2r + margin, γ_c = centre_gain_ratio · γ,
    # bounds its speed
    cfg = AvoidanceConfig()
    d = 1.0
    nb = Neighbours(np.array([0, 1]), np.array([[0.0, 0.0], [-d, 0.0]]), np.zeros((2, 2)), np.zeros(2),
                    np.full(2, R0))
    kw = dict(width_m=L, max_wheel_mps=0.7, radius=[R0], max_speed_mps=0.7, neighbours=nb)
    sure = safety_filter(cfg, np.array([0]), np.zeros((1, 2)), np.zeros(1), np.array([[0.25, 0.0]]), **kw)
    assert sure.command.tolist() == [[0.25, 0.0]]
    unsure = safety_filter(cfg, np.array([0]), np.zeros((1, 2)), np.zeros(1), np.array([[0.25, 0.0]]),
                           heading_error_rad=np.pi, **kw)
    want = cfg.centre_gain_ratio * cfg.gain_per_s * (d * d - (2 * R0 + cfg.margin_m) ** 2) / (2 * d)
    assert 0 < want < 0.25
    assert unsure.command[0, 0] == pytest.approx(want, rel=1e-9)


@pytest.mark.parametrize("ratio", [1.0, 2.0])
def test_rovers_side_by_side_1m_apart_go_at_the_centre_barriers_closed_form_speed(ratio):
    # rover 0 heading +x, a neighbour 1 m to its left driving +x (share ½), its state 0.15 s old;
    # the rover's doubt δ = 0.2: its worst heading is δ toward the neighbour, so the centre's
    # barrier 2 d sin δ · V ≤ ½ γ_c (d² − D²), D = 2r + margin + v_max·age, caps its speed (the
    # point ahead's barrier asks a turn to the right of less than 0.003 m/s across, which the
    # unturned command meets); at γ_c = γ (ratio 1) that is 0.10 m/s, at 2γ 0.20 (at 1, 0.34 of
    # the desired 0.3 m/s, just above the blocked ratio 0.3: commanded 0.35, it is blocked and turns)
    cfg = AvoidanceConfig(centre_gain_ratio=ratio)
    d, age, delta = 1.0, 0.15, 0.2
    nb = Neighbours(np.array([0, 1]), np.array([[0.0, 0.0], [0.0, d]]), np.array([[0.3, 0.0], [0.3, 0.0]]),
                    np.array([0.0, age]), np.full(2, R0))
    res = safety_filter(cfg, np.array([0]), np.zeros((1, 2)), np.zeros(1), np.array([[0.3, 0.0]]), width_m=L,
                        max_wheel_mps=0.7, radius=[R0], max_speed_mps=0.7, neighbours=nb, heading_error_rad=delta)
    reach = 2 * R0 + cfg.margin_m + 0.7 * age
    want = 0.5 * ratio * cfg.gain_per_s * (d * d - reach ** 2) / (2 * d * np.sin(delta))
    assert want < 0.3 and want == pytest.approx(0.1 * ratio, abs=0.005)
    assert not res.blocked[0]               # above 0.3 of its desired 0.3 m/s: no standoff turn
    assert res.command[0, 0] == pytest.approx(want, rel=1e-9)
    assert res.command[0, 1] == pytest.approx(0.0, abs=1e-12)


def test_a_rover_already_inside_a_standing_neighbours_reach_and_facing_it_comes_no_closer():
    # 0.80 m apart (< 0.811): no command meets the lookahead point's barrier with V ≥ 0, and the
    # fallback (the centre's barrier, ḣ = 2 (Δc·e) V ≥ 0 inside) leaves V = 0
    res = _one(0.80, 0.25)
    assert res.infeasible[0]
    assert res.command[0, 0] == 0.0


def _drive_nb(start, goal, cfg, *, dt=0.05, steps=1600, delay_ticks=0, drop=0.0, seed=0):
    """:func:`_drive` at 20 Hz with arrived rovers keeping station (their goals given), the done
    flags broadcast, and the neighbours' states as broadcast ``delay_ticks`` ticks earlier, a
    fraction ``drop`` of the updates lost (ages counted from the state's own time). Returns (min
    separation m, collisions, arrival times s, poses (K, R, 3))."""
    pose, goal = np.array(start, float), np.asarray(goal, float)
    r, ids = len(pose), np.arange(len(pose))
    rng = np.random.default_rng(seed)
    vel, arrived = np.zeros((r, 2)), np.full(r, np.nan)
    done = np.zeros(r, bool)
    heard = [(pose[:, :2].copy(), vel.copy(), np.zeros(r), done.copy())]
    tr, hits, sep, poses = ContactTracker(np.full(r, R0)), 0, np.inf, []
    for k in range(steps):
        t = k * dt
        d = goal - pose[:, :2]
        done = done | (np.hypot(*d.T) < 0.1)
        arrived = np.where(np.isnan(arrived) & done, t, arrived)
        he = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - pose[:, 2])
        cmd = np.stack([np.where(done, 0.0, 0.25), np.where(done, 0.0, np.clip(1.5 * L * he, -0.4, 0.4))], 1)
        p_h, v_h, t_h, d_h = heard[max(0, len(heard) - 1 - delay_ticks)]
        nb = Neighbours(ids, p_h, v_h, t - t_h, np.full(r, R0), d_h)
        cmd = safety_filter(cfg, ids, pose[:, :2], pose[:, 2], cmd, width_m=L, max_wheel_mps=0.7,
                            radius=np.full(r, R0), max_speed_mps=0.7, neighbours=nb, driving=~done,
                            goal=goal).command
        vel = cmd[:, :1] * np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], 1)
        new = rng.random(r) >= drop
        last = heard[-1]
        heard.append((np.where(new[:, None], pose[:, :2], last[0]), np.where(new[:, None], vel, last[1]),
                      np.where(new, t, last[2]), np.where(new, done, last[3])))
        heard = heard[-(delay_ticks + 2):]
        pose = integrate_arc(pose, cmd[:, 0], cmd[:, 1] / L, dt)
        poses.append(pose.copy())
        sep = min(sep, nearest_separation(pose[:, :2]))
        hits += len(tr.update(pose[:, :2]).begun)
        if done.all() and np.hypot(*(goal - pose[:, :2]).T).max() <= cfg.home_m and k * dt > 30:
            break
    return sep, hits, arrived, np.array(poses)


def test_a_parked_rover_makes_way_for_one_driving_through_its_place_and_returns():
    # rover 0 has arrived at (5, 5); rover 1 drives from (2, 5) to (8, 5), straight through it
    cfg = AvoidanceConfig()
    start, goal = [[5.0, 5.0, np.pi / 2], [2.0, 5.0, 0.0]], [[5.0, 5.0], [8.0, 5.0]]
    sep, hits, arrived, poses = _drive_nb(start, goal, cfg)
    away = np.hypot(*(poses[:, 0, :2] - goal[0]).T)
    assert hits == 0 and sep >= 2 * R0 + cfg.margin_m
    assert np.isfinite(arrived).all()
    assert away.max() > cfg.home_m + 0.05         # it moved out of the way
    assert away[-1] <= cfg.home_m + 1e-9          # and came back
    still = replace(cfg, yield_m=0.0)
    sep0, hits0, arrived0, poses0 = _drive_nb(start, goal, still)
    assert np.hypot(*(poses0[:, 0, :2] - goal[0]).T).max() < 1e-9      # off: it stays put
    assert hits0 == 0 and np.isfinite(arrived0).all()                  # and the other goes round it


def _parked(pos, heading, nb_pos, nb_done, cfg=AvoidanceConfig(), goal=(5.0, 5.0)):
    """The filtered command of rover 0, arrived (its goal given), at ``pos`` heading ``heading``,
    with neighbour 1 standing at ``nb_pos``, its broadcast ``done`` flag ``nb_done``."""
    nb = Neighbours(np.array([0, 1]), np.array([pos, nb_pos], float), np.zeros((2, 2)), np.zeros(2),
                    np.full(2, R0), np.array([True, nb_done]))
    return safety_filter(cfg, np.array([0]), np.array([pos], float), np.array([heading]), np.zeros((1, 2)),
                         width_m=L, max_wheel_mps=0.7, radius=[R0], max_speed_mps=0.7, neighbours=nb,
                         driving=np.array([False]), goal=np.array([goal])).command[0]


def test_a_parked_rover_making_way_is_pushed_alone_and_pulled_home_only_once_no_one_needs_the_room():
    # rover 0 arrived, 0.3 m off its goal (5, 5) at (5.3, 5) and heading +x, away from it; rover 1,
    # on its way and standing, on the goal's side at the barrier's reach D = 2r + margin plus a gap
    # g < yield_m: the push is yield_mps (1 − g / yield_m) straight away from it, and no pull home
    # (summed, the pull's 0.2 m/s would outweigh it and draw rover 0 back into the way)
    cfg = AvoidanceConfig()
    reach, gap = 2 * R0 + cfg.margin_m, 0.2
    cmd = _parked((5.3, 5.0), 0.0, (5.3 - reach - gap, 5.0), False)
    want = cfg.yield_mps * (1 - gap / cfg.yield_m)
    assert cmd[0] == pytest.approx(want, rel=1e-9) and cmd[1] == pytest.approx(0.0, abs=1e-12)
    # rover 1 arrived too (done), or beyond yield_m of the barrier: no push, the pull home —
    # min(0.3 m · 1/s, yield_mps) toward the goal, here straight ahead (rover 0 turned to face it)
    for nb_pos, done in [((5.3 - reach - gap, 5.0), True), ((5.3 + reach + cfg.yield_m + 0.1, 5.0), False)]:
        heading = np.pi
        if nb_pos[0] < 5.3:                        # beside the way home, not in it
            nb_pos = (5.3, 5.0 + reach + gap)
        cmd = _parked((5.3, 5.0), heading, nb_pos, done)
        assert cmd[0] == pytest.approx(min(0.3, cfg.yield_mps), rel=1e-9) and cmd[1] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("compiled", [True, False])
def test_a_never_heard_neighbour_in_the_first_slot_leaves_a_parked_rovers_push_finite(compiled):
    # as above, with a rover never heard (NaN position) first among the neighbours and fewer
    # neighbours in range than k: the empty slots carry the first one's state, which must add
    # nothing (before, 0 · NaN made the command NaN)
    from roverbed.avoidance.filter import _safety_filter_reference

    cfg = AvoidanceConfig()
    reach, gap = 2 * R0 + cfg.margin_m, 0.2
    nb = Neighbours(np.array([7, 0, 1]), np.array([[np.nan, np.nan], [5.3, 5.0], [5.3 - reach - gap, 5.0]]),
                    np.zeros((3, 2)), np.zeros(3), np.full(3, R0), np.array([False, True, False]))
    f = safety_filter if compiled else _safety_filter_reference
    cmd = f(cfg, np.array([0]), np.array([[5.3, 5.0]]), np.zeros(1), np.zeros((1, 2)), width_m=L, max_wheel_mps=0.7,
            radius=[R0], max_speed_mps=0.7, neighbours=nb, driving=np.array([False]),
            goal=np.array([[5.0, 5.0]])).command[0]
    assert cmd[0] == pytest.approx(cfg.yield_mps * (1 - gap / cfg.yield_m), rel=1e-9)
    assert cmd[1] == pytest.approx(0.0, abs=1e-12)


def test_a_parked_rover_making_way_off_its_goal_slides_round_toward_it_giving_back_none_of_the_room():
    # rover 0 arrived, 0.12 m off its goal (5, 5) at (5, 5.12) heading +x; rover 1, on its way and
    # standing, on its −x side a gap g < yield_m outside their barrier: the push, yield_mps
    # (1 − g / yield_m) along +x, is the command's speed as before (the whole way given), and the
    # pull home's component across it, min(0.12 m · 1/s, yield_mps) toward −y, is added: the point
    # ahead's sideways speed l·ω = ΔV l / L / l, so ΔV = −0.12 · L / l (the rover turns toward home
    # instead of being pushed straight on; before, ΔV was 0 and it drifted on along +x)
    cfg = AvoidanceConfig()
    reach, gap, off = 2 * R0 + cfg.margin_m, 0.2, 0.12
    cmd = _parked((5.0, 5.0 + off), 0.0, (5.0 - reach - gap, 5.0 + off), False)
    assert cmd[0] == pytest.approx(cfg.yield_mps * (1 - gap / cfg.yield_m), rel=1e-9)
    assert cmd[1] == pytest.approx(-off * L / cfg.lookahead_m, rel=1e-9)
    # the goal straight behind the push (across it: nothing): pushed straight on, no turn
    cmd = _parked((5.3, 5.0), 0.0, (5.3 - reach - gap, 5.0), False)
    assert cmd[1] == pytest.approx(0.0, abs=1e-12)


def test_a_parked_rover_makes_the_whole_way_for_a_standing_neighbour_and_returns_once_it_has_arrived():
    # rover 0 parked at its goal (5, 5) heading +x; rover 1, on its way, stands 0.09 m outside
    # their barrier on the −x side. Pushed straight away, the gap g grows as ġ = yield_mps
    # (1 − g / yield_m): g(t) = yield_m − (yield_m − g0) e^(−t yield_mps / yield_m) (20 Hz steps:
    # the same factor per step to first order), rover 0 coming to rest the whole yield_m clear of
    # the barrier — with the pull home summed it rested where the two balanced, 0.12 m aside.
    # Once rover 1 has gone on and arrived (done, 2 m off), rover 0 turns back and comes home.
    cfg = AvoidanceConfig()
    reach, g0, dt = 2 * R0 + cfg.margin_m, 0.09, 0.05
    nb_pos, pose = (5.0 - reach - g0, 5.0), np.array([[5.0, 5.0, 0.0]])
    rate = cfg.yield_mps / cfg.yield_m
    for k in range(1, 1201):
        cmd = _parked(tuple(pose[0, :2]), pose[0, 2], nb_pos, False)
        pose = integrate_arc(pose, cmd[None, :1].ravel(), cmd[None, 1:].ravel() / L, dt)
        gap = pose[0, 0] - nb_pos[0] - reach
        assert gap == pytest.approx(cfg.yield_m - (cfg.yield_m - g0) * (1 - rate * dt) ** k, abs=1e-8)
        assert abs(pose[0, 1] - 5.0) < 1e-12
    assert pose[0, 0] - 5.0 == pytest.approx(cfg.yield_m - g0, abs=1e-6)     # 0.41 m aside
    for _ in range(2400):                                                   # rover 1 done: home
        cmd = _parked(tuple(pose[0, :2]), pose[0, 2], (3.0, 3.5), True)
        pose = integrate_arc(pose, cmd[None, :1].ravel(), cmd[None, 1:].ravel() / L, dt)
    assert np.hypot(pose[0, 0] - 5.0, pose[0, 1] - 5.0) <= cfg.home_m + 1e-9


def test_five_rovers_swapping_through_one_point_untangle_without_contact():
    cfg = AvoidanceConfig()
    ang = np.arange(5) * 2 * np.pi / 5
    start = np.stack([6 + 3 * np.cos(ang), 6 + 3 * np.sin(ang), ang + np.pi], 1)
    goal = np.stack([6 - 3 * np.cos(ang), 6 - 3 * np.sin(ang)], 1)
    sep, hits, arrived, _ = _drive_nb(start, goal, cfg)
    assert hits == 0 and sep >= 2 * R0 + cfg.margin_m and np.isfinite(arrived).all()


@pytest.mark.parametrize("delay_ticks, drop", [(2, 0.0), (0, 0.1), (2, 0.1)])
def test_the_margin_holds_with_neighbours_heard_late_or_lost(delay_ticks, drop):
    # four rovers through one point; the states as heard 0.1 s late and/or 10 % of them lost
    cfg = AvoidanceConfig()
    ang = np.arange(4) * np.pi / 2
    start = np.stack([5 + 3 * np.cos(ang), 5 + 3 * np.sin(ang), ang + np.pi], 1)
    goal = np.stack([5 - 3 * np.cos(ang), 5 - 3 * np.sin(ang)], 1)
    sep, hits, arrived, _ = _drive_nb(start, goal, cfg, delay_ticks=delay_ticks, drop=drop, seed=3)
    assert hits == 0 and sep >= 2 * R0 + cfg.margin_m and np.isfinite(arrived).all()


def test_a_rover_at_full_wheel_speed_at_a_standing_neighbour_keeps_the_margin_with_a_held_command():
    # the discrete-time worst case: 0.7 m/s straight at it, the command held 0.05 s; h is convex
    # in the position, so h⁺ ≥ h + ḣ·dt ≥ (1 − γ dt) h ≥ 0: the centre never comes within D —
    # with a barrier gain that lets it close in within a few seconds (γ dt = 0.5)
    cfg = AvoidanceConfig(gain_per_s=10.0)
    pose, nbp = np.array([[0.0, 0.0, 0.0]]), np.array([[3.0, 0.0]])
    closest = np.inf
    for _ in range(200):
        nb = Neighbours(np.array([0, 1]), np.vstack([pose[:, :2], nbp]), np.zeros((2, 2)), np.zeros(2),
                        np.full(2, R0))
        cmd = safety_filter(cfg, np.array([0]), pose[:, :2], pose[:, 2], np.array([[0.7, 0.0]]), width_m=L,
                            max_wheel_mps=0.7, radius=[R0], max_speed_mps=0.7, neighbours=nb).command
        pose = integrate_arc(pose, cmd[:, 0], cmd[:, 1] / L, 0.05)
        closest = min(closest, float(np.hypot(*(pose[0, :2] - nbp[0]))))
    assert 2 * R0 + cfg.margin_m <= closest < 2 * R0 + cfg.margin_m + cfg.lookahead_m + 0.01


def test_with_no_neighbour_heard_a_free_rover_keeps_its_command_and_one_at_the_wall_stops_in_both_filters():
    # an empty table (nothing heard yet): rover 0 in the open keeps its command; rover 1, facing the
    # wall x = 0 from x = 0.5 (its point ahead at 0.4 = radius 0.3 + margin 0.1 from it: the wall's
    # barrier at zero), may not drive on toward it
    from roverbed.avoidance.filter import _safety_filter_reference

    nobody = Neighbours(np.zeros(0, dtype=np.int64), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    cfg = AvoidanceConfig(area=(0.0, 10.0, 0.0, 10.0), margin_m=0.1, lookahead_m=0.1)
    cmd = np.array([[0.5, 0.1], [0.5, 0.0]])
    for f in (safety_filter, _safety_filter_reference):
        got = f(cfg, [0, 1], np.array([[5.0, 5.0], [0.5, 5.0]]), [0.0, np.pi], cmd, width_m=0.4, max_wheel_mps=0.7,
                radius=[0.3, 0.3], max_speed_mps=0.7, neighbours=nobody)
        np.testing.assert_allclose(got.command[0], cmd[0])
        assert abs(got.command[1, 0]) < 1e-9
