"""The lockstep simulator: rovers, receivers, onboard software and the clock in one process.

Time advances in windows of one sensor period ``T = 1/rate``. In window k every rover's receiver
takes one sample at its own phase, ``s_i = kT + φ_i``; its control loop ticks at its own times —
in thesis mode the clock-regulated 5 Hz loop with the operating-system jitter model
(:func:`roverbed.sim.scheduling.loop_tick_times`, each rover its own start and delays), in
time-stamped mode once per fix, right after it. Within a window each rover's events are handled
in time order: ticks before its sample, the sample (true pose → sweep angles → fix → the onboard
estimator), ticks after it. Every step is a batch operation over all rovers, with masks for the
rovers an event concerns; no loop runs over rovers.

What the room does — sample, fix, move — is the world stage (:class:`roverbed.sim.stage.Stage`),
the same one the live fleet's simulated room runs. Its sensor is the scenario's ``[sensor] model``:
the full receiver and solver (default), or for large fleets the ``"gaussian"`` model — the true
position plus the full model's linearised fix error there, from a map over the floor
(:mod:`roverbed.igps.fixmap`). The vehicle is integrated exactly between
events: between two events a rover's wheel command is constant, so the stage moves its pose with
the command held (``Vehicle.move``: for the P3-AT a circular arc). The vehicle's hidden state (the
speed loop's wheel errors) takes one exact step per window (``Vehicle.evolve``), so those errors
are piecewise constant over a sensor period (their correlation time is 0.5 s). Any implementation
of the :class:`roverbed.vehicles.Vehicle` protocol can stand in for the scenario's (``vehicle=``).

Stepping (:class:`Simulation`): :func:`simulate` runs the whole duration; a :class:`Simulation`
runs it window by window (:meth:`~Simulation.step_window`, :meth:`~Simulation.advance_to`), shows
the fleet as the base would hear it between windows (:meth:`~Simulation.observe`, a
:class:`roverbed.planning.FleetView`) and takes new plans at once (:meth:`~Simulation.replan`).
A planner (the scenario's ``[planner]``, or one given) is called at fixed simulated times:
``start(view)`` before the first window, ``update(view)`` at the first window boundary at or
after each multiple of its period; its answers pass :func:`roverbed.planning.check_updates`. A
planner that raises or answers garbage is recorded on ``/planner/error`` and every rover is
stopped where it is (command zero from then on); the run goes on being simulated and recorded.

Collision avoidance (the scenario's ``[avoidance]``; on by default for more than one rover, for
rovers driven by wheel commands): each rover's onboard step filters its command
(:func:`roverbed.onboard.onboard_avoid`) against its neighbours' states *as they broadcast them* —
each rover's estimate (position, velocity) at its last control tick, when it would publish its
state, and the age of that state at the filtering rover's tick — never the truth. Before its first
tick a rover is known at its start pose, standing, as of t = 0. With avoidance off nothing of it
runs: the run is the one it was before avoidance existed.

Two paths, one computation: for the built-in models (the built-in control law, a
:class:`~roverbed.vehicles.SkidSteer` vehicle, ideal or actuated, either estimator mode) with
avoidance off, the windows run compiled (:mod:`roverbed.sim._compiled`: numba kernels that
simulate many windows per call, large fleets split over the cores) — recorded too: the kernel
keeps what a block of windows' messages hold (each control tick in its slot, so a thesis-mode
window's passes are split into messages as the reference splits them) and they are written after
it, as the reference writes them (:meth:`Simulation._write_windows`; in time-stamped mode each
topic's block encoded at once, decimated or not, :meth:`Simulation._write_block`); everything
else — a plugin's controller or vehicle, avoidance, recorded sweep angles, walls, a rover held for
its start time — runs on the readable reference path described above,
automatically (the reason in :attr:`Simulation.compiled_reason`). ``compiled=False`` forces the
reference. The two agree window by window (tests hold them, and their logs, equal to 1e-9; they
are equal to the bit in the runs tested but for the logged estimated heading, an ulp apart:
numpy's arctan2 against libm's) and draw the same random numbers.

Determinism: the seed spawns independent streams for the receivers, the vehicles, the scheduler
and the sensor phases (``numpy.random.SeedSequence(seed).spawn``); nothing reads the wall clock,
so a seed reproduces a run, and its log, byte for byte — also when it is stepped in chunks, and
with a planner (called at simulated times only).

Recording (:class:`roverbed.sim.recording.Recorder`, topics as declared in
:mod:`roverbed.runlog.schema`): one message per window on ``/rover/truth``, ``/rover/fix``,
``/rover/estimate`` and ``/rover/command``, each with all rovers and a per-rover ``time`` field
(NaN for a rover without an event in that window; the truth's ``z`` for a vehicle that leaves the
floor); ``/run`` and ``/rover/plan`` once (the plan with the vehicles' footprints); one
``/planner/update`` per new plan and ``/planner/error`` for a planner's fault; ``/rover/contact``
when two rovers' footprints come to overlap and when they part, judged at each window's start
from the true poses interpolated between the samples either side of it (as
:func:`roverbed.analysis.metrics.separation_metrics` reads the truth back;
:class:`roverbed.avoidance.ContactTracker`). The per-rover topics are protobuf columns of the
values as computed (fix covariances in mm²), or JSON rounded to 1e-6 of their unit (µm, µs, µrad)
with the scenario's ``[record] encoding = "json"``; ``[record] every = N`` writes them in every
N-th window only (the Recorder's doc). The log is flushed every simulated second.
"""

from __future__ import annotations

import logging
import math
import time as _time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .._validate import InputError
from ..avoidance.contacts import ContactTracker, contact_records, positions_between, positions_between_many
from ..control import Plan, PlanState
from ..avoidance import Neighbours
from ..onboard import (ControllerError, OnboardAvoidance, OnboardOutput, onboard_avoid, onboard_new, onboard_receive,
                       onboard_replan, onboard_tick, target_waypoints)
from ..planning import FleetView, Planner, PlannerError, PlanUpdate, check_updates
from ..runlog.schema import CONTACT, FIX, ONBOARD_ERROR, PLANNER_ERROR, PLANNER_UPDATE, TRUTH
from ..vehicles import P3AT, SkidSteer, Vehicle, footprint_of
from .recording import Recorder
from .recording import r6 as _r6
from .scenario import Scenario
from .scheduling import loop_tick_times
from .stage import Stage
from ._compiled import CompiledPeriod, record_block, record_buffers, tick_slots, unsupported

__all__ = ["SimResult", "Simulation", "simulate"]

log = logging.getLogger(__name__)

_TICK_FIELDS = ("time", "x", "y", "vx", "vy", "heading", "v", "dv", "heading_desired", "cross_track", "target", "done")
# a recorded tick's values on the compiled path (roverbed.sim._compiled.record_buffers), as /rover/estimate
# and /rover/command name them


@dataclass(frozen=True)
class SimResult:
    """Outcome of :func:`simulate`. ``final_pose`` (R, 3) true x, y, heading at the end;
    ``arrival_time_s`` (R,) first tick with the plan done — after a re-plan, with the newest plan
    done (NaN: never); ``sim_time_s`` simulated time, ``wall_time_s`` its cost,
    ``real_time_factor`` their ratio; ``log_path`` the run log (None when not recorded);
    ``windows`` sensor periods simulated; ``planner_error`` what the planner did wrong (None: it
    did not, or there was none); ``controller_error`` what the rovers' control law did wrong
    (:class:`roverbed.onboard.ControllerError`; from then on every rover stood still)."""

    final_pose: np.ndarray
    arrival_time_s: np.ndarray
    sim_time_s: float
    wall_time_s: float
    real_time_factor: float
    log_path: Path | None
    windows: int
    planner_error: str | None = None
    controller_error: str | None = None


class Simulation:
    """A lockstep simulation of ``scenario``, advanced window by window (module doc).

    ``log_path`` records it (an .mcap file); ``vehicle`` replaces the scenario's vehicle model
    (as in :func:`simulate`); ``planner`` a :class:`roverbed.planning.Planner` to run (default:
    the scenario's ``[planner]``, if any); ``compiled`` False runs every window on the reference
    path (module doc; by default the compiled path runs where it can: :attr:`compiled`,
    :attr:`compiled_reason`). Between windows: :attr:`t` the simulated time, :meth:`observe`,
    :meth:`replan`. :meth:`close` ends the recording (also as a context manager); :meth:`result`
    the outcome so far.
    """

    def __init__(self, scenario: Scenario, log_path: str | Path | None = None, *, vehicle: Vehicle | None = None,
                 planner: Planner | None = None, compiled: bool = True):
        if not isinstance(scenario, Scenario):
            raise TypeError(f"`scenario` must be a Scenario, got {type(scenario).__name__}")
        wall0 = _time.perf_counter()
        self.scenario = scenario
        if planner is None:
            planner = scenario.make_planner()
            name = None if planner is None else scenario.planner.cls
            period = None if planner is None else scenario.planner.period_s
        else:
            name, period = type(planner).__qualname__, None
        if planner is not None:
            period = _planner_period(planner, period, name)
        self._planner, self.planner_name, self._planner_period = planner, name, period
        rx_ss, veh_ss, sched_ss, phase_ss = np.random.SeedSequence(scenario.seed).spawn(4)
        r = len(scenario.rovers)
        self._ar = np.arange(r)
        self.ids = np.array([ro.id for ro in scenario.rovers], dtype=np.int64)
        self._row = {int(rid): i for i, rid in enumerate(self.ids)}
        sens = scenario.sensor
        self.period = 1.0 / sens.rate_hz
        drawn = np.random.default_rng(phase_ss).uniform(0.0, self.period, r)
        given = np.array([np.nan if ro.sensor_phase_s is None else ro.sensor_phase_s for ro in scenario.rovers])
        self._phase = np.where(np.isnan(given), drawn, given)
        start = self._start = scenario.start_poses()
        veh = scenario.make_vehicle() if vehicle is None else vehicle
        self.stage = Stage(scenario.room, sens.receiver_config(), veh, start, height_m=sens.height_m,
                           receiver_rng=np.random.default_rng(rx_ss), vehicle_rng=np.random.default_rng(veh_ss),
                           sensor_model=sens.model)
        self.max_speed_mps = float(self.stage.vehicle.limits.max_wheel_speed_mps)
        self.cfg = scenario.onboard_config()
        self.plan = scenario.plan()
        self.ob = onboard_new(self.cfg, self.plan, start)
        self._thesis = self.cfg.mode == "thesis"
        duration = scenario.duration_s
        self.n_windows = max(1, int(math.ceil(duration * sens.rate_hz - 1e-9)))
        if self._thesis:
            lp = scenario.estimator.loop_period_s
            sched_rng = np.random.default_rng(sched_ss)
            t0 = sched_rng.uniform(0.0, lp, r)
            ticks = loop_tick_times(scenario.estimator.schedule(), sched_rng, r, int(duration / lp) + 3, t0)
            self._ticks = np.concatenate([ticks, np.full((r, 1), np.inf)], axis=1)  # sentinel: no more ticks
            self._next_tick = np.zeros(r, dtype=np.int64)
        self._t_cur = np.zeros(r)
        self._last_s = np.full(r, np.nan)      # time-stamped mode: the last tick (right after the last fix)
        self.arrival = np.full(r, np.nan)
        self.revision = np.zeros(r, dtype=np.int64)
        self._hold_until = np.full(r, -np.inf)  # a rover waits for its plan's start time (inf: stopped)
        self._holding = False
        self.planner_error: str | None = None
        self.controller_error: str | None = None
        self._views: list | None = None     # observe()'s plans, kept until a rover is re-planned
        self._everything = np.ones(r, dtype=bool)
        self._flush_every = max(1, int(round(sens.rate_hz)))
        self.k = 0
        self.log_path = None if log_path is None else Path(log_path)
        self.rec = Recorder(log_path, scenario, self.ids)
        self._closed = False
        self.footprint_radius_m = footprint_of(self.stage.vehicle, self.stage.state)
        self._contacts = ContactTracker(self.footprint_radius_m) if r > 1 and self.rec.w is not None else None
        # each rover's last true sample (time, position) and the contacts' positions between samples
        self._truth_prev = (np.zeros(r), self.stage.state[:, 0:2].copy(), np.empty((r, 2)))
        self.avoidance = self._avoidance_setup(scenario)
        if self.avoidance is not None:   # what each rover last broadcast: position, velocity, its time
            self._bc_pos, self._bc_vel, self._bc_t = start[:, 0:2].copy(), np.zeros((r, 2)), np.zeros(r)
            self._bc_done = np.zeros(r, dtype=bool)
            av = scenario.avoidance   # injected network faults: a delay, lost updates (own stream)
            self._bc_delay, self._bc_drop = float(av.extra_delay_s), float(av.drop_ratio)
            self._bc_rng = np.random.default_rng(np.random.SeedSequence((scenario.seed, 0xA401D)))
            self._bc_history = []      # (time, pos, vel, t, done) as broadcast, for the delay
            self._tick_t = np.full(r, np.nan)   # each rover's last tick (NaN: none yet)
        reason = "compiled=False" if not compiled else unsupported(self)
        self._kernel = None if reason is not None else CompiledPeriod(self)
        self._rec_bufs = None   # a recorded run's blocks of windows on the compiled path (_run_compiled)
        self.compiled_reason: str | None = reason
        try:
            self.rec.header(scenario, self.footprint_radius_m, self.plan, self.cfg, self._start)
            st = self.stage.state
            self.rec.write("/rover/truth", 0.0, time=np.zeros(r), x=st[:, 0], y=st[:, 1], heading=st[:, 2],
                           **_altitude(self.stage))
            self._wall = _time.perf_counter() - wall0
            self._next_call = 1
            if self._planner is not None and callable(getattr(self._planner, "start", None)):
                self._call_planner(self._planner.start, "start")
        except BaseException:
            self.close()
            raise

    # -- time ----------------------------------------------------------------------------------

    @property
    def t(self) -> float:
        """The simulated time: the start of the next window, s."""
        return self.k * self.period

    @property
    def over(self) -> bool:
        """The scenario's duration is simulated."""
        return self.k >= self.n_windows

    @property
    def compiled(self) -> bool:
        """The windows run on the compiled path (:mod:`roverbed.sim._compiled`); False: on the
        reference path, for the reason in :attr:`compiled_reason`."""
        return self._kernel is not None

    def advance_to(self, t: float) -> float:
        """Simulate whole windows until the simulated time is at least ``t`` (or the duration is
        simulated); returns the simulated time. On the compiled path, up to the next planner call
        in one call."""
        k1 = self._window_at(t)
        while self.k < k1:
            if self._compiled_now():
                self._run_compiled(min(k1, self._next_planner_window()))
            else:
                self.step_window()
        return self.t

    def _window_at(self, t: float) -> int:
        """The first window that starts at or after ``t`` (the number of windows, past the end)."""
        n = self.n_windows
        if not n * self.period >= t - 1e-9:
            return n
        k1 = min(n, max(self.k, int(math.ceil((t - 1e-9) / self.period))))
        while k1 > self.k and (k1 - 1) * self.period >= t - 1e-9:
            k1 -= 1
        while k1 < n and k1 * self.period < t - 1e-9:
            k1 += 1
        return k1

    def _planner_due(self) -> bool:
        return self._planner is not None and self.planner_error is None and \
            self.k * self.period >= self._next_call * self._planner_period - 1e-9

    def _next_planner_window(self) -> int:
        """The window before which the planner is called next (the number of windows: never)."""
        if self._planner is None or self.planner_error is not None:
            return self.n_windows
        return max(self.k + 1, self._window_at(self._next_call * self._planner_period))

    def _compiled_now(self) -> bool:
        """The next window runs compiled: the path is compiled, no rover is held, the control law
        has not failed and the planner is not to be called first."""
        return self._kernel is not None and not self._holding and self.controller_error is None \
            and not self._planner_due()

    def _run_compiled(self, k1: int) -> None:
        c0 = _time.perf_counter()
        if self.rec.w is None:
            self._kernel.run(self, k1)
            self.k = k1
        else:   # in blocks within a flush interval, each written as step_window records its windows
            fe, r = self._flush_every, len(self.ids)
            if self._rec_bufs is None:
                slots = tick_slots(self._ticks, self.period) if self._thesis else 1
                self._rec_bufs = record_buffers(record_block(r, fe, slots), r, slots)
            block = self._rec_bufs[0].shape[0]
            while self.k < k1:
                k0 = self.k
                kb = min(k1, k0 + block, (k0 // fe + 1) * fe)
                self._kernel.run(self, kb, self._rec_bufs)
                self.k = kb
                if self.rec.in_blocks and not self._thesis:
                    self._write_block(k0, kb, self._rec_bufs)
                else:
                    self._write_windows(k0, kb, self._rec_bufs)
                if kb % fe == 0:
                    self.rec.flush()
        self._wall += _time.perf_counter() - c0

    def _block_fields(self, k0: int, k1: int, bufs):
        """Windows ``k0 .. k1``'s starts (W,) and their ``/rover/truth`` and ``/rover/fix`` fields,
        (W, R) each, from their rows of ``bufs`` (:func:`roverbed.sim._compiled.record_buffers`)."""
        n = k1 - k0
        truth, fix, status = (b[:n] for b in bufs[:3])
        w0 = np.arange(k0, k1) * self.period
        s = w0[:, None] + self._phase
        fc = fix[:, :, 3:6] * 1e6
        return w0, dict(time=s, x=truth[:, :, 0], y=truth[:, :, 1], heading=truth[:, :, 2]), \
            dict(time=s, x=fix[:, :, 0], y=fix[:, :, 1], z=fix[:, :, 2], status=status, cov_xx_mm2=fc[:, :, 0],
                 cov_xy_mm2=fc[:, :, 1], cov_yy_mm2=fc[:, :, 2])

    def _write_block(self, k0: int, k1: int, bufs) -> None:
        """The messages of windows ``k0 .. k1`` simulated on the compiled path in time-stamped mode
        (their rows of ``bufs``, :func:`roverbed.sim._compiled.record_buffers`: one tick a window,
        right after the fix), each topic's encoded at once (:meth:`Recorder.write_windows`): those
        :meth:`_write_windows` writes window by window. Decimated (``[record] every``), the
        recorded windows' only, each rover's pass the latest since the last recorded window
        (:meth:`Recorder.tick`'s merge, done for the block at once); the contacts of every window."""
        w0, truth, fix = self._block_fields(k0, k1, bufs)
        n = k1 - k0
        v, ok = bufs[3][:n, :, 1, 0], bufs[4][:n, :, 1, 0]
        rec = self.rec
        kept = rec.recorded_windows(n)      # the block's recorded windows (all of them: every = 1)
        if rec.every == 1 and ok.all():   # every rover's loop ran in every window: its values as they are
            passes, pending = {name: v[:, :, c] for c, name in enumerate(_TICK_FIELDS)}, None
        else:
            passes, pending = _merged_passes(v, ok, kept, rec.pending_pass())
        events = None if self._contacts is None else self._block_contacts(w0, truth["time"], bufs[0][:n, :, 0:2])
        if kept.size < n:
            truth = {k: f[kept] for k, f in truth.items()}
            fix = {k: f[kept] for k, f in fix.items()}

        def contacts(j):   # the block's contacts, found at once, written in their windows
            self._write_contacts(w0[j], events[j])

        rec.write_windows(w0, truth, fix, passes, None if events is None else contacts, kept, pending)

    def _write_windows(self, k0: int, k1: int, bufs) -> None:
        """The messages of windows ``k0 .. k1`` simulated on the compiled path (their rows of
        ``bufs``, :func:`roverbed.sim._compiled.record_buffers`), window by window as
        :meth:`step_window` writes them on the reference path: the control passes before the
        sample (thesis mode), the truth and the fix (encoded for all the windows at once where the
        log allows), the passes after it. The p-th pass of a call holds each rover's p-th tick in
        it (as :meth:`_thesis_ticks` runs them)."""
        rec, n = self.rec, k1 - k0
        _, _, _, slots, ran, count = bufs
        if count[:n].max(initial=0) > slots.shape[3]:
            raise RuntimeError("a rover ticked more often in a sensor period than its schedule allows")
        w0s, truth, fix = self._block_fields(k0, k1, bufs)
        pre = (rec.encode_windows(TRUTH, w0s, truth), rec.encode_windows(FIX, w0s, fix)) if rec.encodes_blocks \
            else None
        events = None if self._contacts is None else self._block_contacts(w0s, truth["time"], bufs[0][:n, :, 0:2])
        for j, w0 in enumerate(w0s.tolist()):
            rec.start_window(w0)
            for call in (0, 1):
                if call == 1:
                    if pre is not None:
                        rec.write_encoded(TRUTH, w0, pre[0][j], {k: truth[k][j] for k in ("x", "y", "heading")})
                    else:
                        rec.write(TRUTH, w0, **{k: f[j] for k, f in truth.items()})
                    if events is not None:
                        self._write_contacts(w0, events[j])
                    if pre is not None:
                        rec.write_encoded(FIX, w0, pre[1][j])
                    else:
                        rec.write(FIX, w0, **{k: f[j] for k, f in fix.items()})
                ticks = count[j, :, call]
                for p in range(int(ticks.max(initial=0))):
                    ok = ran[j, :, call, p] & (ticks > p)
                    v = slots[j, :, call, p]
                    nan = np.where(ok, 0.0, np.nan)
                    col = nan[:, None]
                    rec.tick(v[:, 0], OnboardOutput(ran=ok, command=v[:, 6:8] + col, position=v[:, 1:3] + col,
                                                    velocity=v[:, 3:5] + col, heading=v[:, 5] + nan,
                                                    heading_desired=v[:, 8] + nan, cross_track=v[:, 9] + nan,
                                                    target=v[:, 10], done=v[:, 11]))
            rec.end_window(w0)

    def step_window(self) -> bool:
        """Simulate one sensor period (module doc); False (and nothing done) once the duration is
        simulated. The planner, if its time has come, is called first."""
        k = self.k
        if k >= self.n_windows:
            return False
        c0 = _time.perf_counter()
        period = self.period
        w0 = k * period
        if self._planner_due():
            self._next_call = int((w0 + 1e-9) // self._planner_period) + 1
            self._call_planner(self._planner.update, "update")
        if self._holding and not (self._hold_until > w0).any():
            self._holding = False
        if self._compiled_now():
            self._wall += _time.perf_counter() - c0
            self._run_compiled(k + 1)
            return True
        rec, stage, thesis = self.rec, self.stage, self._thesis
        s = w0 + self._phase
        rec.start_window(w0)
        if thesis:
            self._thesis_ticks(s)
        self._advance(self._everything, s)
        meas, fix = stage.sample()
        state = stage.state
        self.ob = onboard_receive(self.cfg, self.ob, s, fix.position, fix.covariance, fix.ok)
        if rec.w is not None:
            rec.write("/rover/truth", w0, time=s, x=state[:, 0], y=state[:, 1], heading=state[:, 2],
                      **_altitude(stage))
            if self._contacts is not None:
                self._record_contacts(w0, s, state[:, 0:2])
            fp, fc = fix.position, fix.covariance * 1e6
            rec.write("/rover/fix", w0, time=s, x=fp[:, 0], y=fp[:, 1], z=fp[:, 2], status=fix.status,
                      cov_xx_mm2=fc[:, 0, 0], cov_xy_mm2=fc[:, 0, 1], cov_yy_mm2=fc[:, 1, 1])
        if self.scenario.record_sensor:
            rec.write("/rover/sensor", w0, time=s, sweep=meas.sweep)
        if thesis:
            self._thesis_ticks(w0 + period)
        else:
            self._tick(self._everything, s)
            self._last_s = s
        rec.end_window(w0)
        stage.evolve(self.ob.command, period)
        self.k = k = k + 1
        if k % self._flush_every == 0:
            rec.flush()
        self._wall += _time.perf_counter() - c0
        return True

    def _record_contacts(self, w0: float, s, xy) -> None:
        """``/rover/contact`` events at ``w0``: the true positions there, interpolated between each
        rover's last sample and this one (``s``, ``xy``)."""
        self._write_contacts(w0, self._contact_events(w0, s, xy))

    def _contact_events(self, w0: float, s, xy):
        """The contacts begun and ended at ``w0`` (:meth:`_record_contacts`)."""
        s_prev, xy_prev, at = self._truth_prev
        positions_between(float(w0), s_prev, xy_prev, np.ascontiguousarray(s, dtype=float),
                          np.ascontiguousarray(xy, dtype=float), at)
        return self._contacts.update(at)

    def _block_contacts(self, w0, s, xy) -> list:
        """:meth:`_contact_events` of windows ``w0`` (W,), their samples ``s`` (W, R) and ``xy``
        (W, R, 2), the tracker's checks in one call (:meth:`ContactTracker.update_many`)."""
        s_prev, xy_prev, _ = self._truth_prev
        at = np.empty((len(w0), len(self.ids), 2))
        positions_between_many(np.ascontiguousarray(w0, dtype=float), s_prev, xy_prev,
                               np.ascontiguousarray(s, dtype=float), xy, at)
        return self._contacts.update_many(at)

    def _write_contacts(self, w0: float, events) -> None:
        """The ``/rover/contact`` message of ``events`` at ``w0`` (none when nothing began or ended)."""
        rec = contact_records(events, self.ids)
        if rec is not None:
            self.rec.event(CONTACT, w0, **rec)

    def _advance(self, mask, t_to) -> None:
        self.stage.advance(self.ob.command, np.where(mask, t_to - self._t_cur, 0.0))
        self._t_cur = np.where(mask, t_to, self._t_cur)

    def _tick(self, mask, t_tick) -> None:
        if self.controller_error is not None:  # the law failed: nothing is steered any more
            return
        before = self.ob
        try:
            ob, out = onboard_tick(self.cfg, self.plan, before, t_tick, mask)
        except ControllerError as e:
            self._controller_failed(float(np.min(np.where(mask, t_tick, np.inf))), str(e))
            return
        if self.avoidance is not None:
            ob, out = self._avoid(before, ob, out, t_tick)
        if self._holding:
            ob, out = self._hold(before, ob, out, mask, t_tick)
        self.ob = ob
        self.arrival = np.where(np.isnan(self.arrival) & out.ran & out.done, t_tick, self.arrival)
        self.rec.tick(t_tick, out)

    def _avoidance_setup(self, scenario: Scenario) -> OnboardAvoidance | None:
        """The rovers' collision avoidance, None when it is off or the rovers' commands are not
        the wheels' (V, ΔV)."""
        if not scenario.avoidance_on or self.ob.command.shape[1] != 2:
            return None
        oc = self.cfg.controller
        width = getattr(scenario.controller, "design_width_m", None) or P3AT.effective_width_m
        limits = self.stage.vehicle.limits
        wheel = float(getattr(oc, "max_wheel_speed_mps", limits.max_wheel_speed_mps))
        veh = self.stage.vehicle
        # the rovers count their turns through their own actuation where it lags their commands
        actuator = veh.actuation_model(float(width)) if isinstance(veh, SkidSteer) else None
        return OnboardAvoidance(scenario.avoidance_resolved.config(), self.ids, self.footprint_radius_m, float(width),
                                wheel, float(limits.max_wheel_speed_mps), actuator)

    def _avoid(self, before, ob, out, t_tick):
        """The ticking rovers' commands filtered against the others' broadcast states, then their
        own states broadcast (module doc)."""
        now = np.max(np.where(out.ran, t_tick, -np.inf)) if out.ran.any() else None
        heard = (self._bc_pos, self._bc_vel, self._bc_t, self._bc_done)
        if self._bc_delay > 0 and now is not None:   # the newest states broadcast at least the delay ago
            old = [h for h in self._bc_history if h[0] <= now - self._bc_delay]
            if old:
                heard = old[-1][1:]
                self._bc_history = self._bc_history[len(old) - 1:]
        if now is not None:
            age = np.maximum(now - heard[2], 0.0)
            nb = Neighbours(self.ids, heard[0], heard[1], age, self.footprint_radius_m, heard[3])
            ob, out = onboard_avoid(self.cfg, self.avoidance, before, ob, out, nb, t_tick - self._tick_t,
                                    goal=target_waypoints(self.plan, out.target))
            self._tick_t = np.where(out.ran, t_tick, self._tick_t)
        ran = out.ran
        if self._bc_drop > 0:
            ran = ran & (self._bc_rng.random(ran.shape) >= self._bc_drop)
        self._bc_pos = np.where(ran[:, None], out.position, self._bc_pos)
        self._bc_vel = np.where(ran[:, None], out.velocity, self._bc_vel)
        self._bc_t = np.where(ran, t_tick, self._bc_t)
        self._bc_done = np.where(ran, np.asarray(out.done, dtype=bool), self._bc_done)
        if self._bc_delay > 0 and now is not None:
            self._bc_history.append((now, self._bc_pos, self._bc_vel, self._bc_t, self._bc_done))
        return ob, out

    def _hold(self, before, ob, out, mask, t_tick):
        """A held rover's tick (waiting for its start time, or stopped): its estimator ran, its
        guidance did not (the plan's progress kept), its command is zero."""
        held = mask & (t_tick < self._hold_until)
        if not held.any():
            return ob, out
        ps0, ps = before.plan_state, ob.plan_state
        keep = PlanState(target=np.where(held, ps0.target, ps.target),
                         origin=np.where(held[:, None], ps0.origin, ps.origin), done=np.where(held, ps0.done, ps.done))
        command = np.where(held[:, None], 0.0, ob.command)
        ob = replace(ob, plan_state=keep, command=command)
        return ob, replace(out, command=command, target=keep.target, done=keep.done,
                           heading_desired=np.where(held, np.nan, out.heading_desired),
                           cross_track=np.where(held, np.nan, out.cross_track))

    def _thesis_ticks(self, limit) -> None:
        ticks, ar = self._ticks, self._ar
        while True:
            t_tick = ticks[ar, self._next_tick]
            mask = t_tick < limit
            if not mask.any():
                return
            self._advance(mask, t_tick)
            self._tick(mask, t_tick)
            self._next_tick = self._next_tick + mask

    # -- the base's side -----------------------------------------------------------------------

    def modes(self) -> tuple[str, ...]:
        """Each rover's mode (:data:`roverbed.schema.messages.MODES`): "armed" while it waits for
        its plan's start time, "running", "finished" once its plan is done, "stopped" after a
        planner's fault."""
        h = self._hold_until
        mode = np.where(h == np.inf, "stopped", np.where(h > self.t, "armed",
                                                          np.where(self.ob.plan_state.done, "finished", "running")))
        return tuple(mode.tolist())

    def observe(self) -> FleetView:
        """The fleet as the rovers would report it now (:class:`roverbed.planning.FleetView`):
        each rover's estimate at its last control tick and its time stamp — before its first
        estimate (at the start) its start pose, standing, time NaN — its mode, waypoint progress
        and current plan. Arrays are copies (the plans read-only)."""
        ob = self.ob
        if ob.loop is not None:
            x, when = ob.loop.x_hat, ob.loop.t_last
            pos, vel = x[:, 0:2], x[:, 2:4]
        else:
            tr, when = ob.track, self._last_s
            pos = tr.x[:, 0:2] + (when - tr.t)[:, None] * tr.x[:, 2:4]
            vel = tr.x[:, 2:4]
        ok = np.isfinite(pos).all(axis=1) & np.isfinite(vel).all(axis=1) & np.isfinite(when)
        plan, start = self.plan, self._start
        return FleetView(t=self.t, rovers=self.ids.copy(), time=np.where(ok, when, np.nan),
                         position=np.where(ok[:, None], pos, start[:, 0:2]), velocity=np.where(ok[:, None], vel, 0.0),
                         heading=np.where(ok, ob.heading, start[:, 2]), mode=self.modes(),
                         target=ob.plan_state.target.copy(), n_waypoints=plan.count.copy(),
                         plan_revision=self.revision.copy(), waypoints=self._waypoint_views())

    def _waypoint_views(self) -> tuple[np.ndarray, ...]:
        """Each rover's plan as a read-only (N, 2) copy, made again only for re-planned rovers."""
        if self._views is None:
            self._views = [None] * len(self.ids)
            self._stale = np.ones(len(self.ids), dtype=bool)
        plan = self.plan
        for i in np.flatnonzero(self._stale).tolist():   # every rover once, then the re-planned ones
            a = plan.waypoints[i, :plan.count[i]].copy()
            a.flags.writeable = False
            self._views[i] = a
        self._stale[:] = False
        return tuple(self._views)

    def replan(self, update: PlanUpdate) -> None:
        """Give a rover a new plan now (:class:`roverbed.planning.PlanUpdate`, checked by
        :func:`roverbed.planning.check_updates`: PlannerError if it is not valid): it drives the
        new waypoints from where it estimates it is, at the update's speed; a start time still
        to come holds it (command zero, its guidance paused, its estimator running) until then.
        Recorded on ``/planner/update``."""
        if self.planner_error is not None:
            raise PlannerError(f"the rovers were stopped after a planner's fault ({self.planner_error})")
        self._replan(check_updates([update], self.ids, self.max_speed_mps))

    def _replan(self, updates: list[PlanUpdate]) -> None:
        """Apply checked updates (a later one for the same rover wins)."""
        plan = self.plan
        wp, count = plan.waypoints, plan.count.copy()
        speed = np.full(count.shape, np.nan) if plan.speed is None else plan.speed.copy()
        k = max([wp.shape[1]] + [u.waypoints.shape[0] for u in updates if u.waypoints is not None])
        if k > wp.shape[1]:   # rows are padded with their last waypoint
            wp = np.concatenate([wp, np.repeat(wp[:, -1:], k - wp.shape[1], axis=1)], axis=1)
        else:
            wp = wp.copy()
        t = self.t
        rows = np.zeros(count.shape, dtype=bool)   # re-planned: new waypoints, progress from the estimate
        changed = np.zeros(count.shape, dtype=bool)  # any update, a speed-only one too
        hold = self._hold_until.copy()
        for u in updates:   # the few updates of one answer
            i = self._row[u.rover]
            if u.waypoints is not None:
                n = u.waypoints.shape[0]
                wp[i, :n], wp[i, n:] = u.waypoints, u.waypoints[-1]
                count[i] = n
                rows[i] = True
            changed[i] = True
            speed[i] = np.nan if u.speed is None else u.speed
            hold[i] = u.start_time_s if u.start_time_s is not None and u.start_time_s > t else -np.inf
        self.plan = Plan(wp, count, speed)
        if self._views is not None:
            self._stale |= rows
        ob = onboard_replan(self.cfg, self.ob, self.plan, rows) if rows.any() else self.ob
        held = changed & (hold > t)
        if held.any():
            ob = replace(ob, command=np.where(held[:, None], 0.0, ob.command))
            self._holding = True
        self.ob = ob
        self._hold_until = hold
        self.arrival = np.where(rows, np.nan, self.arrival)
        for u in updates:
            i = self._row[u.rover]
            self.revision[i] += 1
            self.rec.event(PLANNER_UPDATE, t, rover=u.rover, revision=int(self.revision[i]),
                           waypoints=[] if u.waypoints is None else _r6(u.waypoints), speed=math.nan if u.speed is None else u.speed,
                           start_time=t if u.start_time_s is None else max(u.start_time_s, t))

    def _call_planner(self, method, what: str) -> None:
        t = self.t
        try:
            answer = method(self.observe())
        except Exception as e:  # noqa: BLE001 — the user's code: any fault stops the rovers, reported
            self._planner_failed(f"{what} at t = {t:g} s raised {type(e).__name__}: {e}")
            return
        try:
            updates = check_updates(answer, self.ids, self.max_speed_mps)
        except PlannerError as e:
            self._planner_failed(f"{what} at t = {t:g} s answered wrongly: {e}")
            return
        if updates:
            self._replan(updates)

    def _planner_failed(self, what: str) -> None:
        """Record the planner's fault and stop every rover where it is."""
        self.planner_error = f"planner {self.planner_name}: {what}"
        log.info("%s: %s; every rover stopped", self.scenario.name, self.planner_error)
        self.rec.event(PLANNER_ERROR, self.t, error=self.planner_error)
        self._hold_until = np.full(self._hold_until.shape, np.inf)
        self._holding = True
        self.ob = replace(self.ob, command=np.zeros_like(self.ob.command))

    def _controller_failed(self, t: float, what: str) -> None:
        """Record the control law's fault and stop every rover where it is (as a rover program
        stops its rovers): the world goes on being simulated and recorded, nothing is steered."""
        self.controller_error = f"{what} (at t = {t:g} s)"
        log.info("%s: %s; every rover stopped", self.scenario.name, self.controller_error)
        self.rec.event(ONBOARD_ERROR, t, error=self.controller_error)
        self._hold_until = np.full(self._hold_until.shape, np.inf)
        self._holding = True
        self.ob = replace(self.ob, command=np.zeros_like(self.ob.command))

    # -- the end -------------------------------------------------------------------------------

    def close(self) -> None:
        """End the recording (the log is complete); the simulation cannot go on recording."""
        if not self._closed:
            self._closed = True
            self.rec.close()

    def result(self) -> SimResult:
        """The outcome so far (:class:`SimResult`)."""
        sim_time, wall = self.t, self._wall
        return SimResult(final_pose=self.stage.pose.copy(), arrival_time_s=self.arrival.copy(), sim_time_s=sim_time,
                         wall_time_s=wall, real_time_factor=sim_time / wall if wall > 0 else math.inf,
                         log_path=self.log_path, windows=self.k, planner_error=self.planner_error,
                         controller_error=self.controller_error)

    def __enter__(self) -> Simulation:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _altitude(stage: Stage) -> dict[str, np.ndarray]:
    """``/rover/truth``'s ``z`` for a vehicle that leaves the floor; nothing for a planar one."""
    z = stage.altitude
    return {} if z is None else {"z": z}


def _planner_period(planner, period: float | None, name: str) -> float:
    """How often ``planner`` is called: ``period`` (the mission's), else its own ``period_s``."""
    if not isinstance(planner, Planner):
        raise InputError(f"planner {name}: does not implement Planner (period_s and update(view))")
    p = planner.period_s if period is None else period
    if isinstance(p, bool) or not isinstance(p, (int, float)) or not (0.01 <= p <= 3600):
        raise InputError(f"planner {name}: period_s must be a number within [0.01, 3600] s, got {p!r}")
    return float(p)


def simulate(scenario: Scenario, log_path: str | Path | None = None, *, vehicle: Vehicle | None = None,
             compiled: bool = True) -> SimResult:
    """Run ``scenario`` for its duration; record it to ``log_path`` (an .mcap file) when given.

    ``compiled`` False forces the reference path (:class:`Simulation`).
    ``vehicle`` replaces the scenario's vehicle model with any :class:`roverbed.vehicles.Vehicle`
    taking the onboard software's commands (the log's ``/run`` still names the scenario's
    ``[vehicle]`` table). The scenario's ``[planner]``, if any, runs as in
    :class:`Simulation` (a fault of it is in ``SimResult.planner_error``). Returns a
    :class:`SimResult`; per-rover metrics come from the log
    (:func:`roverbed.analysis.metrics.run_metrics`)."""
    with Simulation(scenario, log_path, vehicle=vehicle, compiled=compiled) as sim:
        sim.advance_to(math.inf)
    res = sim.result()
    log.info("%s: %d rovers, %.1f s simulated in %.2f s", scenario.name, len(scenario.rovers), res.sim_time_s,
             res.wall_time_s)
    return res


def _merged_passes(v, ok, kept, pending):
    """The control passes of a time-stamped block's recorded windows as :meth:`Recorder.tick` merges
    them: for window ``kept[u]`` each rover's latest pass since the last recorded window (``v``
    (W, R, fields) each window's pass in :data:`_TICK_FIELDS`' order, ``ok`` (W, R) the rovers
    whose loop ran; NaN: none ran), the first recorded window's also back into the passes before
    the block (``pending``: :meth:`Recorder.pending_pass`, None: none). Returns those (U, R) each,
    and the passes merged after the last recorded window (None: it is the block's last)."""
    n = ok.shape[0]
    rows = np.arange(n)
    latest = np.maximum.accumulate(np.where(ok, rows[:, None], -1), axis=0)   # each rover's last pass so far
    starts = np.zeros(n + 1, dtype=np.int64)
    starts[kept + 1] = kept + 1
    begins = np.maximum.accumulate(starts)[:n]   # each window's interval: from the last recorded window on
    ends = kept if kept.size and kept[-1] == n - 1 else np.concatenate([kept, [n - 1]])
    at = latest[ends]                              # (E, R) the pass to write, if within its interval
    own = at >= begins[ends][:, None]
    carried = (begins[ends] == 0)[:, None] & ~own & (pending is not None)
    take = np.where(own, at, 0)
    out = {}
    for c, name in enumerate(_TICK_FIELDS):
        f = np.take_along_axis(v[:, :, c], take, axis=0)
        f = np.where(own, f, np.nan)
        if pending is not None:
            f = np.where(carried, pending[name][None, :], f)
        out[name] = f
    u = kept.size
    passes = {k: f[:u] for k, f in out.items()}
    rest = None if ends.size == u else {k: f[u] for k, f in out.items()}
    return passes, rest
