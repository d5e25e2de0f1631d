"""Recording a run: the header every run log starts with, and the simulator's recorder.

:func:`write_header` writes ``/run`` and ``/rover/plan`` from a scenario; the lockstep simulator
and the base station both call it, so a simulated and a live run describe themselves alike.
:class:`Recorder` is the simulator's side: it merges a window's control ticks into one message per
topic. The topics and fields are declared in :mod:`roverbed.runlog.schema`; the writer refuses
anything else.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..control import ControllerConfig
from ..onboard import OnboardOutput, controller_name
from ..runlog import RunLogWriter
from ..runlog.foxglove import FoxgloveRecorder
from ..runlog.schema import COMMAND, ESTIMATE, PLAN, PLANNER_UPDATE, RUN, TRUTH
from .scenario import Scenario

__all__ = ["Recorder", "write_header", "run_metadata", "r6", "plan_waypoints", "scenario_extent"]


def r6(a) -> np.ndarray:
    """Values rounded to 1e-6 of their unit (µm, µs, µrad): the log's resolution, and short JSON."""
    return np.round(np.asarray(a, dtype=float), 6)


def run_metadata(scenario: Scenario) -> dict[str, str]:
    """The MCAP metadata of a run of ``scenario``: its name and seed."""
    return {"scenario": scenario.name, "seed": str(scenario.seed)}


def write_header(w: RunLogWriter, scenario: Scenario, ids: np.ndarray, *, live: bool = False,
                 t0_epoch_s: float | None = None, fleet: str | None = None, footprint_radius_m=None) -> None:
    """Write ``/run`` (what ran, the resolved controller) and ``/rover/plan`` (every rover's
    waypoints, start, speed) of ``scenario`` at t = 0; ``live``, ``t0_epoch_s`` and ``fleet`` for a
    run recorded by the base station; ``footprint_radius_m`` (R,) the rovers' footprints, m, for
    the plan (None: not written — the metrics then take the P3-AT's)."""
    cfg = scenario.onboard_config()
    oc = cfg.controller
    if isinstance(oc, ControllerConfig):
        law = dict(law=oc.law, kv=oc.kv, tau_s=oc.tau_s, max_intercept_rad=oc.max_intercept_rad)
    else:  # a user's law: its name, none of the built-in law's gains
        law = dict(law=controller_name(cfg.control_law), kv=None, tau_s=None, max_intercept_rad=None)
    plan = scenario.plan()
    start = scenario.start_poses()
    r = len(ids)
    w.write(RUN, 0.0, name=scenario.name, description=scenario.description, scenario=scenario.text,
            seed=scenario.seed, mode=cfg.mode, duration_s=scenario.duration_s, sensor_rate_hz=scenario.sensor.rate_hz,
            loop_period_s=scenario.loop_period_s, **law, vehicle=scenario.vehicle_label,
            designed_for_width_m=scenario.controller.design_width_m, live=live, t0_epoch_s=t0_epoch_s, fleet=fleet)
    w.write(PLAN, 0.0, rover=ids, waypoints=plan.waypoints, count=plan.count, start_x=start[:, 0],
            start_y=start[:, 1], start_heading=start[:, 2], speed_mps=plan.speeds(scenario.controller.speed_mps),
            acceptance_radius_m=np.array([scenario.controller_of(i).acceptance_radius_m for i in range(r)]),
            **({} if footprint_radius_m is None else {"footprint_radius_m": r6(footprint_radius_m)}))


def plan_waypoints(scenario: Scenario) -> list[np.ndarray]:
    """Every rover's waypoints, (N, 2) each, in the scenario's order."""
    plan = scenario.plan()
    return [np.asarray(wp)[:int(c)] for wp, c in zip(plan.waypoints, plan.count)]


def scenario_extent(scenario: Scenario) -> tuple:
    """The floor the rovers' starts and waypoints span, 1 m around: ((x0, x1), (y0, y1)) m."""
    pts = np.concatenate([scenario.start_poses()[:, :2], *plan_waypoints(scenario)])
    return ((float(pts[:, 0].min()) - 1, float(pts[:, 0].max()) + 1),
            (float(pts[:, 1].min()) - 1, float(pts[:, 1].max()) + 1))


def _tick_fields(tick_t: np.ndarray, out: OnboardOutput) -> dict[str, np.ndarray]:
    """One control pass as ``/rover/estimate`` and ``/rover/command`` fields; the command's fields
    NaN for the rovers whose loop did not run. A command of two columns is the wheels' ``v, dv``;
    any other is written whole as ``command`` (``v``, ``dv`` NaN)."""
    ran = out.ran
    cmd = np.where(ran[:, None], out.command, np.nan)
    wheels = cmd.shape[1] == 2
    nan = np.full(ran.shape, np.nan)
    fields = {"time": tick_t, "x": out.position[:, 0], "y": out.position[:, 1], "vx": out.velocity[:, 0],
              "vy": out.velocity[:, 1], "heading": out.heading, "v": cmd[:, 0] if wheels else nan,
              "dv": cmd[:, 1] if wheels else nan, "heading_desired": out.heading_desired,
              "cross_track": out.cross_track, "target": np.where(ran, out.target, np.nan),
              "done": np.where(ran, out.done, np.nan)}
    if not wheels:
        fields["command"] = cmd
    return fields


class Recorder:
    """Writes a simulated run's topics; a no-op without a path. Tick outputs of one window are
    merged into one message per topic (a rover ticks at most once per window when its loop is no
    faster than its sensor; otherwise each pass is its own message). Values are rounded to 1e-6
    of their unit."""

    def __init__(self, path: str | Path | None, scenario: Scenario, ids: np.ndarray):
        self.w = None if path is None else RunLogWriter(path, metadata=run_metadata(scenario))
        self.ids = ids
        self.fox = None if self.w is None else FoxgloveRecorder(self.w, ids)  # the Foxglove view of the truth
        self.pending: list[tuple[np.ndarray, OnboardOutput]] = []
        self._t = 0.0

    def header(self, scenario: Scenario, footprint_radius_m=None) -> None:
        """``/run`` and ``/rover/plan`` (:func:`write_header`)."""
        if self.w is not None:
            write_header(self.w, scenario, self.ids, footprint_radius_m=footprint_radius_m)
            self.fox.header(scenario.room, plan_waypoints(scenario), footprint_radius_m,
                            extent=scenario_extent(scenario))

    def write(self, topic: str, t: float, **fields) -> None:
        """One message on a per-rover topic, for all the run's rovers."""
        if self.w is not None:
            self.w.write(topic, t, rover=self.ids, **fields)
            if topic in (TRUTH, TRUTH.name):
                self.fox.poses(t, fields["x"], fields["y"], fields["heading"])

    def event(self, topic, t: float, **fields) -> None:
        """One message on a topic that is not per rover (``/planner/update``, ``/planner/error``)."""
        if self.w is not None:
            self.w.write(topic, t, **fields)
            if topic in (PLANNER_UPDATE, PLANNER_UPDATE.name) and len(fields["waypoints"]):
                self.fox.plan(t, fields["rover"], fields["waypoints"])

    def tick(self, tick_t: np.ndarray, out: OnboardOutput) -> None:
        if self.w is None:
            return
        if self.pending and (self.pending[-1][1].ran & out.ran).any():
            self.end_window(self._t)
        self.pending.append((np.where(out.ran, tick_t, np.nan), out))

    def start_window(self, t: float) -> None:
        self._t = t

    def end_window(self, t: float) -> None:
        if self.w is None or not self.pending:
            return
        fields = _tick_fields(*self.pending[0])
        for tt, out in self.pending[1:]:
            more = _tick_fields(tt, out)
            fields = {k: np.where(out.ran, more[k], v) for k, v in fields.items()}
        self.pending = []
        f = {k: r6(v) for k, v in fields.items()}
        self.write(ESTIMATE.name, t, **{k: f[k] for k in ESTIMATE.names})
        self.write(COMMAND.name, t, **{k: f[k] for k in COMMAND.names if k in f})

    def flush(self) -> None:
        if self.w is not None:
            self.w.flush()

    def close(self) -> None:
        if self.w is not None:
            self.fox.close(self._t)
            self.w.close()
