"""A rover's mission as its onboard software runs it: the onboard configuration, waypoints, start
pose and loop period a Plan message describes, and the warm-up that compiles the onboard kernels
before a rover program's first loop step."""

from __future__ import annotations

import msgspec
import numpy as np

from .messages import MessageError, Plan

__all__ = ["onboard_from_plan", "warm_up"]


def onboard_from_plan(plan: Plan):
    """The onboard configuration, waypoints, start pose and loop period a Plan message describes
    (the plan's speed, when given, replaces the controller's). Returns (OnboardConfig, waypoints
    (K, 2), start (3,), loop period s). MessageError if the settings do not make a controller."""
    from ..schema.mission import onboard_config

    wp = np.asarray(plan.waypoints)[plan.first_waypoint:]
    spec = plan.onboard
    if plan.speed > 0:
        spec = msgspec.structs.replace(spec, controller=msgspec.structs.replace(spec.controller, speed_mps=plan.speed))
    try:
        cfg = onboard_config(spec)
    except ValueError as e:
        raise MessageError(f"plan settings: {e}") from None
    return cfg, wp, np.asarray(plan.start, dtype=float), spec.loop_period_s


def warm_up() -> None:
    """Compile the onboard software's kernels now (a first loop step must not take seconds)."""
    from ..control import Plan as ControlPlan
    from ..onboard import OnboardConfig, onboard_new, onboard_receive, onboard_tick

    for mode in ("timestamped", "thesis"):
        cfg = OnboardConfig(mode=mode)
        plan = ControlPlan.from_lists([[[1.0, 0.0]]])
        ob = onboard_new(cfg, plan, np.zeros((1, 3)))
        for t in (0.05, 0.1, 0.3, 0.5):
            ob = onboard_receive(cfg, ob, np.array([t]), np.array([[0.01 * t, 0.0, 0.4]]),
                                 np.eye(3)[None] * 1e-6, np.array([True]))
            ob, _ = onboard_tick(cfg, plan, ob, t + 0.01)
