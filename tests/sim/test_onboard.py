"""The onboard software on its own: fixes in, wheel commands out."""

import numpy as np
import pytest

from roverbed.control import ControllerConfig, Plan
from roverbed.onboard import OnboardConfig, onboard_new, onboard_receive, onboard_tick


def _feed(cfg, plan, start, vel, times, tick_every=1):
    """Exact fixes of rovers moving at constant velocity ``vel`` (R, 2) from ``start`` (R, 3)."""
    s = onboard_new(cfg, plan, start)
    r = start.shape[0]
    out = None
    for k, t in enumerate(times):
        pos = start[:, :2] + vel * t
        s = onboard_receive(cfg, s, np.full(r, t), pos, np.tile(np.eye(2) * 1e-8, (r, 1, 1)), np.ones(r, bool))
        if k % tick_every == 0:
            s, out = onboard_tick(cfg, plan, s, t)
    return s, out


@pytest.mark.parametrize("mode", ["thesis", "timestamped"])
def test_velocity_heading_and_no_turn_on_the_path(mode):
    # rovers already on their legs at the commanded speed: the estimate converges to the true
    # velocity and heading, the cross-track is 0, so the heading loop commands ΔV = 0
    cfg = OnboardConfig(mode=mode, controller=ControllerConfig.designed(0.58, loop_dt=0.05))
    ang = np.radians([0.0, 120.0, -45.0])
    start = np.stack([np.full(3, 5.0), np.full(3, 5.0), ang], axis=1)
    vel = 0.25 * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    plan = Plan(start[:, None, :2] + 20 * vel[:, None, :], np.ones(3, dtype=np.int64))
    every = 4 if mode == "thesis" else 1               # thesis: 5 Hz loop over 20 Hz fixes
    _, out = _feed(cfg, plan, start, vel, np.arange(0, 10.0, 0.05), every)
    np.testing.assert_allclose(out.velocity, vel, atol=1e-6)
    np.testing.assert_allclose(out.heading, ang, atol=1e-5)
    np.testing.assert_allclose(out.cross_track, 0.0, atol=1e-6)
    np.testing.assert_allclose(out.command[:, 1], 0.0, atol=1e-5)
    np.testing.assert_allclose(out.command[:, 0], 0.25)


def test_left_of_path_turns_right_and_inactive_rovers_hold():
    cfg = OnboardConfig(mode="timestamped", controller=ControllerConfig.designed(0.58, loop_dt=0.05))
    start = np.array([[0.0, 0.5, 0.0], [0.0, -0.5, 0.0]])     # left and right of the +x leg from y = 0
    plan = Plan(np.array([[[10.0, 0.5]], [[10.0, -0.5]]]), np.ones(2, dtype=np.int64))
    s = onboard_new(cfg, plan, start)
    s = onboard_receive(cfg, s, [0.0, 0.0], [[0.0, 0.5], [0.0, -0.5]], np.tile(np.eye(2) * 1e-8, (2, 1, 1)),
                        [True, True])
    # both on their own legs (start to waypoint): no turn; now move the legs' origin by a fix off the path
    s2 = onboard_receive(cfg, s, [0.05, 0.05], [[0.0125, 0.6], [0.0125, -0.6]],
                         np.tile(np.eye(2) * 1e-8, (2, 1, 1)), [True, True])
    s3, out = onboard_tick(cfg, plan, s2, 0.05, [True, False])
    assert out.ran.tolist() == [True, False]
    assert out.cross_track[0] > 0 and out.command[0, 1] < 0        # left of its leg: turn right (ΔV < 0)
    assert np.isnan(out.cross_track[1]) and out.command[1].tolist() == [0.0, 0.0]
    assert s3.plan_state.target.tolist() == [0, 0]


def test_no_fix_no_motion():
    cfg = OnboardConfig(mode="thesis")
    plan = Plan(np.array([[[5.0, 0.0]]]), np.ones(1, dtype=np.int64))
    s = onboard_new(cfg, plan, np.zeros((1, 3)))
    s = onboard_receive(cfg, s, [0.0], [[np.nan, np.nan]], np.full((1, 2, 2), np.nan), [False])
    s, out = onboard_tick(cfg, plan, s, 0.0)
    assert not out.ran[0] and out.command.tolist() == [[0.0, 0.0]]


def test_config_validation():
    with pytest.raises(ValueError, match="`mode` must be one of"):
        OnboardConfig(mode="kalman")
    with pytest.raises(ValueError, match="`accel_psd`"):
        OnboardConfig(mode="timestamped", accel_psd=-1.0)


@pytest.mark.parametrize("mode", ["thesis", "timestamped"])
@pytest.mark.parametrize("n", [4, 100])          # 4: everyone computed and merged; 100: a sub-batch
def test_ticking_a_subset_equals_ticking_those_rovers_alone(mode, n):
    # a third of the rovers tick; their outputs must be those of ticking everyone, the others untouched
    cfg = OnboardConfig(mode=mode, controller=ControllerConfig.designed(0.58, loop_dt=0.05))
    rng = np.random.default_rng(3)
    start = np.column_stack([rng.uniform(0, 5, n), rng.uniform(0, 5, n), rng.uniform(-3, 3, n)])
    plan = Plan(start[:, None, :2] + rng.uniform(2, 4, (n, 1, 2)), np.ones(n, dtype=np.int64))
    vel = rng.uniform(-0.2, 0.2, (n, 2))
    s, _ = _feed(cfg, plan, start, vel, np.arange(0, 1.0, 0.05))
    t = 1.0
    s = onboard_receive(cfg, s, np.full(n, t), start[:, :2] + vel * t + 0.01, np.tile(np.eye(2) * 1e-6, (n, 1, 1)),
                        np.ones(n, bool))
    active = np.arange(n) % 3 == 0
    s_sub, out_sub = onboard_tick(cfg, plan, s, t, active)
    s_all, out_all = onboard_tick(cfg, plan, s, t)
    for name in ("position", "velocity", "heading", "heading_desired", "cross_track", "command"):
        a, b = getattr(out_sub, name), getattr(out_all, name)
        np.testing.assert_array_equal(a[active], b[active], err_msg=name)
    assert np.isnan(out_sub.position[~active]).all() and np.isnan(out_sub.cross_track[~active]).all()
    np.testing.assert_array_equal(s_sub.command[~active], s.command[~active])
    np.testing.assert_array_equal(s_sub.heading[~active], s.heading[~active])
    assert not np.array_equal(out_sub.position[active], out_sub.velocity[active])


@pytest.mark.parametrize("mode", ["thesis", "timestamped"])
def test_replanning_keeps_the_estimate_and_starts_the_new_first_leg_where_the_rover_is(mode):
    from roverbed.onboard import onboard_replan

    cfg = OnboardConfig(mode=mode)
    plan = Plan.from_lists([[[10.0, 0.0]], [[0.0, 10.0]]])
    ob = onboard_new(cfg, plan, np.zeros((2, 3)))
    for k in range(1, 12):  # both rovers drive +x at 0.25 m/s (fixes exact)
        t = 0.05 * k
        ob = onboard_receive(cfg, ob, np.full(2, t), np.array([[0.25 * t, 0.0, 0.4]] * 2), np.tile(np.eye(3) * 1e-6, (2, 1, 1)),
                             np.ones(2, bool))
        ob, _ = onboard_tick(cfg, plan, ob, t + 0.01)
    new_plan = Plan.from_lists([[[10.0, 0.0]], [[3.0, 3.0], [4.0, 4.0]]])
    re = onboard_replan(cfg, ob, new_plan, np.array([1]))
    est = (ob.loop.x_hat if mode == "thesis" else ob.track.x)[1, :2]
    np.testing.assert_array_equal(re.plan_state.origin[1], est)          # the new leg starts at the estimate
    assert re.plan_state.target[1] == 0 and not re.plan_state.done[1]
    np.testing.assert_array_equal(re.plan_state.origin[0], ob.plan_state.origin[0])  # rover 0 untouched
    for name in ("loop", "track"):                                        # the estimator is kept bit for bit
        a, b = getattr(re, name), getattr(ob, name)
        if a is not None:
            for f in a.__dataclass_fields__:
                np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    np.testing.assert_array_equal(re.heading, ob.heading)
