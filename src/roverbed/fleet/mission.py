"""A rover's mission as its onboard software runs it: the onboard configuration, waypoints, start
pose and loop period a Plan message describes; the fixes a rover program's positioning systems
delivered, fed to its batch of rovers; and the warm-up that compiles the onboard kernels before the
program's first loop step."""

from __future__ import annotations

import msgspec
import numpy as np

from .messages import MessageError, Plan

__all__ = ["onboard_from_plan", "receive_fixes", "warm_up"]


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


def receive_fixes(config, state, fixes, active: np.ndarray, t_origin: float):
    """The onboard state ``state`` (OnboardConfig ``config``, R rovers) after the fixes ``fixes``
    (R lists of :class:`roverbed.drivers.Fix`, each oldest first; times epoch s) of the rovers
    ``active`` (R,) bool. One batched update per fix index: the j-th fix of every rover that has one;
    time stamps enter as seconds since ``t_origin``. The rows never mix."""
    from ..onboard import onboard_receive

    for j in range(max((len(fl) for fl in fixes), default=0)):
        have = np.array([len(fl) > j for fl in fixes]) & active
        if not have.any():
            continue
        t = np.array([fl[j].t - t_origin if len(fl) > j else np.nan for fl in fixes])
        pos = np.array([fl[j].position if len(fl) > j else np.full(3, np.nan) for fl in fixes])
        cov = np.array([fl[j].covariance if len(fl) > j else np.eye(3) for fl in fixes])
        ok = have & np.array([len(fl) > j and fl[j].ok for fl in fixes])
        state = onboard_receive(config, state, t, pos, cov, ok)
    return state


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
