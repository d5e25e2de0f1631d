"""A small closed loop on TRUE state: controller and vehicle only, no sensor and no estimator.

It shows what guidance and heading control do by themselves — the proportional algorithm's
orbit around a close waypoint, the ground-track transient from an angled start, a model
mismatch — and is the reference the full simulator (sensor, estimator, jitter) is compared
against. The vehicle is stepped once per loop tick with the command held (exact arcs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..vehicles._base import Vehicle, as_batch
from .controller import ControllerConfig, controller_step
from .guidance import Plan, start_plan

__all__ = ["ClosedLoopRun", "run_closed_loop"]


@dataclass(frozen=True)
class ClosedLoopRun:
    """Record of a closed-loop run of B rovers over N loop ticks.

    t (N+1,) s; pose (N+1, B, 3) true x, y, heading; command (N, B, 2) V, ΔV; cross_track (N, B) m;
    heading_desired (N, B) rad; target (N, B) waypoint index; done (N+1, B); saturated (N, B);
    arrival_time_s (B,) the first time the plan was done (NaN if never)."""

    t: np.ndarray
    pose: np.ndarray
    command: np.ndarray
    cross_track: np.ndarray
    heading_desired: np.ndarray
    target: np.ndarray
    done: np.ndarray
    saturated: np.ndarray
    arrival_time_s: np.ndarray


def run_closed_loop(vehicle: Vehicle, config: ControllerConfig, plan: Plan, start_pose, *, duration_s: float,
                    loop_hz: float = 20.0, rng: np.random.Generator | None = None) -> ClosedLoopRun:
    """Run ``controller_step`` on the vehicle's true pose at ``loop_hz`` for ``duration_s``.

    start_pose : (B, 3) x, y, heading. ``rng`` feeds the vehicle's disturbances (needed when they
    are on). Returns a :class:`ClosedLoopRun`."""
    pose0 = as_batch(start_pose, "start_pose", 3)
    if not (np.isfinite(duration_s) and duration_s > 0 and np.isfinite(loop_hz) and loop_hz > 0):
        raise ValueError("`duration_s` and `loop_hz` must be positive numbers")
    dt = 1.0 / loop_hz
    n = int(round(duration_s * loop_hz))
    b = pose0.shape[0]
    state = vehicle.initial_state(pose0, rng)
    plan_state = start_plan(plan, pose0[:, :2])
    pose = np.empty((n + 1, b, 3))
    done = np.empty((n + 1, b), dtype=bool)
    command = np.empty((n, b, 2))
    d = np.empty((n, b))
    theta_d = np.empty((n, b))
    target = np.empty((n, b), dtype=np.int64)
    sat = np.empty((n, b), dtype=bool)
    pose[0], done[0] = state[:, :3], plan_state.done
    for k in range(n):
        out, plan_state = controller_step(config, plan, plan_state, state[:, :2], state[:, 2])
        command[k], d[k], theta_d[k], target[k], sat[k] = (out.command, out.cross_track, out.heading_desired,
                                                           plan_state.target, out.saturated)
        state = vehicle.step(state, out.command, dt, rng)
        pose[k + 1], done[k + 1] = state[:, :3], plan_state.done
    t = np.arange(n + 1) * dt
    first = np.argmax(done, axis=0)
    arrival = np.where(done.any(axis=0), t[first], np.nan)
    return ClosedLoopRun(t, pose, command, d, theta_d, target, done, sat, arrival)
