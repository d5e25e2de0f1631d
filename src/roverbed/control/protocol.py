"""The controller interface: what the onboard software asks of any control law.

At each control-loop tick the onboard software (:func:`roverbed.onboard.onboard_tick`) hands a
batch of B rovers' estimates to the rovers' controller and takes back their commands::

    step = controller.step(plan, plan_state, estimate, state)
    # step.command (B, command_dim), step.plan_state, step.state, step.heading_desired, step.cross_track

A controller is one object for the whole batch (the same law and settings for every rover of a
program); anything per rover lives in arrays. ``state`` is the controller's own memory
(``initial_state(B)``, ``None`` for a memoryless law, else an array whose first axis is the
rover), returned updated; the onboard software keeps it, selects rows of it for sub-batches,
and never looks inside. ``plan_state`` is the waypoint progress (:class:`PlanState`); a
controller that follows the plan's waypoints advances it, one that does not returns it as given.
The command's meaning is the vehicle's (:class:`roverbed.vehicles.Vehicle`: for the P3-AT
``V, ΔV`` in m/s); a rover whose plan is done must command the vehicle to stand still.

The built-in law (ground-track or proportional guidance with the thesis's heading loop, its
settings a :class:`~roverbed.control.controller.ControllerConfig`) implements this protocol as
:class:`~roverbed.control.controller.WaypointController`; a user's law is a class named in the
mission (``[controller] class = "laws.py:MyLaw"``, ``params = {...}`` its keyword arguments).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from .guidance import Plan, PlanState

__all__ = ["Estimate", "ControlStep", "Controller"]


@dataclass(frozen=True)
class Estimate:
    """What the onboard estimator knows of B rovers at a tick, each (B,)-leading: ``t`` the tick's
    time (s, the onboard clock), ``position`` (B, 2) m, ``velocity`` (B, 2) m/s, ``heading`` (B,)
    rad (from the velocity; held below the heading speed), ``altitude`` (B,) m the z of the newest
    fix (NaN: none, or a 2-D positioning source)."""

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    heading: np.ndarray
    altitude: np.ndarray


@dataclass(frozen=True)
class ControlStep:
    """A controller's answer for B rovers: ``command`` (B, command_dim) in force until the next
    tick; ``plan_state`` the waypoint progress after this tick; ``state`` the controller's memory
    (None when it has none); ``heading_desired`` (B,) rad and ``cross_track`` (B,) m (positive
    left of the leg) for the log, NaN where the law has no such notion."""

    command: np.ndarray
    plan_state: PlanState
    state: np.ndarray | None = None
    heading_desired: np.ndarray | None = None
    cross_track: np.ndarray | None = None


@runtime_checkable
class Controller(Protocol):
    """A control law for a batch of rovers (module doc). ``command_dim`` columns of command."""

    command_dim: int

    def initial_state(self, count: int) -> np.ndarray | None: ...

    def step(self, plan: Plan, plan_state: PlanState, estimate: Estimate, state) -> ControlStep: ...
