"""The planner interface: a program at the base that re-plans the fleet while it runs.

The base station (thesis 3.1.2: "the interface to the waypoint planner") calls a planner every
``period_s`` seconds of the run with what the rovers last reported — the same in the lockstep
simulator (at simulated time, from the onboard estimates) and live (at wall time, from the
rovers' state messages) — and sends the plan updates it returns as plan messages::

    class MyPlanner:
        period_s = 0.5
        def update(self, view: FleetView) -> list[PlanUpdate]:
            ...

A rover given a new plan while driving keeps its estimate and drives the new waypoints from
where it is (the first leg starts at its estimated position). ``start(view)``, when a planner
defines it, is called once before the run begins (``view.t`` 0, every rover at its start pose);
its updates replace the mission's plans. A planner that raises, or returns what is not a list
of valid :class:`PlanUpdate`, is reported and the rovers are stopped; the run's log keeps what
happened (:func:`check_updates` says what is wrong with an answer).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from .schema.mission import MAX_WAYPOINTS

__all__ = ["FleetView", "PlanUpdate", "Planner", "PlannerError", "check_updates"]


@dataclass(frozen=True)
class FleetView:
    """The fleet as the base last heard it, R rovers in the mission's order.

    t : the run's time, s since its start; rovers (R,) ids; time (R,) s since the start of each
    rover's newest report (NaN: none yet); position (R, 2) m, velocity (R, 2) m/s, heading (R,)
    rad: the rovers' own estimates; mode (R,) str (:data:`roverbed.schema.messages.MODES`, or
    "unknown"); target (R,) index of the waypoint each drives to, n_waypoints (R,) of its plan,
    plan_revision (R,) how many updates the planner sent it (0: the mission's plan); waypoints:
    each rover's current plan, R arrays (N, 2)."""

    t: float
    rovers: np.ndarray
    time: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    heading: np.ndarray
    mode: tuple[str, ...]
    target: np.ndarray
    n_waypoints: np.ndarray
    plan_revision: np.ndarray
    waypoints: tuple[np.ndarray, ...]

    def index(self, rover: int) -> int:
        """The row of rover ``rover``."""
        hits = np.flatnonzero(self.rovers == rover)
        if hits.size == 0:
            raise KeyError(f"no rover {rover} in this fleet")
        return int(hits[0])


@dataclass(frozen=True)
class PlanUpdate:
    """A new plan for rover ``rover``: ``waypoints`` (N, 2) m driven in order from where it is, at
    ``speed`` m/s (None: the mission's controller speed), from ``start_time_s`` (s of the run;
    None: at once). ``waypoints`` None keeps the rover's plan and its progress along it — the leg
    it is on stays its leg — and changes only the speed (and the start time): a speed schedule."""

    rover: int
    waypoints: np.ndarray | None
    speed: float | None = None
    start_time_s: float | None = None


@runtime_checkable
class Planner(Protocol):
    """A planner (module doc): ``period_s`` how often it is called; ``update(view)`` the plan
    updates (a list, possibly empty)."""

    period_s: float

    def update(self, view: FleetView) -> list[PlanUpdate]: ...


class PlannerError(RuntimeError):
    """A planner raised, or answered something that is not a list of valid plan updates."""


def check_updates(answer, rovers, max_speed_mps: float) -> list[PlanUpdate]:
    """``answer`` (a planner's return value) checked: a list (None: nothing) of PlanUpdate for
    rovers of ``rovers``, finite waypoints (1 to MAX_WAYPOINTS, within ±1e4 m), speed in (0,
    ``max_speed_mps``], a finite non-negative start time. Raises PlannerError naming the fault;
    returns the updates with float arrays."""
    if answer is None:
        return []
    if not isinstance(answer, (list, tuple)):
        raise PlannerError(f"expected a list of PlanUpdate, got {type(answer).__name__}")
    known = {int(r) for r in rovers}
    out = []
    for k, u in enumerate(answer):
        if not isinstance(u, PlanUpdate):
            raise PlannerError(f"update [{k}]: expected a PlanUpdate, got {type(u).__name__}")
        if isinstance(u.rover, bool) or not isinstance(u.rover, (int, np.integer)) or int(u.rover) not in known:
            raise PlannerError(f"update [{k}]: no rover {u.rover!r} in this mission")
        if u.waypoints is None:
            wp = None
        else:
            try:
                wp = np.asarray(u.waypoints, dtype=float)
            except (TypeError, ValueError):
                raise PlannerError(f"update [{k}] (rover {u.rover}): waypoints are not numbers") from None
        if wp is None:
            pass
        elif wp.ndim != 2 or wp.shape[1] != 2 or not 1 <= wp.shape[0] <= MAX_WAYPOINTS:
            raise PlannerError(f"update [{k}] (rover {u.rover}): waypoints must have shape (N, 2), "
                               f"1 ≤ N ≤ {MAX_WAYPOINTS}, got {wp.shape}")
        if wp is not None and (not np.isfinite(wp).all() or np.abs(wp).max() > 1e4):
            raise PlannerError(f"update [{k}] (rover {u.rover}): waypoints must be finite and within ±1e4 m")
        if u.speed is not None and not (isinstance(u.speed, (int, float, np.floating)) and not isinstance(u.speed, bool)
                                        and 0 < u.speed <= max_speed_mps):
            raise PlannerError(f"update [{k}] (rover {u.rover}): speed must be in (0, {max_speed_mps:g}] m/s, "
                               f"got {u.speed!r}")
        if u.start_time_s is not None and not (isinstance(u.start_time_s, (int, float, np.floating))
                                               and not isinstance(u.start_time_s, bool)
                                               and math.isfinite(u.start_time_s) and u.start_time_s >= 0):
            raise PlannerError(f"update [{k}] (rover {u.rover}): start_time_s must be a finite time ≥ 0, "
                               f"got {u.start_time_s!r}")
        out.append(PlanUpdate(int(u.rover), wp, None if u.speed is None else float(u.speed),
                              None if u.start_time_s is None else float(u.start_time_s)))
    return out
