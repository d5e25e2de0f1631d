"""The heading read from a rover's own track (roverbed.avoidance.doubt.chord_read): the chord of its
fixes on a straight and a circular track, noiseless against the closed form, noisy and on a
simulated vehicle against the truth; and the onboard software keeping the track (onboard_avoid,
onboard_join)."""

from dataclasses import replace

import numpy as np
import pytest

from roverbed.avoidance import AvoidanceConfig, Neighbours
from roverbed.avoidance.doubt import TrackHistory, chord_read, sideslip_cover, track_step
from roverbed.control import Plan
from roverbed.onboard import OnboardAvoidance, OnboardConfig, OnboardOutput, onboard_avoid, onboard_join, onboard_new
from roverbed.vehicles import P3AT, SkidSteer

W = P3AT.effective_width_m
DT = 0.05


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _drive(cfg, headings, xy, turn_step, sigma, n):
    """``n`` ticks of a track: its true headings (n, R) and positions (n, R, 2) observed with fixes
    of standard deviation ``sigma`` (drawn), the commands turning ``turn_step`` (R,) a tick; the
    chord read after each tick."""
    r = xy.shape[1]
    rng = np.random.default_rng(3)
    h = TrackHistory.new(r, cfg.chord_history)
    reads = []
    for k in range(n):
        fix = xy[k] + rng.normal(0.0, sigma, (r, 2)) if sigma > 0 else xy[k]
        first = k == 0
        h = track_step(h, np.ones(r, bool), np.zeros(r) if first else turn_step, np.full(r, 0.0 if first else DT),
                       np.full(r, k * DT), fix, np.full(r, sigma))
        reads.append(chord_read(cfg, h))
    return reads


def _straight(r, v, n, seed=1):
    th = np.random.default_rng(seed).uniform(-np.pi, np.pi, r)
    t = np.arange(n)[:, None] * DT
    xy = np.stack([np.cos(th) * v * t, np.sin(th) * v * t], axis=2)
    return np.broadcast_to(th, (n, r)), xy


def _circle(r, v, w, n, seed=2):
    th0 = np.random.default_rng(seed).uniform(-np.pi, np.pi, r)
    t = np.arange(n)[:, None] * DT
    th = th0 + w * t
    rad = v / w
    xy = np.stack([rad * (np.sin(th) - np.sin(th0)), -rad * (np.cos(th) - np.cos(th0))], axis=2)
    return th, xy


def test_a_noiseless_straight_track_reads_its_heading_exactly_with_the_wheels_doubt_of_the_shortest_chord():
    cfg = AvoidanceConfig()
    v, n = 0.11, 30              # the shortest chord of chord_min_m: 10 ticks, 0.055 m
    th, xy = _straight(50, v, n)
    heading, doubt, read, net, turned, carried = _drive(cfg, th, xy, np.zeros(50), 0.0, n)[-1]
    assert np.abs(_wrap(heading - th[-1])).max() < 1e-12
    # no noise, no turn: only the wheels' term (and the stated slip), least over the shortest chord of chord_min_m — j
    # ticks back (and its own tick, in which its fix was taken), inside the window and since it
    j = int(np.ceil(cfg.chord_min_m / (v * DT) - 1e-9))
    want = 2 * cfg.wheel_turn_rate_radps * (j + 1) * DT + cfg.track_slip_rad
    assert doubt == pytest.approx(np.full(50, want), rel=1e-9)
    assert read + cfg.wheel_turn_rate_radps * carried == pytest.approx(doubt, rel=1e-12)
    assert np.all(net == 0.0) and np.all(turned == 0.0)


def test_a_noiseless_circular_track_reads_the_heading_now_from_the_chords_middle_and_the_turn_since():
    cfg = AvoidanceConfig()
    v, w, n = 0.15, 0.05, 40
    th, xy = _circle(40, v, w, n)
    heading, doubt, *_ = _drive(cfg, th, xy, np.full(40, w * DT), 0.0, n)[-1]
    # the chord of an arc lies along the heading at its middle, the commands' turn since is exact
    assert np.abs(_wrap(heading - th[-1])).max() < 1e-9
    assert np.all(np.isfinite(doubt))


def test_a_track_turning_more_than_the_bound_over_every_chord_reads_nothing():
    cfg = AvoidanceConfig()
    v, w, n = 0.1, 2.0, 30       # 0.1 rad a tick: every chord of chord_min_m (10 ticks) turns 1 rad
    th, xy = _circle(5, v, w, n)
    heading, doubt, *_ = _drive(cfg, th, xy, np.full(5, w * DT), 0.0, n)[-1]
    assert np.all(np.isinf(doubt)) and np.all(np.isnan(heading))


@pytest.mark.parametrize("track", ["straight", "circle"])
def test_the_chords_doubt_covers_the_true_heading_error_of_noisy_fixes(track):
    cfg = AvoidanceConfig()
    r, n, sigma = 2000, 50, 0.002
    th, xy = _straight(r, 0.08, n) if track == "straight" else _circle(r, 0.08, 0.08, n)
    step = np.zeros(r) if track == "straight" else np.full(r, 0.08 * DT)
    reads = _drive(cfg, th, xy, step, sigma, n)
    for k in (20, 35, n - 1):
        heading, doubt, *_ = reads[k]
        err = np.abs(_wrap(heading - th[k]))
        assert np.isfinite(doubt).all()
        assert np.all(err <= doubt)
        # the noise term, k σ over the chord, is what the doubt pays for: the error reaches a good
        # share of it (the doubt is not loose by orders)
        assert err.max() > 0.2 * np.median(doubt)


def test_the_chords_doubt_covers_a_simulated_vehicles_heading_with_its_wheel_errors_and_width_scatter():
    cfg = AvoidanceConfig()
    r, n, sigma = 1000, 60, 0.001
    rng = np.random.default_rng(5)
    veh = SkidSteer(model="slip")
    s = veh.initial_state(np.column_stack([np.zeros(r), np.zeros(r), rng.uniform(-np.pi, np.pi, r)]), rng)
    dv = rng.uniform(-0.01, 0.01, r)                    # near straight, 0.25 m/s
    cmd = np.column_stack([np.full(r, 0.25), dv])
    h = TrackHistory.new(r, cfg.chord_history)
    worst = 0.0
    for k in range(n):
        fix = s[:, :2] + rng.normal(0.0, sigma, (r, 2))
        h = track_step(h, np.ones(r, bool), np.zeros(r) if k == 0 else dv / W * DT, np.full(r, 0.0 if k == 0 else DT),
                       np.full(r, k * DT), fix, np.full(r, sigma))
        heading, doubt, *_ = chord_read(cfg, h)
        if k >= 20:
            err = np.abs(_wrap(heading - s[:, 2]))
            assert np.all(err <= doubt)
            worst = max(worst, float((err / doubt).max()))
        s = veh.evolve(veh.move(s, cmd, DT), cmd, DT, rng)
    assert worst > 0.05


def test_the_vehicle_models_show_no_sideslip_their_centres_move_along_their_headings():
    cover = sideslip_cover(runs=20)
    assert set(cover) == {"slip", "plain", "icr"}
    assert max(cover.values()) < 1e-9
    assert AvoidanceConfig().track_slip_rad >= max(cover.values())


def _out(command, position, velocity, heading):
    nan = np.array([np.nan])
    return OnboardOutput(ran=np.array([True]), command=np.array([command]), position=np.array([position]),
                         velocity=np.array([velocity]), heading=np.array([heading]), heading_desired=nan,
                         cross_track=nan, target=np.array([0]), done=np.array([False]))


def test_a_crawling_rover_reads_its_heading_from_its_fixes_where_its_velocity_is_unsure():
    cfg = AvoidanceConfig(heading_doubt="derived")
    ocfg = OnboardConfig(mode="timestamped")
    th = 0.7
    ob = onboard_new(ocfg, Plan.from_lists([[[5.0, 0.0]]]), np.array([[0.0, 0.0, th]]))
    av = OnboardAvoidance(cfg, np.array([1]), np.array([P3AT.footprint_radius_m]), W, 0.7, 0.7)
    nb = Neighbours(np.array([2]), np.array([[20.0, 20.0]]), np.zeros((1, 2)), np.zeros(1), np.array([0.355]))
    v, cmd = 0.06, [0.06, 0.0]
    e = np.array([np.cos(th), np.sin(th)])
    for k in range(40):
        p = e * v * k * DT
        ob = replace(ob, latest_t=np.array([k * DT]), latest_pos=np.array([p]), latest_sigma=np.array([0.001]))
        before = replace(ob, command=np.array([cmd]))
        # its velocity's direction a wrong 0.5 rad off: the track's read is the surer, and right
        wrong = v * np.array([np.cos(th + 0.5), np.sin(th + 0.5)])
        ob, out = onboard_avoid(ocfg, av, before, before, _out(cmd, p, wrong, th + 0.5), nb, DT)
    assert ob.heading_source[0] == 2
    assert ob.heading[0] == pytest.approx(th, abs=1e-9)
    # its doubt carried from there is the track's: read + the turn model since the chord's reference
    assert ob.read_doubt[0] < 0.1
    # a late rover joining the batch gets an empty track of the same length
    fresh = onboard_new(ocfg, Plan.from_lists([[[1.0, 1.0]]]), np.array([[0.0, 0.0, 0.0]]))
    joined = onboard_join(ob, np.array([0]), fresh)
    assert joined.track_history.t.shape == (1, cfg.chord_history) and np.isnan(joined.track_history.t).all()
    assert joined.heading_source[0] == 0 and np.isnan(joined.latest_sigma[0])


def test_with_the_tracks_read_every_rover_keeps_the_centres_barriers_and_above_0_4_rad_without_it():
    assert AvoidanceConfig(heading_doubt="derived").unsure_above_rad == 0.0
    assert AvoidanceConfig(heading_doubt="derived", chord_read=False).unsure_above_rad == pytest.approx(0.4)
    assert AvoidanceConfig().unsure_above_rad == 0.0       # the default: the derived doubt, the track read
    assert AvoidanceConfig(heading_doubt="assumed").unsure_above_rad == pytest.approx(0.4)
    assert AvoidanceConfig(unsure_rad=0.3).unsure_above_rad == pytest.approx(0.3)
