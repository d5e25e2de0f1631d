"""Guidance and heading control of skid-steer rovers (thesis 2.3.2–2.3.3). Pure numerics, batch first.

The loop-tick API (what the simulator and the rover program call)::

    from roverbed.control import ControllerConfig, Plan, start_plan, controller_step
    config = ControllerConfig.designed(150 / 257, loop_dt=0.05)     # ground track, poles at −1 rad/s
    plan = Plan.from_lists([[(2.0, 0.0), (2.0, 2.0)]])              # B rovers, waypoints (B, K, 2)
    plan_state = start_plan(plan, position)                         # position (B, 2)
    out, plan_state = controller_step(config, plan, plan_state, position, heading)
    out.command                                                     # (B, 2): V, ΔV in m/s

Conventions: SI units; heading counter-clockwise from +x; cross-track error positive LEFT of the
leg; ``ΔV = V_right − V_left`` (positive turns left). The ground-track law is
``θ_d = θ_ref − clip(d/(τV), ±θ_max)`` (eq. 2.31 with the sign for d positive left), the heading loop
``ΔV = K_v V wrap(θ_d − θ)``; together they are exactly the PD ``K_v (s + α)`` on the cross-track of
eq. 2.22 with ``τ = 1/α``.

Design and analysis: :func:`design_pd`, :func:`design_pd_discrete`, :func:`closed_loop_poles`,
:func:`discrete_closed_loop_poles`, :func:`root_locus`, :func:`step_response`,
:func:`initial_condition_response`, :func:`settling_time`. A closed loop on true state for
scenarios: :func:`run_closed_loop`.

The onboard software runs any control law of the :class:`Controller` protocol
(:mod:`roverbed.control.protocol`: ``step(plan, plan_state, estimate, state)`` →
:class:`ControlStep`); the law above is :class:`WaypointController` (``WaypointController(config)``).
"""

from .closed_loop import ClosedLoopRun, run_closed_loop
from .controller import ControlOutput, ControllerConfig, WaypointController, controller_step
from .guidance import (LegGeometry, Plan, PlanState, advance_plan, cross_track, ground_track_heading,
                       heading_from_velocity, proportional_heading, start_plan)
from .protocol import ControlStep, Controller, Estimate
from .heading import (PDGains, closed_loop_poles, design_pd, design_pd_discrete, discrete_closed_loop_poles,
                      heading_command, initial_condition_response, root_locus, settling_time, step_response)

__all__ = ["ClosedLoopRun", "ControlOutput", "ControlStep", "Controller", "ControllerConfig", "Estimate",
           "LegGeometry", "PDGains", "Plan", "PlanState",
           "advance_plan", "closed_loop_poles", "controller_step", "cross_track", "design_pd", "design_pd_discrete",
           "discrete_closed_loop_poles", "ground_track_heading", "heading_command", "heading_from_velocity",
           "initial_condition_response", "proportional_heading", "root_locus", "run_closed_loop", "settling_time",
           "start_plan", "step_response", "WaypointController"]
