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
the same one the live fleet's simulated room runs. The vehicle is integrated exactly between
events: between two events a rover's wheel command is constant, so the stage moves its pose with
the command held (``Vehicle.move``: for the P3-AT a circular arc). The vehicle's hidden state (the
speed loop's wheel errors) takes one exact step per window (``Vehicle.evolve``), so those errors
are piecewise constant over a sensor period (their correlation time is 0.5 s). Any implementation
of the :class:`roverbed.vehicles.Vehicle` protocol can stand in for the scenario's (``vehicle=``).

Determinism: the seed spawns independent streams for the receivers, the vehicles, the scheduler
and the sensor phases (``numpy.random.SeedSequence(seed).spawn``); nothing reads the wall clock,
so a seed reproduces a run, and its log, byte for byte.

Recording (:class:`roverbed.sim.recording.Recorder`, topics as declared in
:mod:`roverbed.runlog.schema`): one message per window on ``/rover/truth``, ``/rover/fix``,
``/rover/estimate`` and ``/rover/command``, each with all rovers and a per-rover ``time`` field
(NaN for a rover without an event in that window; the truth's ``z`` for a vehicle that leaves the
floor); ``/run`` and ``/rover/plan`` once. Values are
rounded to 1e-6 of their unit (µm, µs, µrad; fix covariances in mm²). The log is flushed every
simulated second.
"""

from __future__ import annotations

import logging
import math
import time as _time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..onboard import onboard_new, onboard_receive, onboard_tick
from ..vehicles import Vehicle
from .recording import Recorder
from .recording import r6 as _r6
from .scenario import Scenario
from .scheduling import loop_tick_times
from .stage import Stage

__all__ = ["SimResult", "simulate"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimResult:
    """Outcome of :func:`simulate`. ``final_pose`` (R, 3) true x, y, heading at the end;
    ``arrival_time_s`` (R,) first tick with the plan done (NaN: never); ``sim_time_s`` simulated
    time, ``wall_time_s`` its cost, ``real_time_factor`` their ratio; ``log_path`` the run log
    (None when not recorded); ``windows`` sensor periods simulated."""

    final_pose: np.ndarray
    arrival_time_s: np.ndarray
    sim_time_s: float
    wall_time_s: float
    real_time_factor: float
    log_path: Path | None
    windows: int


def simulate(scenario: Scenario, log_path: str | Path | None = None, *, vehicle: Vehicle | None = None) -> SimResult:
    """Run ``scenario`` for its duration; record it to ``log_path`` (an .mcap file) when given.

    ``vehicle`` replaces the scenario's vehicle model with any :class:`roverbed.vehicles.Vehicle`
    taking the onboard software's commands (the log's ``/run`` still names the scenario's
    ``[vehicle]`` table). Returns a :class:`SimResult`; per-rover metrics come from the
    log (:func:`roverbed.analysis.metrics.run_metrics`)."""
    if not isinstance(scenario, Scenario):
        raise TypeError(f"`scenario` must be a Scenario, got {type(scenario).__name__}")
    wall0 = _time.perf_counter()
    rx_ss, veh_ss, sched_ss, phase_ss = np.random.SeedSequence(scenario.seed).spawn(4)
    r = len(scenario.rovers)
    ar = np.arange(r)
    ids = np.array([ro.id for ro in scenario.rovers], dtype=np.int64)
    sens = scenario.sensor
    period = 1.0 / sens.rate_hz
    drawn = np.random.default_rng(phase_ss).uniform(0.0, period, r)
    given = np.array([np.nan if ro.sensor_phase_s is None else ro.sensor_phase_s for ro in scenario.rovers])
    phase = np.where(np.isnan(given), drawn, given)
    start = scenario.start_poses()
    stage = Stage(scenario.room, sens.receiver_config(), scenario.make_vehicle() if vehicle is None else vehicle, start, height_m=sens.height_m,
                  receiver_rng=np.random.default_rng(rx_ss), vehicle_rng=np.random.default_rng(veh_ss))
    state = stage.state
    cfg = scenario.onboard_config()
    plan = scenario.plan()
    ob = onboard_new(cfg, plan, start)
    thesis = cfg.mode == "thesis"
    duration = scenario.duration_s
    n_windows = max(1, int(math.ceil(duration * sens.rate_hz - 1e-9)))
    if thesis:
        lp = scenario.estimator.loop_period_s
        sched_rng = np.random.default_rng(sched_ss)
        t0 = sched_rng.uniform(0.0, lp, r)
        ticks = loop_tick_times(scenario.estimator.schedule(), sched_rng, r, int(duration / lp) + 3, t0)
        ticks = np.concatenate([ticks, np.full((r, 1), np.inf)], axis=1)  # sentinel: no more ticks
        next_tick = np.zeros(r, dtype=np.int64)
    t_cur = np.zeros(r)
    arrival = np.full(r, np.nan)

    rec = Recorder(log_path, scenario, ids)
    try:
        rec.header(scenario)
        rec.write("/rover/truth", 0.0, time=np.zeros(r), x=state[:, 0], y=state[:, 1], heading=state[:, 2],
                  **_altitude(stage))

        def advance(mask, t_to):
            nonlocal t_cur
            stage.advance(ob.command, np.where(mask, t_to - t_cur, 0.0))
            t_cur = np.where(mask, t_to, t_cur)

        def tick(mask, t_tick):
            nonlocal ob, arrival
            ob, out = onboard_tick(cfg, plan, ob, t_tick, mask)
            arrival = np.where(np.isnan(arrival) & out.ran & out.done, t_tick, arrival)
            rec.tick(t_tick, out)

        def thesis_ticks(limit):
            nonlocal next_tick
            while True:
                t_tick = ticks[ar, next_tick]
                mask = t_tick < limit
                if not mask.any():
                    return
                advance(mask, t_tick)
                tick(mask, t_tick)
                next_tick = next_tick + mask

        everything = np.ones(r, dtype=bool)
        flush_every = max(1, int(round(sens.rate_hz)))
        for k in range(n_windows):
            w0 = k * period
            s = w0 + phase
            rec.start_window(w0)
            if thesis:
                thesis_ticks(s)
            advance(everything, s)
            meas, fix = stage.sample()
            state = stage.state
            ob = onboard_receive(cfg, ob, s, fix.position, fix.covariance, fix.ok)
            if rec.w is not None:
                rec.write("/rover/truth", w0, time=_r6(s), x=_r6(state[:, 0]), y=_r6(state[:, 1]),
                          heading=_r6(state[:, 2]), **_altitude(stage))
                fp, fc = _r6(fix.position), _r6(fix.covariance * 1e6)
                rec.write("/rover/fix", w0, time=_r6(s), x=fp[:, 0], y=fp[:, 1], z=fp[:, 2], status=fix.status,
                          cov_xx_mm2=fc[:, 0, 0], cov_xy_mm2=fc[:, 0, 1], cov_yy_mm2=fc[:, 1, 1])
            if scenario.record_sensor:
                rec.write("/rover/sensor", w0, time=s, sweep=meas.sweep)
            if thesis:
                thesis_ticks(w0 + period)
            else:
                tick(everything, s)
            rec.end_window(w0)
            stage.evolve(ob.command, period)
            if (k + 1) % flush_every == 0:
                rec.flush()
        sim_time = n_windows * period
    finally:
        rec.close()
    wall = _time.perf_counter() - wall0
    log.info("%s: %d rovers, %.1f s simulated in %.2f s", scenario.name, r, sim_time, wall)
    return SimResult(final_pose=stage.pose.copy(), arrival_time_s=arrival, sim_time_s=sim_time, wall_time_s=wall,
                     real_time_factor=sim_time / wall if wall > 0 else math.inf,
                     log_path=None if log_path is None else Path(log_path), windows=n_windows)


def _altitude(stage: Stage) -> dict[str, np.ndarray]:
    """``/rover/truth``'s ``z`` for a vehicle that leaves the floor; nothing for a planar one."""
    z = stage.altitude
    return {} if z is None else {"z": _r6(z)}
