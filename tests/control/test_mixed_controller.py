"""A batch of rovers of two kinds, each driven by its own law, gives what each kind's batch gives alone."""

import numpy as np
import pytest

from roverbed.control import ControllerConfig, Plan, PlanState, WaypointController, start_plan
from roverbed.control.mixed import MixedController
from roverbed.control.protocol import ControlStep, Estimate


class Counting:
    """A law with memory (ticks counted per rover, two columns of state) and three command columns."""

    command_dim = 3

    def initial_state(self, count):
        return np.zeros((count, 2))

    def step(self, plan, plan_state, estimate, state):
        state = state + np.array([1.0, 0.5])
        command = np.stack([state[:, 0], estimate.position[:, 0], np.nan_to_num(estimate.altitude)], axis=1)
        return ControlStep(command, plan_state, state, None, np.zeros(len(state)))


def _estimate(rng, b):
    return Estimate(t=np.full(b, 1.0), position=rng.uniform(0, 5, (b, 2)), velocity=rng.normal(0, 0.2, (b, 2)),
                    heading=rng.uniform(-np.pi, np.pi, b), altitude=rng.uniform(0, 2, b))


def _rows(est, idx):
    return Estimate(*(getattr(est, f)[idx] for f in ("t", "position", "velocity", "heading", "altitude")))


def test_each_row_gets_its_own_kinds_law_and_keeps_its_own_memory():
    rng = np.random.default_rng(5)
    b = 9
    kinds = np.array([0, 1, 0, 0, 1, 1, 0, 1, 0])
    plan = Plan.from_lists([rng.uniform(0, 5, (3, 2)) for _ in range(b)], speed=rng.uniform(0.1, 0.4, b))
    ps = start_plan(plan, rng.uniform(0, 5, (b, 2)))
    wc, cnt = WaypointController(ControllerConfig()), Counting()
    mixed = MixedController([wc, cnt], kinds)
    assert mixed.command_dim == 3
    state = mixed.initial_state(b)
    for _ in range(3):
        est = _estimate(rng, b)
        step = mixed.step(plan, ps, est, state)
        for k, law in enumerate((wc, cnt)):
            idx = np.flatnonzero(kinds == k)
            alone = law.step(plan.rows(idx), PlanState(ps.target[idx], ps.origin[idx], ps.done[idx]), _rows(est, idx),
                             None if k == 0 else state[idx, 1:3])
            np.testing.assert_array_equal(step.command[idx, :law.command_dim], alone.command)
            np.testing.assert_array_equal(step.command[idx, law.command_dim:], 0.0)   # padding
            np.testing.assert_array_equal(step.plan_state.target[idx], alone.plan_state.target)
            if k == 1:
                np.testing.assert_array_equal(step.state[idx, 1:3], alone.state)
        ps, state = step.plan_state, step.state
    # three ticks: each Counting rover counted 3 ticks; the kind column never changes
    np.testing.assert_array_equal(state[kinds == 1, 1], 3.0)
    np.testing.assert_array_equal(state[:, 0], kinds)


def test_a_sub_batch_of_rows_keeps_every_row_with_its_law():
    rng = np.random.default_rng(6)
    b = 6
    kinds = np.array([1, 0, 1, 0, 1, 0])
    plan = Plan.from_lists([rng.uniform(0, 5, (2, 2)) for _ in range(b)])
    ps = start_plan(plan, rng.uniform(0, 5, (b, 2)))
    mixed = MixedController([WaypointController(ControllerConfig()), Counting()], kinds)
    state = mixed.initial_state(b)
    est = _estimate(rng, b)
    full = mixed.step(plan, ps, est, state)
    idx = np.array([1, 2, 5])  # what onboard_tick hands over when only these rovers tick
    sub = mixed.step(plan.rows(idx), PlanState(ps.target[idx], ps.origin[idx], ps.done[idx]), _rows(est, idx),
                     state[idx])
    np.testing.assert_array_equal(sub.command, full.command[idx])
    np.testing.assert_array_equal(sub.state, full.state[idx])


def test_bad_kinds_are_refused():
    with pytest.raises(ValueError, match="kinds"):
        MixedController([Counting()], [0, 1])
    with pytest.raises(TypeError, match="Controller"):
        MixedController([object()], [0])
