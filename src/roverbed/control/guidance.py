"""Guidance: the desired heading from the position and the plan (thesis 2.3.3, eq. 2.24–2.32),
and waypoint sequencing.

Conventions: heading counter-clockwise from +x; the cross-track error ``d`` is positive when the
rover is LEFT of the leg (seen along its direction); angles are wrapped to ``[-π, π)``.

* Proportional algorithm (eq. 2.24): ``θ_d = atan2(Y − Ŷ, X − X̂)``, straight at the waypoint.
  Near a waypoint that needs a turn of more than 90° it can orbit the waypoint for ever: with a
  heading loop of rate gain ``k`` (rad/s per rad) and speed ``V``, the polar dynamics
  ``ρ̇ = −V cos e``, ``ė = (V/ρ) sin e − k e`` have a stable orbit at ``e = 90°``,
  ``ρ* = 2V/(kπ)`` (or ``V/ω_max`` when the turn rate saturates); an acceptance radius smaller
  than the orbit never fires.
* Heading autopilot with ground-track control (eq. 2.25–2.32):
  ``θ_d = θ_ref − clip(d / (τ V), ±θ_max)``. The minus sign steers back with ``d`` positive left
  (see :mod:`roverbed.control.heading` on the thesis's printed sign); the clip bounds the
  intercept angle, which the linear law of eq. 2.31 leaves unbounded.

Waypoint sequencing (:func:`advance_plan`): each rover follows the leg from ``origin`` (its start,
then the last waypoint reached) to ``waypoints[target]``. It switches to the next leg when it is
within ``acceptance_radius`` of the target or, with ``switch_on_passing``, when its along-track
progress reaches the leg's length (it has crossed the line through the target perpendicular to
the leg) within ``passing_band_m`` of the leg's line; passed farther to the side (pushed off its
way), the waypoint is not reached and the leg starts afresh from where the rover is. Reaching the
last waypoint sets ``done``; the controller then stops the rover. The
passing rule keeps a rover that misses a waypoint (a turn tighter than it can make) from turning
back for it; on the LAST waypoint it can therefore stop up to a turning radius away from it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..vehicles._base import as_batch
from ..vehicles.skid_steer import wrap_angle

__all__ = ["LegGeometry", "Plan", "PlanState", "advance_plan", "cross_track", "ground_track_heading",
           "heading_from_velocity", "proportional_heading", "start_plan"]


@dataclass(frozen=True)
class LegGeometry:
    """Where rovers are relative to their legs, each (B,): cross_track d (m, positive left),
    along_track progress from the leg's start (m), theta_ref the leg's direction (rad), length (m)."""

    cross_track: np.ndarray
    along_track: np.ndarray
    theta_ref: np.ndarray
    length: np.ndarray


def cross_track(position, start, end) -> LegGeometry:
    """Geometry of positions (B, 2) relative to legs from ``start`` (B, 2) to ``end`` (B, 2)
    (eq. 2.25–2.28): ``d = r̂ × p`` (z-component, positive left), ``s = r̂ · p``, with ``p`` the
    position from ``start`` and ``r̂`` the leg's unit vector. A leg of zero length takes the
    direction from the position to ``end`` (so ``d = 0``)."""
    p = as_batch(position, "position", 2)
    a = np.broadcast_to(as_batch(start, "start", 2), p.shape)
    b = np.broadcast_to(as_batch(end, "end", 2), p.shape)
    r = b - a
    length = np.hypot(r[:, 0], r[:, 1])
    rel = p - a
    degenerate = length < 1e-9
    r = np.where(degenerate[:, None], b - p, r)
    norm = np.hypot(r[:, 0], r[:, 1])
    u = np.divide(r, norm[:, None], out=np.tile([1.0, 0.0], (p.shape[0], 1)), where=norm[:, None] > 0)
    d = u[:, 0] * rel[:, 1] - u[:, 1] * rel[:, 0]
    s = u[:, 0] * rel[:, 0] + u[:, 1] * rel[:, 1]
    return LegGeometry(np.where(degenerate, 0.0, d), s, np.arctan2(u[:, 1], u[:, 0]), length)


def proportional_heading(position, waypoint) -> np.ndarray:
    """Eq. 2.24: the bearing (B,) from positions (B, 2) to waypoints (B, 2), rad (atan2, all quadrants)."""
    p = as_batch(position, "position", 2)
    w = np.broadcast_to(as_batch(waypoint, "waypoint", 2), p.shape)
    return np.arctan2(w[:, 1] - p[:, 1], w[:, 0] - p[:, 0])


def ground_track_heading(cross_track_m, theta_ref, speed_mps, tau_s, max_intercept_rad) -> np.ndarray:
    """Eq. 2.31 with the sign for ``d`` positive left and a bounded intercept:
    ``θ_d = wrap(θ_ref − clip(d / (τ |V|), ±θ_max))``, (B,). At ``V = 0`` the intercept is ±θ_max
    (or 0 on the path)."""
    d = np.asarray(cross_track_m, dtype=float)
    denom = np.asarray(tau_s, dtype=float) * np.abs(np.asarray(speed_mps, dtype=float))
    denom, d = np.broadcast_arrays(denom, d)
    lim = np.asarray(max_intercept_rad, dtype=float)
    ratio = np.divide(d, denom, out=np.zeros(d.shape), where=denom > 0)
    intercept = np.where(denom > 0, np.clip(ratio, -lim, lim), np.sign(d) * lim)
    return wrap_angle(np.asarray(theta_ref, dtype=float) - intercept)


def heading_from_velocity(velocity, fallback, *, min_speed_mps: float = 0.02) -> np.ndarray:
    """Heading (B,) of velocities (B, 2); where the speed is below ``min_speed_mps`` (the direction
    is noise) the ``fallback`` (B,) heading is kept."""
    v = as_batch(velocity, "velocity", 2)
    fb = np.broadcast_to(np.asarray(fallback, dtype=float), v.shape[:1])
    return np.where(np.hypot(v[:, 0], v[:, 1]) >= min_speed_mps, np.arctan2(v[:, 1], v[:, 0]), fb)


@dataclass(frozen=True)
class Plan:
    """Waypoint plans of B rovers: waypoints (B, K, 2) m, the first ``count[i]`` rows of rover i
    valid (count (B,) int, 1 ≤ count ≤ K; rows beyond are ignored); ``speed`` (B,) m/s each rover's
    speed V (NaN, or ``speed`` None: the controller's ``speed_mps``)."""

    waypoints: np.ndarray
    count: np.ndarray
    speed: np.ndarray | None = None

    @classmethod
    def from_lists(cls, plans, speed=None) -> Plan:
        """A Plan from a list (one per rover) of sequences of (x, y) waypoints, and optionally
        their speeds (B,) m/s (NaN: the controller's)."""
        plans = [np.asarray(p, dtype=float).reshape(-1, 2) for p in plans]
        if not plans or any(len(p) == 0 for p in plans):
            raise ValueError("`plans` must hold at least one rover, each with at least one waypoint")
        k = max(len(p) for p in plans)
        wp = np.zeros((len(plans), k, 2))
        for i, p in enumerate(plans):
            wp[i, :len(p)] = p
            wp[i, len(p):] = p[-1]
        return cls(wp, np.array([len(p) for p in plans]), None if speed is None else np.asarray(speed, dtype=float))

    def rows(self, idx) -> Plan:
        """The plans of rovers ``idx`` (an index array)."""
        return Plan(self.waypoints[idx], self.count[idx], None if self.speed is None else self.speed[idx])

    def speeds(self, default: float) -> np.ndarray:
        """(B,) each rover's speed, ``default`` where the plan gives none."""
        if self.speed is None:
            return np.full(self.count.shape[0], float(default))
        return np.where(np.isnan(self.speed), float(default), self.speed)

    def __post_init__(self):
        wp = np.asarray(self.waypoints, dtype=float)
        if wp.ndim != 3 or wp.shape[2] != 2 or wp.shape[1] < 1:
            raise ValueError(f"Expected `waypoints` to have shape (B, K, 2), got {wp.shape}")
        count = np.asarray(self.count)
        if count.shape != wp.shape[:1] or not np.issubdtype(count.dtype, np.integer):
            raise ValueError(f"Expected `count` to be integers of shape ({wp.shape[0]},), got {count.shape}")
        if (count < 1).any() or (count > wp.shape[1]).any():
            raise ValueError(f"`count` must be within [1, {wp.shape[1]}]")
        if not np.isfinite(wp).all():
            raise ValueError("`waypoints` must be finite")
        if self.speed is not None:
            speed = np.asarray(self.speed, dtype=float)
            if speed.shape != wp.shape[:1]:
                raise ValueError(f"Expected `speed` to have shape ({wp.shape[0]},), got {speed.shape}")
            if ((speed <= 0) | np.isinf(speed)).any():
                raise ValueError("`speed` must be positive and finite (NaN: the controller's)")
            object.__setattr__(self, "speed", speed)
        object.__setattr__(self, "waypoints", wp)
        object.__setattr__(self, "count", count.astype(np.int64))


@dataclass(frozen=True)
class PlanState:
    """Progress along plans, each (B,)-leading: target (B,) index of the waypoint being approached;
    origin (B, 2) start of the current leg; done (B,) bool, the final waypoint reached."""

    target: np.ndarray
    origin: np.ndarray
    done: np.ndarray

    def target_point(self, plan: Plan) -> np.ndarray:
        """The current target waypoints, (B, 2)."""
        return plan.waypoints[np.arange(self.target.size), self.target]


def start_plan(plan: Plan, position) -> PlanState:
    """Plan state at the start: first leg from each rover's ``position`` (B, 2) to its first waypoint."""
    p = as_batch(position, "position", 2)
    if p.shape[0] != plan.waypoints.shape[0]:
        raise ValueError(f"`position` has {p.shape[0]} rows, the plan {plan.waypoints.shape[0]}")
    b = p.shape[0]
    return PlanState(np.zeros(b, dtype=np.int64), p.copy(), np.zeros(b, dtype=bool))


def advance_plan(plan: Plan, state: PlanState, position, *, acceptance_radius_m: float,
                 switch_on_passing: bool, passing_band_m: float = np.inf) -> PlanState:
    """Apply the switching rule (module doc) once for positions (B, 2); returns the new PlanState."""
    p = as_batch(position, "position", 2)
    target_pt = state.target_point(plan)
    leg = cross_track(p, state.origin, target_pt)
    dist = np.hypot(*(target_pt - p).T)
    switch = dist <= acceptance_radius_m
    origin = state.origin
    if switch_on_passing:
        passed = (leg.along_track >= leg.length) & ~switch & ~state.done
        aside = passed & (leg.length >= 1e-9) & (np.abs(leg.cross_track) > passing_band_m)
        switch |= passed & ~aside
        origin = np.where(aside[:, None], p, origin)            # not reached: the leg afresh from here
    switch &= ~state.done
    last = state.target >= plan.count - 1
    finished = switch & last
    moving_on = switch & ~last
    origin = np.where(switch[:, None], target_pt, origin)
    return replace(state, target=state.target + moving_on, origin=origin, done=state.done | finished)
