"""One object for an experiment, in the lockstep simulator or on the live fleet.

::

    from roverbed import Testbed

    with Testbed("rendezvous_roverbed", "sim", out="out/mine") as tb:   # or "live"
        while tb.step():                       # one period: simulated, or waited for
            view = tb.observe()                # every rover: time stamp, estimate, mode, progress
            if view.t > 5 and view.plan_revision[0] == 0:
                tb.send(view.rovers[0], [(8.0, 5.0)])      # waypoints, a PlanUpdate or one (x, y)
    print(tb.metrics["fleet"])

``"sim"`` runs the mission in the lockstep simulator (:mod:`roverbed.sim`), deterministic for a
seed; ``"live"`` starts the live fleet on this machine — a router, the simulated room and the
rover programs as processes on loopback, as ``roverbed live`` does — and plays the base station
itself. Both record the run log and compute the metrics from it at :meth:`close`, as any run
does; with ``out`` they are kept there (``run.mcap``, ``metrics.json``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Protocol

import numpy as np

from .._validate import InputError
from ..planning import FleetView, PlanUpdate, check_updates

__all__ = ["Testbed", "Backend", "BACKENDS"]

BACKENDS = ("sim", "live")


class Backend(Protocol):
    """What :class:`Testbed` drives (:mod:`roverbed.testbed.sim`, :mod:`roverbed.testbed.live`):
    ``t`` the run's time (s since its start); ``observe()``; ``send(update)`` one checked update;
    ``advance(t)`` run (simulate, or wait) until the run's time ``t``, returning False once the run
    is over (its duration passed, or every rover finished or emergency-stopped);
    ``close()`` the metrics of the run, from its log; ``max_speed_mps`` the fastest speed a plan
    may ask for."""

    t: float
    rovers: np.ndarray
    max_speed_mps: float

    def observe(self) -> FleetView: ...

    def send(self, update: PlanUpdate) -> None: ...

    def advance(self, t: float) -> bool: ...

    def close(self) -> dict: ...


class Testbed:
    """The mission ``mission`` (a scenario file, a shipped scenario's name, or a
    :class:`roverbed.sim.Scenario`) on ``backend`` ("sim" or "live").

    period_s : what one :meth:`step` advances (default 0.1 s).
    out : keep the run log and metrics in this directory (default: a temporary one).
    seed, duration_s : override the mission's.
    planner : a :class:`roverbed.planning.Planner` run at the base as well (optional).
    options : the backend's own (live: ``lead_s``, ``per_process``, ``fleet``;
        :class:`roverbed.testbed.live.LiveBackend`: its time is negative during the lead).
    """

    def __init__(self, mission, backend: str = "sim", *, period_s: float = 0.1, out: str | Path | None = None,
                 seed: int | None = None, duration_s: float | None = None, planner=None, **options):
        if backend not in BACKENDS:
            raise InputError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        if not (isinstance(period_s, (int, float)) and math.isfinite(period_s) and 0.01 <= period_s <= 60):
            raise InputError(f"period_s must be within [0.01, 60] s, got {period_s!r}")
        from ..sim.scenario import Scenario, load_scenario

        scenario = mission if isinstance(mission, Scenario) else load_scenario(mission)
        if seed is not None:
            scenario = scenario.with_seed(seed)
        if duration_s is not None:
            from dataclasses import replace

            if not (math.isfinite(duration_s) and 0 < duration_s <= 1e6):
                raise InputError(f"duration_s must be within (0, 1e6] s, got {duration_s!r}")
            scenario = replace(scenario, duration_s=float(duration_s))
        self.scenario, self.backend_name, self.period_s = scenario, backend, float(period_s)
        if backend == "sim":
            from .sim import SimBackend

            self._b: Backend = SimBackend(scenario, out=out, planner=planner, **options)
        else:
            from .live import LiveBackend

            self._b = LiveBackend(scenario, out=out, planner=planner, **options)
        self.metrics: dict | None = None
        self._running = True

    @property
    def rovers(self) -> np.ndarray:
        """(R,) the rovers' ids, in the mission's order."""
        return self._b.rovers

    @property
    def t(self) -> float:
        """The run's time, s since its start (live: negative during the lead before it)."""
        return self._b.t

    def observe(self) -> FleetView:
        """Every rover as the base last heard it (:class:`roverbed.planning.FleetView`)."""
        return self._b.observe()

    def send(self, rover: int, plan, *, speed: float | None = None, start_time_s: float | None = None) -> None:
        """Give rover ``rover`` a new plan: a :class:`PlanUpdate`, waypoints (N, 2), or one set
        point (x, y); ``speed`` m/s and ``start_time_s`` (s of the run) for the latter two."""
        if isinstance(plan, PlanUpdate):
            update = plan
        else:
            wp = np.asarray(plan, dtype=float)
            update = PlanUpdate(rover, wp[None, :] if wp.ndim == 1 else wp, speed, start_time_s)
        try:
            (checked,) = check_updates([update], self._b.rovers, self._b.max_speed_mps)
        except Exception as e:
            raise InputError(f"send: {e}") from None
        self._b.send(checked)

    def step(self) -> bool:
        """Advance one period (simulated, or waited for live); False once the run is over."""
        if not self._running:
            return False
        self._running = self._b.advance(self.t + self.period_s)
        return self._running

    def close(self) -> dict:
        """End the run (if it is not over), write its log and return its metrics (also :attr:`metrics`)."""
        if self.metrics is None:
            self._running = False
            self.metrics = self._b.close()
        return self.metrics

    def __enter__(self) -> Testbed:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
