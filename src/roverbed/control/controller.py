"""One controller step for a batch of rovers: estimated pose + plan state → wheel commands.

This is the call the simulator and the onboard rover program make at every loop tick::

    out, plan_state = controller_step(config, plan, plan_state, position, heading)
    # out.speed, out.differential: (B,) wheel command (V, ΔV); out.command: (B, 2)

It applies the switching rule (:func:`~roverbed.control.guidance.advance_plan`), the guidance law
(proportional, eq. 2.24, or ground track, eq. 2.25–2.32 with a bounded intercept) and the heading
loop ``ΔV = K_v V wrap(θ_d − θ)`` (the PD of eq. 2.22 in cascade form, limited, no windup).
Rovers whose plan is done get ``V = ΔV = 0``.

The same law as a :class:`~roverbed.control.protocol.Controller` (what the onboard software
runs): :class:`WaypointController`, ``WaypointController(config).step(plan, plan_state,
estimate, None)``, memoryless, the compiled kernel its fast path.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..vehicles._base import as_batch
from ..vehicles.skid_steer import P3AT
from .guidance import Plan, PlanState, advance_plan, cross_track, ground_track_heading, proportional_heading
from ._kernel import controller_kernel
from .heading import design_pd, design_pd_discrete, heading_command
from .protocol import ControlStep, Estimate

__all__ = ["ControlOutput", "ControllerConfig", "WaypointController", "controller_step", "controller_step_reference"]

_LAWS = ("ground_track", "proportional")


@dataclass(frozen=True)
class ControllerConfig:
    """Guidance and heading-control settings shared by a batch of rovers.

    law : "ground_track" (eq. 2.32) or "proportional" (eq. 2.24).
    speed_mps : commanded V (thesis: 0.25 m/s, 2.3.1).
    kv : heading gain K_v (thesis: 4.8 for L = 0.6 m; 4.67 for L = 150/257 m, see :func:`design_pd`).
    tau_s : ground-track time constant τ = 1/α (thesis: 1.1–2.0 s; α = 0.5 gives 2 s).
    max_intercept_rad : bound on |θ_d − θ_ref| (default 45°).
    acceptance_radius_m : switch to the next waypoint within this distance (default 0.1 m).
    switch_on_passing : also switch when the along-track progress passes the waypoint; default
        (None): True for ground_track, False for proportional (whose algorithm has no leg).
    passing_band_m : a pass counts only within this distance of the leg's line (default inf:
        anywhere, the thesis's rule, which lets a rover that cannot make a turn go on without the
        waypoint). A rover passing its waypoint farther to the side has not reached it: its leg starts
        afresh from where it is. The missions set 0.5 m when the collision avoidance is on
        (:data:`roverbed.schema.mission.AVOIDANCE_PASSING_BAND_M`): a rover pushed off its way is
        otherwise done where it crosses the line through its goal, metres from it.
    max_wheel_speed_mps : each side's limit (0.7 m/s, 3.1.1).
    max_differential_mps : limit on |ΔV| (default: only the wheel limit).
    turn_radius_m : turn anticipation (ground track only; 0: off, the thesis's switch at the
        waypoint). Near a corner the rover follows the arc of this radius tangent to both legs —
        from the tangent point ``R tan(|Δψ|/2)`` before the waypoint to the one as far after it
        (shrunk to fit half of either leg), with the arc's curvature fed forward into the heading
        loop (``ΔV += V · width_m / R``); the ground-track law steers onto the arc. The waypoint
        switch (what the metrics measure the cross-track from) comes where the rover crosses the
        corner's bisector — the arc's middle — or passes the waypoint, whichever is first. The
        departure half needs the leg before, so the first waypoint's corner has its approach half
        only (after it the ground-track law takes the rover onto the leg).
    width_m : the effective width the feedforward assumes (default the identified 150/257 m).
    stop_decel_mps2 : brake to stand on the final waypoint: on the last leg ``V ≤ √(2 a s)`` with
        ``s`` the distance to go, at least a crawl of 0.02 m/s until it is passed; the distance
        reduced by what the wheels cover in ``stop_lead_s`` (solving ``V = √(2a(s − V·lead))``).
    stop_lead_s : how long a command takes to show in the wheels' speed: the P3-AT's latency plus
        its speed loop's time constant (0.1 s). (0: off — the rover runs at speed until it passes the waypoint
        and stops from there, as the thesis's did).
    """

    law: str = "ground_track"
    speed_mps: float = P3AT.nominal_speed_mps
    kv: float = 2.0 * P3AT.effective_width_m / P3AT.nominal_speed_mps
    tau_s: float = 2.0
    max_intercept_rad: float = np.pi / 4
    acceptance_radius_m: float = 0.1
    switch_on_passing: bool | None = None
    passing_band_m: float = np.inf
    max_wheel_speed_mps: float = P3AT.max_wheel_speed_mps
    max_differential_mps: float = np.inf
    turn_radius_m: float = 0.0
    width_m: float = P3AT.effective_width_m
    stop_decel_mps2: float = 0.0
    stop_lead_s: float = P3AT.latency_s + P3AT.speed_loop_time_s

    def __post_init__(self):
        if self.law not in _LAWS:
            raise ValueError(f"`law` must be one of {', '.join(_LAWS)}, got {self.law!r}")
        for name in ("speed_mps", "kv", "tau_s", "max_intercept_rad", "max_wheel_speed_mps", "max_differential_mps"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.floating)) and v > 0 and not np.isnan(v)):
                raise ValueError(f"`{name}` must be a positive number, got {v!r}")
        for name in ("turn_radius_m", "stop_decel_mps2", "stop_lead_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.floating)) and 0 <= v < np.inf):
                raise ValueError(f"`{name}` must be a non-negative number, got {v!r}")
        if not (isinstance(self.width_m, (int, float, np.floating)) and 0 < self.width_m < np.inf):
            raise ValueError(f"`width_m` must be a positive number, got {self.width_m!r}")
        if not (self.passing_band_m >= 0):
            raise ValueError(f"`passing_band_m` must be non-negative, got {self.passing_band_m!r}")
        if not (self.acceptance_radius_m >= 0):
            raise ValueError(f"`acceptance_radius_m` must be non-negative, got {self.acceptance_radius_m!r}")
        if self.max_intercept_rad > np.pi / 2:
            raise ValueError(f"`max_intercept_rad` must be at most π/2, got {self.max_intercept_rad!r}")
        if self.speed_mps > self.max_wheel_speed_mps:
            raise ValueError(f"`speed_mps` {self.speed_mps} exceeds `max_wheel_speed_mps` {self.max_wheel_speed_mps}")

    @property
    def passing(self) -> bool:
        """The switching rule in force (``switch_on_passing`` resolved)."""
        return self.law == "ground_track" if self.switch_on_passing is None else bool(self.switch_on_passing)

    @classmethod
    def designed(cls, width_m: float, *, speed_mps: float = P3AT.nominal_speed_mps, poles=(-1.0, -1.0),
                 loop_dt: float | None = None, **kwargs) -> ControllerConfig:
        """Gains by pole placement for a rover of effective width ``width_m`` (continuous design, or
        for the loop sampled every ``loop_dt`` s): ``kv = K_v``, ``tau_s = 1/α``."""
        g = (design_pd(poles, width_m, speed_mps) if loop_dt is None
             else design_pd_discrete(poles, width_m, speed_mps, loop_dt))
        kwargs.setdefault("width_m", width_m)
        return cls(speed_mps=speed_mps, kv=float(g.kv), tau_s=float(g.tau_s), **kwargs)


@dataclass(frozen=True)
class ControlOutput:
    """Commands and diagnostics, each (B,): speed V and differential ΔV (m/s), heading_desired θ_d
    (rad), cross_track d from the current leg (m, positive left; reported for both laws),
    saturated (bool, ΔV was limited)."""

    speed: np.ndarray
    differential: np.ndarray
    heading_desired: np.ndarray
    cross_track: np.ndarray
    saturated: np.ndarray

    @property
    def command(self) -> np.ndarray:
        """(B, 2): columns V, ΔV — the vehicle's command."""
        return np.stack([self.speed, self.differential], axis=-1)


def controller_step(config: ControllerConfig, plan: Plan, plan_state: PlanState, position, heading):
    """One loop tick for B rovers.

    position : (B, 2) estimated x, y (m); heading : (B,) estimated heading (rad; from the
    estimator's velocity, see :func:`~roverbed.control.guidance.heading_from_velocity`).
    Returns ``(ControlOutput, PlanState)``.
    """
    if not isinstance(config, ControllerConfig):
        raise TypeError(f"`config` must be a ControllerConfig, got {type(config).__name__}")
    p = as_batch(position, "position", 2)
    th = np.asarray(heading, dtype=float).reshape(-1)
    if th.shape[0] != p.shape[0]:
        raise ValueError(f"Expected `heading` to have shape ({p.shape[0]},), got {np.shape(heading)}")
    if not isinstance(plan, Plan) or not isinstance(plan_state, PlanState):
        raise TypeError("`plan` must be a Plan and `plan_state` a PlanState")
    if plan.waypoints.shape[0] != p.shape[0] or plan_state.target.shape[0] != p.shape[0]:
        raise ValueError(f"`plan` ({plan.waypoints.shape[0]}), `plan_state` ({plan_state.target.shape[0]}) and "
                         f"`position` ({p.shape[0]}) must hold the same number of rovers")
    v, dv, theta_d, d, sat, target, origin, done = controller_kernel(
        plan.waypoints, plan.count, np.asarray(plan_state.target, dtype=np.int64),
        np.ascontiguousarray(plan_state.origin, dtype=float), np.asarray(plan_state.done, dtype=np.bool_),
        np.ascontiguousarray(p), np.ascontiguousarray(th), config.law == "proportional", plan.speeds(config.speed_mps),
        float(config.kv), float(config.tau_s), float(config.max_intercept_rad), float(config.acceptance_radius_m),
        config.passing, float(config.passing_band_m), float(config.max_wheel_speed_mps),
        float(config.max_differential_mps),
        float(config.turn_radius_m), float(config.width_m), float(config.stop_decel_mps2), float(config.stop_lead_s))
    return ControlOutput(v, dv, theta_d, d, sat), PlanState(target, origin, done)


def controller_step_reference(config: ControllerConfig, plan: Plan, plan_state: PlanState, position, heading):
    """:func:`controller_step` composed from the public numpy functions (slower; the specification
    the compiled kernel is tested against) — without turn anticipation and the final stop's
    braking (``turn_radius_m``, ``stop_decel_mps2``), which the kernel alone has."""
    p = as_batch(position, "position", 2)
    th = np.asarray(heading, dtype=float).reshape(-1)
    state = advance_plan(plan, plan_state, p, acceptance_radius_m=config.acceptance_radius_m,
                         switch_on_passing=config.passing, passing_band_m=config.passing_band_m)
    target = state.target_point(plan)
    leg = cross_track(p, state.origin, target)
    speed = plan.speeds(config.speed_mps)
    if config.law == "ground_track":
        theta_d = ground_track_heading(leg.cross_track, leg.theta_ref, speed, config.tau_s,
                                       config.max_intercept_rad)
    else:
        theta_d = proportional_heading(p, target)
    v, dv, sat = heading_command(theta_d, th, speed, config.kv,
                                 max_wheel_speed=config.max_wheel_speed_mps,
                                 max_differential=config.max_differential_mps)
    v = np.where(state.done, 0.0, v)
    dv = np.where(state.done, 0.0, dv)
    return ControlOutput(v, dv, theta_d, leg.cross_track, sat & ~state.done), state


@dataclass(frozen=True)
class WaypointController:
    """The built-in law of ``config`` (ground-track or proportional guidance, the thesis's heading
    loop; :func:`controller_step`) as a :class:`~roverbed.control.protocol.Controller`: commands
    ``V, ΔV`` (``command_dim`` 2), no memory of its own (state None), each rover at its plan's
    speed (``plan.speeds(config.speed_mps)``). The estimate's position and heading are what it
    steers by; its velocity, time and altitude are not used."""

    config: ControllerConfig = ControllerConfig()
    command_dim: ClassVar[int] = 2

    def __post_init__(self):
        if not isinstance(self.config, ControllerConfig):
            raise TypeError(f"`config` must be a ControllerConfig, got {type(self.config).__name__}")

    def initial_state(self, count: int) -> None:
        """None: the law is memoryless."""
        return None

    def step(self, plan: Plan, plan_state: PlanState, estimate: Estimate, state=None) -> ControlStep:
        """One tick (:func:`controller_step` on the estimate's position and heading)."""
        out, plan_state = controller_step(self.config, plan, plan_state, estimate.position, estimate.heading)
        return ControlStep(out.command, plan_state, None, out.heading_desired, out.cross_track)
