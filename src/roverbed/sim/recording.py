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
from ..runlog.schema import COMMAND, ESTIMATE, FIX, PLAN, PLANNER_UPDATE, RUN, SENSOR, TOPICS, TRUTH, Topic
from .scenario import Scenario

__all__ = ["Recorder", "write_header", "run_metadata", "r6", "plan_waypoints", "scenario_extent"]


def r6(a) -> np.ndarray:
    """Values rounded to 1e-6 of their unit (µm, µs, µrad): the log's resolution, and short JSON."""
    return np.round(np.asarray(a, dtype=float), 6)


def run_metadata(scenario: Scenario) -> dict[str, str]:
    """The MCAP metadata of a run of ``scenario``: its name and seed."""
    return {"scenario": scenario.name, "seed": str(scenario.seed)}


def write_header(w: RunLogWriter, scenario: Scenario, ids: np.ndarray, *, live: bool = False,
                 t0_epoch_s: float | None = None, fleet: str | None = None, footprint_radius_m=None,
                 record_every: int = 1, plan=None, cfg=None, start=None) -> None:
    """Write ``/run`` (what ran, the resolved controller) and ``/rover/plan`` (every rover's
    waypoints, start, speed) of ``scenario`` at t = 0; ``live``, ``t0_epoch_s`` and ``fleet`` for a
    run recorded by the base station; ``footprint_radius_m`` (R,) the rovers' footprints, m, for
    the plan (None: not written — the metrics then take the P3-AT's); ``record_every`` the
    simulator's decimation (written when above 1); ``plan``, ``cfg`` and ``start`` the scenario's
    (:meth:`~roverbed.sim.scenario.Scenario.plan`, :meth:`~roverbed.sim.scenario.Scenario.onboard_config`,
    :meth:`~roverbed.sim.scenario.Scenario.start_poses`), when the caller has them already."""
    cfg = scenario.onboard_config() if cfg is None else cfg
    oc = cfg.controller
    if isinstance(oc, ControllerConfig):
        law = dict(law=oc.law, kv=oc.kv, tau_s=oc.tau_s, max_intercept_rad=oc.max_intercept_rad)
    else:  # a user's law: its name, none of the built-in law's gains
        law = dict(law=controller_name(cfg.control_law), kv=None, tau_s=None, max_intercept_rad=None)
    plan = scenario.plan() if plan is None else plan
    start = scenario.start_poses() if start is None else start
    r = len(ids)
    w.write(RUN, 0.0, name=scenario.name, description=scenario.description, scenario=scenario.text,
            seed=scenario.seed, mode=cfg.mode, duration_s=scenario.duration_s, sensor_rate_hz=scenario.sensor.rate_hz,
            loop_period_s=scenario.loop_period_s, **law, vehicle=scenario.vehicle_label,
            designed_for_width_m=scenario.controller.design_width_m, live=live, t0_epoch_s=t0_epoch_s, fleet=fleet,
            **({"record_every": int(record_every)} if record_every > 1 else {}))
    w.write(PLAN, 0.0, rover=ids, waypoints=plan.waypoints, count=plan.count, start_x=start[:, 0],
            start_y=start[:, 1], start_heading=start[:, 2], speed_mps=plan.speeds(scenario.controller.speed_mps),
            acceptance_radius_m=np.array([scenario.controller_of(i).acceptance_radius_m for i in range(r)]),
            **({} if footprint_radius_m is None else {"footprint_radius_m": r6(footprint_radius_m)}))


def plan_waypoints(scenario: Scenario, plan=None) -> list[np.ndarray]:
    """Every rover's waypoints, (N, 2) each, in the scenario's order (of ``plan``, the scenario's
    plan when the caller has it already)."""
    plan = scenario.plan() if plan is None else plan
    wp = np.asarray(plan.waypoints)
    return [wp[i, :c] for i, c in enumerate(np.asarray(plan.count).tolist())]


def scenario_extent(scenario: Scenario, waypoints=None, start=None) -> tuple:
    """The floor the rovers' starts and waypoints span, 1 m around: ((x0, x1), (y0, y1)) m
    (``waypoints``: :func:`plan_waypoints`, ``start`` the start poses, when the caller has them)."""
    start = scenario.start_poses() if start is None else start
    pts = np.concatenate([start[:, :2], *(plan_waypoints(scenario) if waypoints is None else waypoints)])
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
    faster than its sensor; otherwise each pass is its own message).

    The scenario's ``[record]`` table: ``encoding`` of the per-rover topics (protobuf: the values as
    computed; json: rounded to 1e-6 of their unit, :func:`r6`); ``compression`` of the log's
    chunks, and ``crc`` their CRC-32 (false: 0); ``every`` N: the per-rover topics are written in
    every N-th sensor window only (the first at t = 0), estimate and command then holding each
    rover's latest control pass since the last written window (time NaN: none); events
    (:meth:`event`) are written whenever they happen."""

    def __init__(self, path: str | Path | None, scenario: Scenario, ids: np.ndarray):
        rec = scenario.record
        self.w = None if path is None else RunLogWriter(path, metadata=run_metadata(scenario), encoding=rec.encoding,
                                                        compression=rec.compression, chunk_crc=rec.crc)
        self.ids = ids
        self.fox = None if self.w is None else FoxgloveRecorder(self.w, ids)  # the Foxglove view of the truth
        self._fields: dict[str, np.ndarray] | None = None  # the passes since the last message, merged
        self._last_ran: np.ndarray | None = None           # the rovers of the last pass
        self._t = 0.0
        self.every = int(rec.every)
        self._round = rec.encoding == "json"
        self._window = 0       # windows started so far
        self.recording = True  # this window's per-rover topics are written

    def header(self, scenario: Scenario, footprint_radius_m=None, plan=None, cfg=None, start=None) -> None:
        """``/run`` and ``/rover/plan`` (:func:`write_header`; ``plan``, ``cfg`` and ``start`` the
        scenario's, when the caller has them already)."""
        if self.w is not None:
            plan = scenario.plan() if plan is None else plan
            start = scenario.start_poses() if start is None else start
            write_header(self.w, scenario, self.ids, footprint_radius_m=footprint_radius_m, record_every=self.every,
                         plan=plan, cfg=cfg, start=start)
            wp = plan_waypoints(scenario, plan)
            self.fox.header(scenario.room, wp, footprint_radius_m, extent=scenario_extent(scenario, wp, start))

    def write(self, topic: str, t: float, **fields) -> None:
        """One message on a per-rover topic, for all the run's rovers (none in a window that is
        not recorded: ``every``); floats rounded to 1e-6 when the log is JSON (but the receiver's
        sweep angles on ``/rover/sensor``)."""
        if self.w is None or not self.recording:
            return
        tp = TOPICS[topic.name if isinstance(topic, Topic) else topic]
        if self._round and tp is not SENSOR:  # (the receiver's angles as they were sampled)
            fields = {k: r6(v) if tp.field(k).dtype == "float" else v for k, v in fields.items()}
        self.w.write(topic, t, rover=self.ids, **fields)
        if topic in (TRUTH, TRUTH.name):
            self.fox.poses(t, fields["x"], fields["y"], fields["heading"])

    @property
    def encodes_blocks(self) -> bool:
        """Windows' messages can be encoded in blocks (:meth:`encode_windows`): a protobuf log,
        every window recorded."""
        return self.w is not None and self.every == 1 and not self._round

    @property
    def in_blocks(self) -> bool:
        """Whole windows can be written in blocks (:meth:`write_windows`): a protobuf log, and no
        control pass waiting for its window's end (but those a decimated log merges)."""
        return self.w is not None and not self._round and (self._fields is None or self.every > 1)

    def recorded_windows(self, n: int) -> np.ndarray:
        """Which of the next ``n`` windows are recorded (``every``), as indices from the next one."""
        if self.every == 1:
            return np.arange(n)
        return np.flatnonzero((self._window + np.arange(n)) % self.every == 0)

    def pending_pass(self) -> dict | None:
        """The control passes merged since the last recorded window (:meth:`tick`; None: none)."""
        return self._fields

    def encode_windows(self, topic, w0: np.ndarray, fields: dict) -> np.ndarray:
        """W messages of a per-rover topic (:attr:`encodes_blocks`), encoded: ``w0`` (W,) the
        windows' starts, ``fields`` (W, R) each, in the topic's order; written by
        :meth:`write_encoded`."""
        tp = TOPICS[topic.name if isinstance(topic, Topic) else topic]
        return self.w.encode_block(tp, w0, rover=self.ids, **{k: fields[k] for k in tp.names if k in fields})

    def write_encoded(self, topic, t: float, data, fields_row: dict | None = None) -> None:
        """A message of :meth:`encode_windows` at ``t``, as :meth:`write` writes it (the truth's
        ``fields_row``, its x, y and heading, also to the Foxglove view)."""
        self.w.write_encoded(topic, t, data)
        if fields_row is not None:
            self.fox.poses(t, fields_row["x"], fields_row["y"], fields_row["heading"])

    def write_windows(self, w0: np.ndarray, truth: dict, fix: dict, passes: dict, between=None, kept=None,
                      pending=None) -> None:
        """W whole windows at once (:attr:`in_blocks`), as W rounds of :meth:`start_window`,
        :meth:`write` of the truth and the fix, :meth:`tick` and :meth:`end_window` write them —
        the same messages in the same order, each topic's encoded in one go: ``w0`` (W,) the
        windows' starts; ``kept`` (U,) the recorded ones (:meth:`recorded_windows`; None: all);
        ``truth``, ``fix`` their fields, (U, R) each; ``passes`` their control passes as
        :meth:`tick` merges them (:func:`_tick_fields`' fields, ``time`` NaN for a rover whose
        loop did not run), (U, R) each; ``pending`` the passes merged after the last recorded
        window (decimated: :meth:`pending_pass` from then on); ``between(j)`` called after window
        j's truth (the simulation's contacts; in every window)."""
        n = len(w0)
        kept = np.arange(n) if kept is None else np.asarray(kept)
        u, m = 0, kept.size
        if m:
            wk = w0[kept]
            truth_b = self.encode_windows(TRUTH, wk, truth)
            rest = [(tp, self.encode_windows(tp, wk, f)) for tp, f in ((FIX, fix), (ESTIMATE, passes),
                                                                        (COMMAND, passes))]
        times = w0.tolist()
        at = kept.tolist() + [-1]
        for j, t in enumerate(times):
            if at[u] == j:
                self.write_encoded(TRUTH, t, truth_b[u], {k: truth[k][u] for k in ("x", "y", "heading")})
                if between is not None:
                    between(j)
                for tp, data in rest:
                    self.w.write_encoded(tp, t, data[u])
                u += 1
            elif between is not None:
                between(j)
        if n:
            self._t = times[-1]
            self.recording = m > 0 and at[m - 1] == n - 1
        self._window += n
        self._fields, self._last_ran = pending, None

    def event(self, topic, t: float, **fields) -> None:
        """One message on a topic that is not per rover (``/planner/update``, ``/planner/error``)."""
        if self.w is not None:
            self.w.write(topic, t, **fields)
            if topic in (PLANNER_UPDATE, PLANNER_UPDATE.name) and len(fields["waypoints"]):
                self.fox.plan(t, fields["rover"], fields["waypoints"])

    def tick(self, tick_t: np.ndarray, out: OnboardOutput) -> None:
        """One control pass (``out.ran``: the rovers whose loop ran, at ``tick_t``), merged into
        the window's estimate and command (a rover that runs again in the window first ends the
        window's message; decimated: only each rover's latest pass is kept)."""
        if self.w is None:
            return
        if self.every == 1 and self._last_ran is not None and (self._last_ran & out.ran).any():
            self.end_window(self._t)
        more = _tick_fields(np.where(out.ran, tick_t, np.nan), out)
        if self._fields is None or out.ran.all():   # (every rover's pass replaces the merged ones)
            self._fields = more
        else:
            self._fields = {k: np.where(out.ran, more[k], v) for k, v in self._fields.items()}
        self._last_ran = out.ran

    def start_window(self, t: float) -> None:
        """A sensor window begins at ``t``: recorded if it is one of every ``every``."""
        self._t = t
        self.recording = self._window % self.every == 0
        self._window += 1

    def end_window(self, t: float) -> None:
        """The window's estimate and command, at ``t`` (if the window is recorded and any loop ran)."""
        if self.w is None or self._fields is None or not self.recording:
            return
        fields, self._fields, self._last_ran = self._fields, None, None
        self.write(ESTIMATE.name, t, **{k: fields[k] for k in ESTIMATE.names})
        self.write(COMMAND.name, t, **{k: fields[k] for k in COMMAND.names if k in fields})

    def flush(self) -> None:
        if self.w is not None:
            self.w.flush()

    def close(self) -> None:
        if self.w is not None:
            self.fox.close(self._t)
            self.w.close()
