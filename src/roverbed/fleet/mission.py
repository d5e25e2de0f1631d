"""A rover's mission as its onboard software runs it: the onboard configuration, waypoints, start
pose and loop period a Plan message describes; the fixes a rover program's positioning systems
delivered, fed to its batch of rovers; and the warm-up that compiles the onboard kernels before the
program's first loop step."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .messages import MessageError, Plan

__all__ = ["OnboardPlan", "onboard_from_plan", "receive_fixes", "warm_up"]


class OnboardPlan(NamedTuple):
    """What a Plan message tells a rover's onboard software: ``config`` (OnboardConfig, from the
    plan's onboard settings), ``waypoints`` (K, 2) from the first to drive, ``start`` (3,) pose,
    ``period_s`` the loop period, ``speed`` m/s the rover's row of the control plan's speed (NaN:
    the controller's)."""

    config: object
    waypoints: np.ndarray
    start: np.ndarray
    period_s: float
    speed: float


def onboard_from_plan(plan: Plan) -> OnboardPlan:
    """The onboard configuration, waypoints, start pose, loop period and speed a Plan message
    describes (:class:`OnboardPlan`). The plan's speed, when given (> 0), is the rover's own
    (``roverbed.control.Plan.speed``); rovers of one program with other speeds share one batch.
    MessageError if the settings do not make a controller (a user's class that cannot be loaded
    or made among them) or the speed is beyond the built-in law's wheel limit."""
    from ..control import ControllerConfig
    from ..onboard import ControllerError
    from ..schema.mission import onboard_config

    wp = np.asarray(plan.waypoints)[plan.first_waypoint:]
    spec = plan.onboard
    try:
        cfg = onboard_config(spec)
    except (ValueError, ControllerError) as e:  # InputError (a user's class) is a ValueError
        raise MessageError(f"plan settings: {e}") from None
    speed = float(plan.speed) if plan.speed > 0 else math.nan
    c = cfg.controller
    if isinstance(c, ControllerConfig) and speed > c.max_wheel_speed_mps:
        raise MessageError(f"plan speed {speed:g} m/s exceeds the wheel limit {c.max_wheel_speed_mps:g} m/s")
    return OnboardPlan(cfg, wp, np.asarray(plan.start, dtype=float), spec.loop_period_s, speed)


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
