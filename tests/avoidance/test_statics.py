"""The safety filter's static barriers — the room's walls and the keep-out discs below the
transmitters — and the deadlock breaker, checked against the geometry (exact arcs, closed forms,
the receiver model) in a kinematic closed loop."""

import math
import tomllib
from dataclasses import replace
from importlib import resources

import numpy as np
import pytest
from msgspec.structs import replace as replace_spec

from roverbed.avoidance import AvoidanceConfig, EscapeState, Neighbours, escape_update, safety_filter
from roverbed.igps import default_room
from roverbed.igps.geometry import sweep_angles
from roverbed.igps.room import room_from_dict
from roverbed.sim import Scenario
from roverbed.sim.scenario import SCENARIOS_DIR, static_obstacles
from roverbed.vehicles import P3AT, integrate_arc, wrap_angle

R0 = P3AT.footprint_radius_m
L = P3AT.effective_width_m
AREA = (0.0, 10.0, 0.0, 10.0)


def _drive(start, goal, cfg, *, speed=0.25, dt=0.05, steps=1200, parked=()):
    """Rovers at ``speed`` toward their goals (heading-error steering), the filter between that
    command and exact arcs, 20 Hz, fresh states; rovers in ``parked`` have arrived at their goals
    and keep station there; each rover's deadlock breaker (:func:`escape_update`) on its own
    progress. Returns the poses (K, R, 3) and the arrival times (R,) s."""
    pose, goal = np.array(start, float), np.asarray(goal, float)
    r, ids = len(pose), np.arange(len(pose))
    vel, arrived, poses = np.zeros((r, 2)), np.full(r, np.nan), []
    done = np.isin(ids, parked)
    esc = EscapeState.new(r)
    for k in range(steps):
        d = goal - pose[:, :2]
        done = done | (np.hypot(*d.T) < 0.1)
        arrived = np.where(np.isnan(arrived) & done, k * dt, arrived)
        he = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - pose[:, 2])
        cmd = np.stack([np.where(done, 0.0, speed), np.where(done, 0.0, np.clip(1.5 * L * he, -0.4, 0.4))], 1)
        nb = Neighbours(ids, pose[:, :2].copy(), vel, np.zeros(r), np.full(r, R0), done.copy())
        esc = escape_update(cfg, esc, pose[:, :2], goal, ~done, dt)
        cmd = safety_filter(cfg, ids, pose[:, :2], pose[:, 2], cmd, width_m=L, max_wheel_mps=0.7,
                            radius=np.full(r, R0), max_speed_mps=0.7, neighbours=nb, driving=~done,
                            goal=goal, detour=esc.detour).command
        vel = cmd[:, :1] * np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], 1)
        pose = integrate_arc(pose, cmd[:, 0], cmd[:, 1] / L, dt)
        poses.append(pose.copy())
    return np.array(poses), arrived


def test_a_rover_driven_at_a_wall_at_full_speed_stops_its_margin_inside_it():
    # straight at the wall x = 10 at 0.7 m/s with the command held 0.05 s: the footprint's edge
    # never comes within the margin (centre ≤ 10 − r − margin), and it closes to within the
    # lookahead of that bound (the point ahead's barrier: n·p ≤ 10 − r − margin − l; blocked, it
    # then turns right and follows the wall)
    cfg = AvoidanceConfig(area=AREA, stuck_s=0.0)     # (no detours: its goal is beyond the wall)
    poses, _ = _drive([[5.0, 5.0, 0.0]], [[12.0, 5.0]], cfg, speed=0.7, steps=600)
    bound = AREA[1] - R0 - cfg.margin_m
    assert poses[:, 0, 0].max() <= bound + 1e-9
    assert poses[:, 0, 0].max() >= bound - cfg.lookahead_m - 0.02
    free, _ = _drive([[5.0, 5.0, 0.0]], [[12.0, 5.0]], AvoidanceConfig(stuck_s=0.0), speed=0.7, steps=600)
    assert free[:, 0, 0].max() > AREA[1]                    # without the walls it drives through


def test_a_parked_rover_pushed_toward_a_wall_to_make_way_stays_inside_it():
    # rover 0 parked 0.12 m from its footprint's bound at the wall y = 0; rover 1 drives down onto
    # it from above (its goal is 0's place: it pushes on): 0's make-way push drives it toward the
    # wall — past the bound without the walls, and not past it with them
    cfg = AvoidanceConfig(area=AREA, stuck_s=0.0)
    bound = AREA[2] + R0 + cfg.margin_m
    start = [[5.0, bound + 0.12, 0.0], [5.0, 4.0, -np.pi / 2]]
    goal = [[5.0, bound + 0.12], [5.0, bound + 0.12]]
    poses, _ = _drive(start, goal, cfg, parked=[0], steps=800)
    assert poses[:, :, 1].min() >= bound - 1e-9                  # neither rover's footprint
    free, _ = _drive(start, goal, AvoidanceConfig(stuck_s=0.0), parked=[0], steps=800)
    assert free[:, 0, 1].min() < bound - 0.02


def test_a_rover_whose_way_crosses_a_keep_out_disc_goes_round_it_and_arrives():
    disc = (5.0, 5.0, 0.8)
    cfg = AvoidanceConfig(keep_out=(disc,))
    poses, arrived = _drive([[2.0, 5.05, 0.0]], [[8.0, 5.0]], cfg, steps=1600)
    gap = np.hypot(poses[:, 0, 0] - disc[0], poses[:, 0, 1] - disc[1])
    assert gap.min() >= disc[2] + cfg.margin_m - 1e-9
    assert np.isfinite(arrived).all()


def test_the_keep_out_discs_are_where_the_thesis_rooms_fans_do_not_reach_a_receiver():
    room = default_room()
    h = 0.4                                                   # the receiver's default height
    area, discs = static_obstacles(room, h)
    assert area == (room.floor[0][0], room.floor[0][1], room.floor[1][0], room.floor[1][1])
    assert len(discs) == len(room.transmitters)
    for t, (x, y, rad) in zip(room.transmitters, discs):
        assert (x, y) == (t.position[0], t.position[1])
        assert rad == pytest.approx((t.position[2] - h) * math.tan(math.radians(30.0)), abs=1e-6)
        m = [tt.id for tt in room.transmitters].index(t.id)
        for scale, seen in ((0.98, False), (1.02, True)):       # the receiver model: inside, no crossing
            ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
            pts = np.stack([x + scale * rad * np.cos(ang), y + scale * rad * np.sin(ang), np.full(12, h)], 1)
            sw = sweep_angles(room, pts)[:, m]
            assert np.isfinite(sw).all(axis=1).all() == seen and np.isfinite(sw).all(axis=1).any() == seen


def test_a_rover_on_the_middle_of_the_floor_solves_the_same_qp_with_the_walls_as_without():
    # walls farther than range_m leave the QP as it was: the command is the same, bit for bit
    rng = np.random.default_rng(2)
    p = rng.uniform(4.0, 6.0, (8, 2))
    nb = Neighbours(np.arange(8), p, np.zeros((8, 2)), np.zeros(8), np.full(8, R0))
    cmd = np.stack([np.full(8, 0.25), rng.uniform(-0.2, 0.2, 8)], 1)
    kw = dict(width_m=L, max_wheel_mps=0.7, radius=np.full(8, R0), max_speed_mps=0.7, neighbours=nb)
    heading = rng.uniform(-np.pi, np.pi, 8)
    a = safety_filter(AvoidanceConfig(), np.arange(8), p, heading, cmd, **kw).command
    b = safety_filter(AvoidanceConfig(area=(-10.0, 20.0, -10.0, 20.0)), np.arange(8), p, heading, cmd, **kw).command
    assert (a == b).all()



def _hold(cfg, position, goal, steps, dt=0.05, st=None, move=None):
    """Steps of the deadlock breaker for one rover at ``position`` (moved by ``move(k)`` if given);
    the detour (NaN: none) at every step."""
    st = EscapeState.new(1) if st is None else st
    out = []
    for k in range(steps):
        p = np.asarray(position, float) if move is None else move(k)
        st = escape_update(cfg, st, p[None], np.asarray(goal, float)[None], [True], [dt])
        out.append(st.detour[0].copy())
    return np.array(out), st


def test_a_rover_that_makes_no_progress_takes_a_sub_goal_to_its_right_for_a_bounded_time():
    cfg = AvoidanceConfig()                         # stuck 10 s, 2 m, for 10 s
    det, _ = _hold(cfg, [3.0, 4.0], [3.0, 9.0], 700)  # its way is +y: its right is +x
    t = np.arange(1, 701) * 0.05
    taken = np.isfinite(det[:, 0])
    first = np.flatnonzero(taken)[0]
    assert t[first] == pytest.approx(cfg.stuck_s, abs=0.06)
    np.testing.assert_allclose(det[first], [3.0 + cfg.detour_m, 4.0])
    span = np.flatnonzero(~taken[first:])[0]          # it returns to its plan after detour_s
    assert span * 0.05 == pytest.approx(cfg.detour_s, abs=0.06)
    assert taken[first + span:].any()                 # still stuck: it takes another later


def test_a_rover_that_progresses_never_detours_and_a_sub_goal_stays_inside_the_walls():
    cfg = AvoidanceConfig(area=AREA)
    det, _ = _hold(cfg, None, [3.0, 9.0], 600, move=lambda k: np.array([3.0, 4.0 + 0.01 * k]))   # 0.2 m/s
    assert not np.isfinite(det).any()
    det, _ = _hold(cfg, [9.3, 4.0], [9.3, 9.0], 300)  # its right is the wall x = 10
    sub = det[np.isfinite(det[:, 0])][0]
    assert sub[0] == pytest.approx(AREA[1] - 0.5 - cfg.margin_m) and sub[1] == pytest.approx(4.0)


def test_the_plan_a_rover_is_sent_carries_the_rooms_walls_and_blind_discs_or_the_missions_own():
    sc = Scenario.load(SCENARIOS_DIR / "avoid_crossing4.toml")
    area, discs = static_obstacles(sc.room, sc.sensor.height_m)
    cfg = sc.onboard.avoidance.config()                 # what a rover program (live) or the simulator runs
    assert cfg.area == area and cfg.keep_out == discs and len(discs) == 2
    own = replace_spec(sc.avoidance, area=(1.0, 15.0, 1.0, 15.0), keep_out=())
    cfg = replace(sc, avoidance=own).onboard.avoidance.config()
    assert cfg.area == (1.0, 15.0, 1.0, 15.0) and cfg.keep_out == ()


def test_a_rover_passing_its_waypoints_counts_its_progress_toward_each_afresh():
    # along a leg of waypoints 1 m apart at 0.2 m/s: each next waypoint is farther than the last
    # was at its nearest, yet the rover progresses toward it — no detour
    cfg = AvoidanceConfig()
    st = EscapeState.new(1)
    for k in range(1200):                                         # 60 s, a new waypoint each 5 s
        p = np.array([[3.0 + 0.01 * k, 4.0]])
        wp = np.array([[3.0 + 1.0 * (k // 100 + 1), 4.0]])
        st = escape_update(cfg, st, p, wp, [True], [0.05])
        assert not np.isfinite(st.detour).any()
    assert st.count[0] == 0


def test_the_missions_breaker_settings_reach_the_rovers_filter_and_stuck_s_0_never_detours():
    from roverbed.sim.scenario import scenario_from_dict

    base = {"name": "b", "rover": [{"start": [3.0, 4.0, 90.0], "waypoints": [[3.0, 9.0]]},
                                   {"start": [8.0, 4.0, 90.0], "waypoints": [[8.0, 9.0]]}]}
    sc = scenario_from_dict({**base, "avoidance": {"stuck_s": 4.0, "progress_m": 0.5, "detour_m": 1.0,
                                                   "detour_s": 3.0}})
    cfg = sc.onboard.avoidance.config()                 # what a rover program (live) or the simulator runs
    assert (cfg.stuck_s, cfg.progress_m, cfg.detour_m, cfg.detour_s) == (4.0, 0.5, 1.0, 3.0)
    det, _ = _hold(cfg, [3.0, 4.0], [3.0, 9.0], 200)   # held in place: the detour after 4 s, 1 m to its right
    first = np.flatnonzero(np.isfinite(det[:, 0]))[0]
    assert (first + 1) * 0.05 == pytest.approx(4.0, abs=0.11)   # to the 20 Hz step (the timer starts at the first)
    np.testing.assert_allclose(det[first], [4.0, 4.0])
    never = scenario_from_dict({**base, "avoidance": {"stuck_s": 0.0}}).onboard.avoidance.config()
    det, _ = _hold(never, [3.0, 4.0], [3.0, 9.0], 400)
    assert not np.isfinite(det).any()


def _thesis_room_data() -> dict:
    return tomllib.loads(resources.files("roverbed.data.rooms").joinpath("thesis.toml").read_text())


def test_a_tilted_transmitters_keep_out_disc_holds_every_point_its_fans_miss_and_is_tight_along_its_tilt():
    data = _thesis_room_data()
    data["transmitter"][0].update(rx_deg=-8.0, ry_deg=20.0)     # tilted 21.5° from the vertical
    room = room_from_dict(data)
    h = 0.4
    _, discs = static_obstacles(room, h)
    x, y, rad = discs[0]
    t = room.transmitters[0]
    assert math.hypot(x - t.position[0], y - t.position[1]) > 0.1     # not below it: shifted along the tilt
    # the receiver model on a fine grid round the transmitter: every point it misses is in the disc
    g = np.linspace(-3.0, 3.0, 121)
    gx, gy = np.meshgrid(t.position[0] + g, t.position[1] + g)
    pts = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, h)], 1)
    missed = ~np.isfinite(sweep_angles(room, pts)[:, 0]).all(axis=1)
    assert missed.sum() > 50
    assert np.hypot(pts[missed, 0] - x, pts[missed, 1] - y).max() <= rad + 1e-9
    # tight along the tilt: the disc's ends on that line are where the fans stop reaching
    u = np.array([x - t.position[0], y - t.position[1]])
    u /= np.hypot(*u)
    for scale, seen in ((0.98, False), (1.02, True)):
        ends = np.array([[x + s * scale * rad * u[0], y + s * scale * rad * u[1], h] for s in (-1.0, 1.0)])
        assert (np.isfinite(sweep_angles(room, ends)[:, 0]).all(axis=1) == seen).all()


def test_a_transmitter_tilted_until_its_blind_cone_reaches_the_horizon_gets_no_disc():
    data = _thesis_room_data()
    data["transmitter"][0].update(ry_deg=61.0)                   # 61° + the fans' 30° > 90°
    _, discs = static_obstacles(room_from_dict(data), 0.4)
    assert len(discs) == 1 and discs[0][:2] == (10.0, 0.0)       # the upright one's only


def _alone(cfg, start, goal, standing=(), *, dt=0.05, steps=800):
    """One rover at 0.25 m/s toward ``goal`` (heading-error steering), the filter between that
    command and exact arcs, 20 Hz, among rovers ``standing`` still where they are (on their way,
    not done: they do not make way). Returns its track (K, 2) and its arrival time s (NaN: none)."""
    pose, goal = np.array([start], float), np.array([goal], float)
    standing = np.array(standing, float).reshape(-1, 2)
    n = len(standing) + 1
    track = []
    for k in range(steps):
        d = goal - pose[:, :2]
        if np.hypot(*d[0]) < 0.1:
            return np.array(track), k * dt
        he = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - pose[:, 2])
        cmd = np.stack([[0.25], np.clip(1.5 * L * he, -0.4, 0.4)], 1)
        nb = Neighbours(np.arange(n), np.concatenate([pose[:, :2], standing]), np.zeros((n, 2)), np.zeros(n),
                        np.full(n, R0), np.zeros(n, bool))
        cmd = safety_filter(cfg, [0], pose[:, :2], pose[:, 2], cmd, width_m=L, max_wheel_mps=0.7, radius=[R0],
                            max_speed_mps=0.7, neighbours=nb, driving=[True], goal=goal).command
        pose = integrate_arc(pose, cmd[:, 0], cmd[:, 1] / L, dt)
        track.append(pose[0, :2].copy())
    return np.array(track), np.nan


# a rover that drove along the wall x = 0 (its centre where the point ahead's barrier holds it,
# r + margin + l from the wall), heading south, its goal 3.45 m east
_ALONG = AREA[0] + R0 + 0.1 + 0.1


@pytest.mark.parametrize("pocket", ["neighbour", "disc"])
def test_a_rover_facing_into_a_pocket_of_a_wall_and_a_standing_rover_or_a_disc_turns_out_and_arrives(pocket):
    # the point ahead inside the barrier of the wall and of what stands ahead (a rover 1 m on, or
    # the blind disc of a transmitter on the wall y = 0): turning either way takes it deeper into
    # one of them and V >= 0, so no command meets every barrier. The rover turns on the spot toward
    # its goal and drives out, keeping the margin; without the turn (spin_rad = pi) it stands
    if pocket == "neighbour":
        start, goal, standing, discs = (_ALONG, 3.0, np.radians(-96)), (4.0, 3.0), [(_ALONG, 2.0), (_ALONG, 4.0)], ()
    else:
        start, goal, standing, discs = (0.56, 1.0, np.radians(-92)), (3.05, 4.35), [], ((1.0, 0.0, 0.808),)
    cfg = AvoidanceConfig(area=AREA, keep_out=discs, stuck_s=0.0)
    track, arrived = _alone(cfg, start, goal, standing)
    for x, y in standing:
        assert np.hypot(track[:, 0] - x, track[:, 1] - y).min() >= 2 * R0 + cfg.margin_m - 1e-9
    for x, y, rad in discs:
        assert np.hypot(track[:, 0] - x, track[:, 1] - y).min() >= rad + cfg.margin_m - 1e-9
    assert track[:, 0].min() >= AREA[0] + R0 + cfg.margin_m - 1e-9
    way = np.hypot(goal[0] - start[0], goal[1] - start[1])
    assert arrived <= way / 0.25 + 5.0              # its way at its speed, and a few seconds to turn
    _, stood = _alone(replace(cfg, spin_rad=np.pi), start, goal, standing)
    assert np.isnan(stood)


def test_a_blocked_rover_whose_right_is_a_wall_turns_out_as_its_first_solve_does_not_right_into_the_wall():
    # along the wall heading south, a standing rover 1.07 m ahead and one behind, its goal to the
    # east: the first solve turns it on the spot toward the goal (slowly: blocked), the right turn
    # would point it at the wall and hold it almost still. Keeping the first, it arrives in about
    # its way's time; turning right always (turn_keep_ratio = 1e9, the rule before) it took 53 s
    cfg = AvoidanceConfig(area=AREA, stuck_s=0.0)
    start, goal, standing = (_ALONG, 3.0, np.radians(-96)), (4.0, 3.0), [(_ALONG, 1.93), (_ALONG, 4.07)]
    track, arrived = _alone(cfg, start, goal, standing)
    way = goal[0] - start[0]
    assert arrived <= way / 0.25 + 3.0
    assert min(np.hypot(track[:, 0] - x, track[:, 1] - y).min() for x, y in standing) >= 2 * R0 + cfg.margin_m
    _, before = _alone(replace(cfg, turn_keep_ratio=1e9), start, goal, standing, steps=1600)
    assert before > 2 * (way / 0.25 + 3.0)
