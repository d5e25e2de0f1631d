"""The Testbed's lockstep-simulator backend: the mission in :class:`roverbed.sim.Simulation`.

``advance(t)`` simulates whole sensor periods until the run's time is at least ``t``, a planner
(given, or the mission's ``[planner]``) called at its fixed simulated times as in
:func:`roverbed.sim.simulate`; ``send`` re-plans a rover at once; ``close`` ends the log and
measures it (:func:`roverbed.experiments.run.measure_log`: the metrics.json of ``roverbed run``).
Deterministic: the same mission, seed, planner and sequence of calls give the same log and
metrics.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from .._output import Output
from .._validate import InputError
from ..planning import FleetView, Planner, PlanUpdate
from ..plugins import make_object
from ..sim.lockstep import Simulation
from ..sim.scenario import Scenario

__all__ = ["SimBackend"]


class SimBackend:
    """:class:`roverbed.testbed.Backend` on the lockstep simulator. ``out``: keep ``run.mcap``
    and ``metrics.json`` there (default: a temporary directory, removed at :meth:`close`);
    ``planner``: a :class:`roverbed.planning.Planner`, or its name ("module:Class",
    "file.py:Class"), run instead of the mission's. ``planner_error`` says what the planner did
    wrong (None: nothing); the metrics then carry it too."""

    def __init__(self, scenario: Scenario, *, out: str | Path | None = None, planner=None, **options):
        if options:
            raise InputError(f"Testbed: the sim backend takes no options besides out and planner, got "
                             f"{', '.join(sorted(options))}")
        if isinstance(planner, str):
            planner = make_object(planner, where="Testbed: planner", expect=Planner)
        elif planner is not None and not isinstance(planner, Planner):
            raise InputError(f"Testbed: planner must be a Planner or a 'module:Class' name, got "
                             f"{type(planner).__name__}")
        self._tmp = tempfile.TemporaryDirectory(prefix="roverbed-") if out is None else None
        self.dir = Path(self._tmp.name) if self._tmp is not None else Path(out)
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise InputError(f"Testbed: out {self.dir}: cannot create directory ({e.strerror})") from None
        self.scenario = scenario
        self.log_path = self.dir / "run.mcap"
        self.sim = Simulation(scenario, self.log_path, planner=planner)
        self.rovers = self.sim.ids.copy()
        self.max_speed_mps = self.sim.max_speed_mps
        self.metrics: dict | None = None

    @property
    def t(self) -> float:
        return self.sim.t

    @property
    def planner_error(self) -> str | None:
        return self.sim.planner_error

    def observe(self) -> FleetView:
        return self.sim.observe()

    def send(self, update: PlanUpdate) -> None:
        self.sim.replan(update)

    def advance(self, t: float) -> bool:
        """Simulate until ``t``; False once the duration is simulated, or every rover is finished
        (its plan done, no start time to wait for) or stopped."""
        self.sim.advance_to(t)
        if self.sim.over:
            return False
        return not all(m in ("finished", "stopped") for m in self.sim.modes())

    def close(self) -> dict:
        """End the log and return the run's metrics (also written to ``metrics.json`` with ``out``)."""
        if self.metrics is None:
            from ..experiments.run import measure_log

            self.sim.close()
            try:
                self.metrics = measure_log(self.scenario, self.log_path, self.sim.planner_error,
                                           self.sim.controller_error)
                Output(self.dir if self._tmp is None else None).add_metrics(self.metrics)
            finally:
                if self._tmp is not None:
                    self._tmp.cleanup()
        return self.metrics


