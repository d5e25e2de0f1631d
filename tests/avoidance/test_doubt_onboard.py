"""The derived heading doubt as the onboard software passes it to the filter
(roverbed.onboard.onboard_avoid): a turn and its return, and the carried heading kept where surer."""

from dataclasses import replace

import numpy as np
import pytest

import roverbed.onboard as onboard
from roverbed.avoidance import AvoidanceConfig, Neighbours
from roverbed.control import Plan
from roverbed.onboard import OnboardAvoidance, OnboardConfig, OnboardOutput, onboard_avoid, onboard_new
from roverbed.vehicles import P3AT

W = P3AT.effective_width_m


def _setup(monkeypatch, cfg):
    seen = []
    filt = onboard.safety_filter

    def spy(*args, **kw):
        seen.append(float(kw["heading_error_rad"][0]))
        return filt(*args, **kw)

    monkeypatch.setattr(onboard, "safety_filter", spy)
    ocfg = OnboardConfig(mode="timestamped")
    ob = onboard_new(ocfg, Plan.from_lists([[[5.0, 0.0]]]), np.zeros((1, 3)))
    av = OnboardAvoidance(cfg, np.array([1]), np.array([P3AT.footprint_radius_m]), W, 0.7, 0.7)
    nb = Neighbours(np.array([1]), np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1), np.array([0.355]))
    return ocfg, ob, av, nb, seen


def _out(command, velocity, heading):
    nan = np.array([np.nan])
    return OnboardOutput(ran=np.array([True]), command=np.array([command]), position=np.zeros((1, 2)),
                         velocity=np.array([velocity]), heading=np.array([heading]), heading_desired=nan,
                         cross_track=nan, target=np.array([0]), done=np.array([False]))


def test_a_turn_on_the_spot_and_its_return_leave_the_spread_and_the_wheels_not_the_net(monkeypatch):
    cfg = AvoidanceConfig(heading_doubt="derived")
    ocfg, ob, av, nb, seen = _setup(monkeypatch, cfg)
    dt, dv = 0.05, 0.6
    for k in range(20):
        cmd = [0.0, dv if k < 10 else -dv]
        before = replace(ob, command=np.array([cmd]))        # the command in force over the tick
        ob, _ = onboard_avoid(ocfg, av, before, before, _out(cmd, [0.0, 0.0], 0.0), nb, dt)
    step = dv / W * dt
    # the last tick's doubt, from the heading as placed (the assumed doubt): the turn back undoes the
    # net, the spread and the wheels' errors stay
    want = cfg.heading_error_rad + cfg.turn_spread_ratio * 20 * step + cfg.wheel_turn_rate_radps * 20 * dt
    assert ob.turned_net[0] == pytest.approx(0.0, abs=1e-12)
    assert seen[-1] == pytest.approx(want, rel=1e-9)
    # half way (the turn made, not returned): the net part too
    assert seen[9] == pytest.approx(cfg.heading_error_rad + (cfg.turn_net_ratio + cfg.turn_spread_ratio) * 10 * step
                                    + cfg.wheel_turn_rate_radps * 10 * dt, rel=1e-9)
    # the assumed doubt charged every radian alike
    assumed = replace(cfg, heading_doubt="assumed")
    assert seen[-1] < assumed.heading_error_rad + assumed.turn_error_ratio * 20 * step


def test_a_moving_rover_keeps_its_carried_heading_where_it_is_surer_than_its_velocitys(monkeypatch):
    cfg = AvoidanceConfig(heading_doubt="derived")
    ocfg, ob, av, nb, seen = _setup(monkeypatch, cfg)
    # a velocity of 0.1 m/s along +y whose variance across (0.085 m/s: the filter's, q = 0.5) gives a
    # read doubt of 0.85 rad; the heading carried from a read of 0.3 rad by a turn of 0.01 rad is surer
    P = np.diag([1e-8, 1e-8, 0.085 ** 2, 0.085 ** 2])[None]
    P[0, 0, 2] = P[0, 2, 0] = P[0, 1, 3] = P[0, 3, 1] = 5e-7
    ob = replace(ob, track=replace(ob.track, P=P), heading=np.array([1.0]), read_doubt=np.array([0.3]),
                 turned=np.zeros(1), turned_net=np.zeros(1), carried_s=np.zeros(1))
    cmd = [0.1, 0.01 / 0.05 * W]                                 # a turn of 0.01 rad in the tick
    before = replace(ob, command=np.array([cmd]))
    after, out = onboard_avoid(ocfg, av, before, before, _out(cmd, [0.0, 0.1], np.pi / 2), nb, 0.05)
    assert out.heading[0] == pytest.approx(1.01, rel=1e-12)
    assert seen[-1] == pytest.approx(0.3 + (cfg.turn_net_ratio + cfg.turn_spread_ratio) * 0.01
                                     + cfg.wheel_turn_rate_radps * 0.05, rel=1e-9)
    # read whenever fast enough (carry_when_surer off): the velocity's heading, its doubt
    ocfg, ob2, av2, nb, seen = _setup(monkeypatch, replace(cfg, carry_when_surer=False))
    after, out = onboard_avoid(ocfg, av2, before, before, _out(cmd, [0.0, 0.1], np.pi / 2), nb, 0.05)
    assert out.heading[0] == pytest.approx(np.pi / 2)
    assert seen[-1] > 0.85


@pytest.mark.parametrize("model_it", [True, False])
def test_a_rover_turning_on_its_actuated_wheels_carries_its_heading_within_its_doubt_only_through_their_model(
        monkeypatch, model_it):
    # the P3-AT's latency, ramps and speed loop (noiseless) turn the rover after its commands: turns
    # on the spot of 0.6 m/s ΔV, left and right every 0.4 s, at 20 Hz. The truth: the vehicle moved
    # by each tick's command in 5 ms steps. Counted through the actuation's model the carried
    # heading's error is only the model's rounding; counted as acting at once, it leads the true
    # heading by more than its doubt
    from roverbed.vehicles import SkidSteer

    cfg = AvoidanceConfig(heading_doubt="derived")
    ocfg, ob, av, nb, seen = _setup(monkeypatch, cfg)
    actuated = SkidSteer(P3AT, model="plain", width_m=W, disturbance=False, actuation=True)
    if model_it:
        av = replace(av, actuator=actuated)
    truth = actuated.initial_state(np.zeros((1, 3)))
    dt, worst, over = 0.05, 0.0, 0
    for k in range(80):
        cmd = [0.0, 0.6 if (k // 8) % 2 == 0 else -0.6]
        before = replace(ob, command=np.array([cmd]))
        for _ in range(10):
            truth = actuated.move(truth, np.array([cmd]), dt / 10)
        ob, _ = onboard_avoid(ocfg, av, before, before, _out(cmd, [0.0, 0.0], 0.0), nb, dt)
        err = abs((ob.heading[0] - truth[0, 2] + np.pi) % (2 * np.pi) - np.pi)
        worst = max(worst, err)
        over += err > seen[-1] - cfg.heading_error_rad      # beyond what the turns add to the start's doubt
    if model_it:
        assert worst < 1e-9 and over == 0
    else:
        assert worst > 0.1 and over > 10
