"""The built-in law as a Controller: the protocol's answer is the readable specification's
(controller_step_reference, composed from the public numpy functions), for both laws, with and
without per-rover speeds, directly and through the onboard software."""

import numpy as np
import pytest

from roverbed.control import (ControllerConfig, ControlStep, Controller, Estimate, Plan, PlanState,
                              WaypointController)
from roverbed.control.controller import controller_step_reference
from roverbed.onboard import OnboardConfig, onboard_new, onboard_receive, onboard_tick


def _batch(rng, b=120, k=3, per_rover_speed=False):
    wps = rng.uniform(-3, 3, (b, k, 2))
    speed = np.where(rng.random(b) < 0.5, np.nan, rng.uniform(0.05, 0.6, b)) if per_rover_speed else None
    plan = Plan(wps, rng.integers(1, k + 1, b), speed)
    target = np.minimum(rng.integers(0, k, b), plan.count - 1)
    st = PlanState(target, rng.uniform(-3, 3, (b, 2)), rng.random(b) < 0.1)
    return plan, st


def test_the_built_in_law_implements_the_protocol():
    law = WaypointController(ControllerConfig())
    assert isinstance(law, Controller) and law.command_dim == 2 and law.initial_state(5) is None
    assert not isinstance(ControllerConfig(), Controller)  # settings, not a law: the onboard software wraps them
    assert OnboardConfig(mode="thesis", controller=ControllerConfig(kv=3.0)).control_law == \
        WaypointController(ControllerConfig(kv=3.0))
    with pytest.raises(TypeError, match="`config` must be a ControllerConfig"):
        WaypointController("ground_track")


@pytest.mark.parametrize("law", ["ground_track", "proportional"])
@pytest.mark.parametrize("per_rover_speed", [False, True])
def test_the_protocols_step_gives_the_reference_commands_and_progress(law, per_rover_speed):
    rng = np.random.default_rng(11)
    plan, st = _batch(rng, per_rover_speed=per_rover_speed)
    b = plan.count.shape[0]
    pos = rng.uniform(-3, 3, (b, 2))
    heading = rng.uniform(-np.pi, np.pi, b)
    cfg = ControllerConfig(law=law, max_differential_mps=0.4)
    est = Estimate(t=np.zeros(b), position=pos, velocity=np.full((b, 2), np.nan), heading=heading,
                   altitude=np.full(b, np.nan))  # the built-in law steers by position and heading alone
    step = WaypointController(cfg).step(plan, st, est, None)
    ref, ref_state = controller_step_reference(cfg, plan, st, pos, heading)
    assert isinstance(step, ControlStep) and step.state is None and step.command.shape == (b, 2)
    np.testing.assert_allclose(step.command, np.stack([ref.speed, ref.differential], axis=1), rtol=0, atol=1e-12)
    np.testing.assert_allclose(step.cross_track, ref.cross_track, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.cos(step.heading_desired - ref.heading_desired), 1.0, atol=1e-12)
    np.testing.assert_array_equal(step.plan_state.target, ref_state.target)
    np.testing.assert_array_equal(step.plan_state.done, ref_state.done)


@pytest.mark.parametrize("mode", ["thesis", "timestamped"])
def test_the_onboard_commands_are_the_reference_law_on_the_onboard_estimate(mode):
    # the onboard software hands the law its estimate: its commands are the reference's on that
    # estimate's position and heading, for rovers at their own speeds
    rng = np.random.default_rng(5)
    n = 6
    start = np.column_stack([rng.uniform(0, 5, n), rng.uniform(0, 5, n), rng.uniform(-3, 3, n)])
    plan = Plan.from_lists([s[:2] + rng.uniform(2, 4, (2, 2)) for s in start],
                           speed=[0.2, 0.3, np.nan, 0.15, 0.25, np.nan])
    cfg = OnboardConfig(mode=mode, controller=ControllerConfig(speed_mps=0.22))
    ob = onboard_new(cfg, plan, start)
    vel = rng.uniform(-0.2, 0.2, (n, 2))
    for k in range(1, 30):
        t = 0.05 * k
        ob = onboard_receive(cfg, ob, np.full(n, t), start[:, :2] + vel * t, np.tile(np.eye(2) * 1e-6, (n, 1, 1)),
                             np.ones(n, bool))
        before = ob
        ob, out = onboard_tick(cfg, plan, ob, t + 0.01)
    assert out.ran.all()
    ref, _ = controller_step_reference(cfg.controller, plan, before.plan_state, out.position, out.heading)
    np.testing.assert_allclose(out.command, np.stack([ref.speed, ref.differential], axis=1), rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.command[:4, 0], [0.2, 0.3, 0.22, 0.15])  # each rover its own V
