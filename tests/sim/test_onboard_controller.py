"""The onboard software with a researcher's own control law (a Controller defined here, not in the
package): it is handed each ticking rover's estimate (with the newest fix's altitude), its plan
with the rover's own speed and its own state, rows selected like every other part of the state;
its commands have its own width; a law that fails is an error naming it; a replan keeps its state."""

import numpy as np
import pytest

from roverbed._batch import put_rows, take_rows, where_rows
from roverbed.control import ControlStep, Plan
from roverbed.onboard import (ControllerError, OnboardConfig, onboard_new, onboard_receive, onboard_replan,
                              onboard_tick)


class CountingLaw:
    """Counts each rover's ticks in its state; commands (its plan speed, the tick count, the altitude
    or -1 without one)."""

    command_dim = 3

    def __init__(self, default_speed=0.1):
        self.default_speed = default_speed
        self.seen = []  # the estimates it was given

    def initial_state(self, count):
        return np.zeros((count, 1))

    def step(self, plan, plan_state, estimate, state):
        self.seen.append(estimate)
        state = state + 1.0
        command = np.column_stack([plan.speeds(self.default_speed), state[:, 0],
                                   np.nan_to_num(estimate.altitude, nan=-1.0)])
        return ControlStep(command, plan_state, state)


class Raising:
    command_dim = 2

    def initial_state(self, count):
        return None

    def step(self, plan, plan_state, estimate, state):
        raise ValueError("no gain")


class Answering:
    """Answers what it is told to (a wrong answer, for the checks)."""

    command_dim = 2

    def __init__(self, answer):
        self.answer = answer

    def initial_state(self, count):
        return None

    def step(self, plan, plan_state, estimate, state):
        return self.answer(plan_state, estimate.position.shape[0])


def _fixes(cfg, ob, t, xy, z=None, ok=None):
    r = xy.shape[0]
    pos = xy if z is None else np.column_stack([xy, z])
    d = pos.shape[1]
    return onboard_receive(cfg, ob, np.full(r, t), pos, np.tile(np.eye(d) * 1e-6, (r, 1, 1)),
                           np.ones(r, bool) if ok is None else ok)


@pytest.mark.parametrize("mode", ["thesis", "timestamped"])
@pytest.mark.parametrize("n", [6, 100])  # 6: everyone computed and merged; 100: the active rows alone
def test_the_law_gets_the_estimate_and_its_own_rows_and_commands_of_its_width(mode, n):
    law = CountingLaw(default_speed=0.1)
    cfg = OnboardConfig(mode=mode, controller=law)
    rng = np.random.default_rng(2)
    start = np.column_stack([rng.uniform(0, 5, n), rng.uniform(0, 5, n), np.zeros(n)])
    speed = np.where(np.arange(n) % 2 == 0, 0.3, np.nan)  # half at their own speed, half at the law's
    plan = Plan.from_lists([s[:2] + 3.0 for s in start], speed=speed)
    ob = onboard_new(cfg, plan, start)
    assert ob.command.shape == (n, 3) and ob.controller_state.shape == (n, 1)
    ticks = np.zeros(n)
    z = 0.4 + 0.01 * np.arange(n)
    for k in range(1, 6):
        t = 0.2 * k
        ob = _fixes(cfg, ob, t, start[:, :2], z)
        active = (np.arange(n) + k) % 3 == 0  # a third: with 100 rovers a sub-batch
        law.seen.clear()
        ob, out = onboard_tick(cfg, plan, ob, t + 0.01, active)
        ticks += active & out.ran
    assert out.ran[active].all()
    np.testing.assert_array_equal(ob.controller_state[:, 0], ticks)       # each row counted its own ticks
    np.testing.assert_array_equal(out.command[active, 1], ticks[active])
    np.testing.assert_array_equal(out.command[active, 0], np.where(np.isnan(speed), 0.1, 0.3)[active])
    np.testing.assert_array_equal(out.command[active, 2], z[active])      # the altitude: the fix's z
    seen = law.seen[-1]
    rows = slice(None) if seen.position.shape[0] == n else active         # a sub-batch sees its rows alone
    assert seen.position.shape[0] == (n if n < 64 else active.sum())
    np.testing.assert_array_equal(seen.position[out.ran[rows]], out.position[active])
    np.testing.assert_array_equal(seen.t[out.ran[rows]], np.full(active.sum(), 1.01))
    assert not np.isnan(out.command[~active]).any()                        # the others keep their last command


def test_altitude_is_the_newest_fix_z_and_nan_for_none_or_a_2d_fix():
    law = CountingLaw()
    cfg = OnboardConfig(mode="timestamped", controller=law)
    plan = Plan.from_lists([[[5.0, 0.0]]] * 3)
    ob = onboard_new(cfg, plan, np.zeros((3, 3)))
    assert np.isnan(ob.altitude).all()
    xy = np.zeros((3, 2))
    ob = _fixes(cfg, ob, 0.05, xy, [0.4, 0.5, 0.6], ok=np.array([True, True, False]))
    np.testing.assert_array_equal(ob.altitude[:2], [0.4, 0.5])
    assert np.isnan(ob.altitude[2])
    ob = _fixes(cfg, ob, 0.10, xy, ok=np.array([False, True, True]))      # 2-D fixes: no altitude
    assert ob.altitude[0] == 0.4 and np.isnan(ob.altitude[1:]).all()
    ob, _ = onboard_tick(cfg, plan, ob, 0.11)
    np.testing.assert_array_equal(law.seen[-1].altitude, ob.altitude)


def test_a_rover_without_an_estimate_keeps_its_law_state_and_commands_zero():
    law = CountingLaw()
    cfg = OnboardConfig(mode="timestamped", controller=law)
    plan = Plan.from_lists([[[5.0, 0.0]]] * 2)
    ob = onboard_new(cfg, plan, np.zeros((2, 3)))
    ob = _fixes(cfg, ob, 0.05, np.zeros((2, 2)), ok=np.array([True, False]))
    ob, out = onboard_tick(cfg, plan, ob, 0.06)
    assert out.ran.tolist() == [True, False]
    assert ob.controller_state[:, 0].tolist() == [1.0, 0.0]
    assert out.command[1].tolist() == [0.0, 0.0, 0.0]
    assert np.isnan(out.heading_desired).all() and np.isnan(out.cross_track).all()  # the law gave none


def _ticked(cfg, n=2):
    plan = Plan.from_lists([[[5.0, 0.0]]] * n)
    ob = onboard_new(cfg, plan, np.zeros((n, 3)))
    ob = _fixes(cfg, ob, 0.05, np.zeros((n, 2)))
    return plan, ob


def test_a_law_that_raises_is_a_controller_error_naming_it():
    cfg = OnboardConfig(mode="timestamped", controller=Raising())
    plan, ob = _ticked(cfg)
    with pytest.raises(ControllerError, match=r"controller .*:Raising: step raised ValueError: no gain") as e:
        onboard_tick(cfg, plan, ob, 0.06)
    assert isinstance(e.value.__cause__, ValueError)


@pytest.mark.parametrize("answer, words", [
    (lambda ps, r: None, "returned NoneType, not a ControlStep"),
    (lambda ps, r: ControlStep(np.zeros((r, 1)), ps), r"commands of shape \(2, 1\), expected \(2, 2\)"),
    (lambda ps, r: ControlStep(np.full((r, 2), np.nan), ps), "commands that are not finite"),
    (lambda ps, r: ControlStep(np.zeros((r, 2)), None), "plan_state that is not a PlanState"),
    (lambda ps, r: ControlStep(np.zeros((r, 2)), ps, np.zeros(r)), "a state of another shape"),
    (lambda ps, r: ControlStep(np.zeros((r, 2)), ps, None, np.zeros(r + 1)), r"heading_desired of shape \(3,\)"),
])
def test_a_wrong_answer_is_a_controller_error_saying_what_is_wrong(answer, words):
    cfg = OnboardConfig(mode="timestamped", controller=Answering(answer))
    plan, ob = _ticked(cfg)
    with pytest.raises(ControllerError, match=words):
        onboard_tick(cfg, plan, ob, 0.06)


def test_what_is_not_a_controller_is_refused():
    with pytest.raises(TypeError, match="implement the Controller protocol"):
        OnboardConfig(mode="thesis", controller=object())

    class NoWidth(Raising):
        command_dim = 0

    with pytest.raises(ValueError, match="`command_dim` must be a positive integer"):
        OnboardConfig(mode="thesis", controller=NoWidth())

    class BadMemory(Raising):
        def initial_state(self, count):
            return np.zeros(count + 1)

    with pytest.raises(ControllerError, match=r"initial_state\(2\) must be None or an array of 2 rows"):
        onboard_new(OnboardConfig(mode="thesis", controller=BadMemory()), Plan.from_lists([[[1.0, 0.0]]] * 2),
                    np.zeros((2, 3)))


@pytest.mark.parametrize("mode", ["thesis", "timestamped"])
def test_a_replan_keeps_the_estimator_and_the_law_state_and_restarts_progress_from_the_estimate(mode):
    law = CountingLaw()
    cfg = OnboardConfig(mode=mode, controller=law)
    plan = Plan.from_lists([[[10.0, 0.0]], [[10.0, 0.0]]])
    ob = onboard_new(cfg, plan, np.zeros((2, 3)))
    for k in range(1, 7):  # both drive +x at 0.25 m/s (exact fixes), ticking at the thesis loop's 0.2 s
        t = 0.2 * k
        ob = _fixes(cfg, ob, t, np.array([[0.25 * t, 0.0]] * 2), [0.4, 0.4])
        ob, _ = onboard_tick(cfg, plan, ob, t + 0.01)
    new_plan = Plan.from_lists([[[10.0, 0.0]], [[3.0, 3.0], [4.0, 4.0]]], speed=[np.nan, 0.2])
    re = onboard_replan(cfg, ob, new_plan, np.array([False, True]))
    est = (ob.loop.x_hat if mode == "thesis" else ob.track.x)[1, :2]
    np.testing.assert_array_equal(re.plan_state.origin[1], est)
    assert re.plan_state.target[1] == 0 and not re.plan_state.done[1]
    np.testing.assert_array_equal(re.controller_state, ob.controller_state)
    for name in ("latest_t", "latest_pos", "altitude", "heading", "command"):
        np.testing.assert_array_equal(getattr(re, name), getattr(ob, name), err_msg=name)
    est_state = re.loop if mode == "thesis" else re.track
    for f in est_state.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(est_state, f), getattr(ob.loop if mode == "thesis" else ob.track, f))
    re, out = onboard_tick(cfg, new_plan, _fixes(cfg, re, 1.4, np.array([[0.35, 0.0]] * 2), [0.4, 0.4]), 1.41)
    assert out.ran.all()
    np.testing.assert_array_equal(re.controller_state, ob.controller_state + 1)  # it counts on
    assert out.command[:, 0].tolist() == [0.1, 0.2]                              # the new plan's speed


def test_rows_of_a_state_that_is_an_array_or_none():
    a = np.arange(8.0).reshape(4, 2)
    idx = np.array([1, 3])
    np.testing.assert_array_equal(take_rows(a, idx), a[idx])
    np.testing.assert_array_equal(put_rows(a, idx, -a[idx]), [[0, 1], [-2, -3], [4, 5], [-6, -7]])
    np.testing.assert_array_equal(where_rows(np.array([True, False, True, False]), -a, a),
                                  [[0, -1], [2, 3], [-4, -5], [6, 7]])
    assert take_rows(None, idx) is None and put_rows(None, idx, None) is None
    assert where_rows(np.ones(4, bool), None, None) is None
