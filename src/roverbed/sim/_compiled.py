"""The lockstep simulator's period compiled end to end, for the built-in models.

One sensor period of :class:`roverbed.sim.Simulation` — receiver sample and noise, fix weights and
solve, the onboard estimator (time-stamped filter update, or the thesis loop on its scheduled,
jittered ticks), the onboard bookkeeping (heading from velocity, arrival), guidance and the heading
loop (:func:`roverbed.control._kernel.control_row`), the wheel command, the vehicle's arcs between
events and its hidden state — as numba kernels over preallocated arrays, many windows per call:
:meth:`CompiledPeriod.run` simulates windows ``k0 .. k1`` in one call (one core), or, for a large
fleet, blocks of windows whose rovers are split over the cores (``prange``): with collision
avoidance off a rover's windows depend on its own state alone, so each core runs its chunks of
rovers through a whole block of windows (their random draws made first, in the reference's
order, :data:`DRAW_BLOCK_BYTES` of them at most), one thread start a block and the chunks' state
kept in the core's cache.

It is the same computation as the readable reference (``Simulation(..., compiled=False)``), row
by row, through the same per-rover kernels (the receiver's ``_measure_rows``, the solver's
``_fix_rows`` — or, with the large-fleet sensor model, the map's ``_gaussian_rows`` in their
place —, the filter's ``_update_rows``, the thesis loop's ``tick_row``, the
vehicle's ``_arc`` / ``actuated_row``). The random draws are the reference's: the receivers'
and the vehicles' Generators are drawn inside the kernel (numba's Generator support runs
NumPy's own algorithms on the same bit generator) in the reference's order — per window the
receivers' detector, azimuth, elevation, multipath, per-fan and occlusion draws (the gaussian
model: three standard normals), each over every rover, then the vehicles' wheel-error draws —
so a seed gives the same run on either path. One
difference of rounding only: the reference also "moves" rovers without an event by a zero step,
which re-wraps their heading (a change of an ulp at most; none in the runs tested); the compiled
path leaves them as they are.

The per-rover helpers called inside a chunk's loop (``_move``, ``_control``, ``_thesis_ticks``
and what they call) are compiled without numba's reference counting (``_nrt=False``): they
allocate nothing, and the counting of their dozen array arguments on every call was most of a
rover-step's cost once the sensor model is cheap (``bench/bench_sim_parts.py``, 1000 rovers in
time-stamped mode with the gaussian sensor: a control call 0.40 → 0.15–0.17 µs, the whole
window 0.61 → 0.22–0.25 µs a rover); the arithmetic is the same.

A recorded run runs the same kernels in blocks of windows (:func:`record_block`: at most a
simulated second, at most :data:`RECORD_BLOCK_BYTES`), each window's row of
:func:`record_buffers` filled with what its messages hold — the true pose at the sample, the fix,
each control tick's estimate, command and guidance state in its slot (before or after the sample;
:func:`tick_slots` of them, from the loop's schedule) — and the simulation writes them after each
block as the reference path does. The kernels take the buffers as an argument that is None for an
unrecorded run, so numba compiles them twice and the unrecorded kernels hold none of the
recording's code (carrying the buffers through them unused had halved a one-rover run's speed,
9300× → 4900× real time).

What it covers is decided by :func:`unsupported` (the reason it gives is kept in
:attr:`Simulation.compiled_reason`); anything else runs on the reference path.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from numba import get_num_threads, prange

from .._jit import njit
from ..control import PlanState, WaypointController
from ..control._kernel import control_row
from ..estimation._thesis import THESIS_TOLERANCE, tick_row
from ..estimation._timestamped import _update_rows
from ..igps.budget import AMPLIFIER_NEAR_RANGE_M, linear_variance
from ..igps.fix import _fix_rows, _gate
from ..igps.fixmap import _gaussian_rows
from ..igps.receiver import ALL_KINDS, _measure_rows
from ..units import ARCSEC
from ..vehicles._kernel import _arc, actuated_row
from ..vehicles.skid_steer import _MODEL_CODE, MAX_SUBSTEP_S, SkidSteer

__all__ = ["CompiledPeriod", "unsupported", "record_buffers", "record_block", "record_bytes", "tick_slots",
           "PARALLEL_MIN_ROVERS"]

PARALLEL_MIN_ROVERS = 2000
"""From this many rovers a window's rovers are split over the cores (below, one call runs many
windows on one core: the per-window call and thread start would cost more than they save)."""

DRAW_BLOCK_BYTES = 64 * 2 ** 20
"""The parallel path's draws made ahead: blocks of at most 32 windows whose random draws take at
most this much memory (a 100,000-rover fleet: 16 windows with the gaussian sensor model, 4 with
the full one)."""
_MAX_BLOCK = 32

_FIX_SIGMA = 5e-6          # solve_fixes' default angle sigma (noiseless receivers have no covariance)
_FALSE_ALARM = 1e-4        # solve_fixes' defaults, as the stage calls it
_MAX_POSITION_STD = 0.05
_ITERATIONS = 3
_RESET_AFTER = 5           # roverbed.estimation.update's defaults, as onboard_receive calls it
_INIT_VELOCITY_VAR = 1.0


def unsupported(sim) -> str | None:
    """Why ``sim`` (a :class:`roverbed.sim.Simulation`) cannot run compiled, None when it can:
    the built-in control law (not a plugin), a :class:`~roverbed.vehicles.SkidSteer` vehicle, no
    collision avoidance, not recording the sweep angles, no walls in the room's sight lines. (A
    planner's calls come between kernel calls; while a re-planned rover is held for its start time,
    or after a fault stopped the rovers, the windows run on the reference path.)"""
    law = sim.cfg.control_law
    if type(law) is not WaypointController:
        return f"controller {type(law).__qualname__} is not the built-in law"
    if type(sim.stage.vehicle) is not SkidSteer:
        return f"vehicle {type(sim.stage.vehicle).__qualname__} is not the built-in SkidSteer"
    if sim.avoidance is not None:
        return "collision avoidance runs"
    if sim.scenario.record_sensor:
        return "the receivers' samples are recorded"
    if sim.stage.receivers.config.walls:
        return "the room has walls"
    return None


class CompiledPeriod:
    """The compiled period of one :class:`roverbed.sim.Simulation` (module doc): its constants,
    gathered once, and :meth:`run`, which takes the simulation's state, simulates windows and
    puts the state back."""

    def __init__(self, sim):
        stage, cfg = sim.stage, sim.cfg
        rx, room, veh = stage.receivers, stage.room, stage.vehicle
        rc = rx.config
        r, m = len(sim.ids), len(room)
        self.r, self.m = r, m
        self.thesis = sim._thesis
        if rx._tables is None:   # as SimulatedReceivers.measure makes them
            rx._tables = (rx._variance_table(("sample", "averaged")), rx._variance_table(ALL_KINDS),
                          np.sqrt(linear_variance(rc.budget, ("sample",))) * rc.noise_scale)
        per_sample, everything, linear_sd = rx._tables
        self.room = (np.ascontiguousarray(room.positions), np.ascontiguousarray(room.matrices),
                     np.ascontiguousarray(room.normals0), np.ascontiguousarray(room.rays0),
                     np.ascontiguousarray(room.spin_axes))
        gm = stage.gaussian       # the large-fleet sensor model's map (a placeholder for the full model)
        gauss = (np.zeros((1, 1, 17)), 0.0, 0.0, 1.0) if gm is None else \
            (gm.table, gm.map.x0, gm.map.y0, 1.0 / gm.map.spacing_m)
        self.rx = (np.ascontiguousarray(rx.static_az), np.ascontiguousarray(rx.static_el),
                   np.ascontiguousarray(rx.static_linear), np.ascontiguousarray(per_sample),
                   np.ascontiguousarray(everything), float(AMPLIFIER_NEAR_RANGE_M), rc.noise_scale > 0,
                   float(stage.height_m), gm is not None) + gauss
        self.draws = (float(linear_sd), float(rc.multipath_rate), float(rc.multipath_arcsec * ARCSEC),
                      float(rc.occlusion_probability), gm is not None)
        self.fix = (_gate(_FALSE_ALARM, 2 * m - 3), _ITERATIONS, _MAX_POSITION_STD ** 2)
        g = cfg.thesis_gains
        self.est = (float(cfg.accel_psd), float(cfg.gate), _RESET_AFTER, _INIT_VELOCITY_VAR, float(g.lc[0]),
                    float(g.lc[1]), float(g.period), THESIS_TOLERANCE, float(cfg.min_heading_speed_mps))
        c = cfg.control_law.config
        self.ctl_config = c
        self.ctl = (c.law == "proportional", float(c.kv), float(c.tau_s), float(c.max_intercept_rad),
                    float(c.acceptance_radius_m), c.passing, float(c.passing_band_m), float(c.max_wheel_speed_mps),
                    float(c.max_differential_mps), float(c.turn_radius_m), float(c.width_m),
                    float(c.stop_decel_mps2), float(c.stop_lead_s))
        p = veh.params
        a = float(np.exp(-sim.period / p.wheel_speed_error_time_s))   # as SkidSteer._prepare
        self.veh = (_MODEL_CODE[veh.model], veh.width_m, p.track_width_m, p.effective_width_m / p.track_width_m,
                    p.slip_speed_gain, p.slip_turn_gain, p.slip_ref_speed_mps, p.slip_ref_differential_mps,
                    max(p.slip_max_expansion, 1.0), p.icr_width_m, p.max_wheel_speed_mps, veh.actuation,
                    p.accel_mps2, p.decel_mps2, p.rot_accel_radps2 * p.effective_width_m,
                    p.rot_decel_radps2 * p.effective_width_m, p.speed_loop_time_s, p.latency_s, MAX_SUBSTEP_S,
                    veh.disturbance, a, float(p.wheel_speed_error_std_mps * np.sqrt(1.0 - a * a)),
                    p.wheel_speed_error_max_mps)
        self.parallel = r >= PARALLEL_MIN_ROVERS
        per_window = sum(b.nbytes for b in _buffers(1, m)[:7]) * r
        self.block = max(1, min(_MAX_BLOCK, DRAW_BLOCK_BYTES // per_window)) if self.parallel else 1
        self.bufs = _buffers(r, m, self.block)
        self.chunks = _chunks(r, 4 * get_num_threads()) if self.parallel else _chunks(r, 1)

    def run(self, sim, k1: int, rec: tuple | None = None) -> None:
        """Simulate windows ``sim.k .. k1`` (exclusive) of ``sim`` and leave its state as the
        reference's step_window calls would; ``rec`` (:func:`record_buffers` of at least
        ``k1 - sim.k`` windows) receives what the windows' messages hold."""
        k0 = sim.k
        rec = None if rec is None else (k0,) + tuple(rec)   # None: a kernel compiled without the recording
        ob, stage = sim.ob, sim.stage
        st = np.ascontiguousarray(stage.state).copy()
        cmd = np.ascontiguousarray(ob.command, dtype=float).copy()
        heading = ob.heading.astype(float, copy=True)
        latest_t, latest_pos, alt = ob.latest_t.copy(), np.ascontiguousarray(ob.latest_pos).copy(), ob.altitude.copy()
        ps = ob.plan_state
        tgt = np.asarray(ps.target, dtype=np.int64).copy()
        org = np.ascontiguousarray(ps.origin, dtype=float).copy()
        dn = np.asarray(ps.done, dtype=np.bool_).copy()
        r = self.r
        if self.thesis:   # both estimators' arrays, the other mode's unused (one compiled signature)
            lo = ob.loop
            est = (np.ascontiguousarray(lo.x_pred).copy(), np.ascontiguousarray(lo.x_hat).copy(), lo.t_last.copy(),
                   lo.sample_t.copy(), np.empty(r), np.empty((r, 4)), np.empty((r, 4, 4)), np.zeros(r, np.int64))
            ticks, next_tick = sim._ticks, sim._next_tick.copy()
        else:
            tr = ob.track
            est = (np.empty((r, 4)), np.empty((r, 4)), np.empty(r), np.empty(r), tr.t.copy(),
                   np.ascontiguousarray(tr.x).copy(), np.ascontiguousarray(tr.P).copy(),
                   tr.n_outliers.astype(np.int64, copy=True))
            ticks, next_tick = np.full((r, 1), np.inf), np.zeros(r, dtype=np.int64)
        plan = sim.plan
        ctl_plan = (np.ascontiguousarray(plan.waypoints, dtype=float), np.asarray(plan.count, dtype=np.int64),
                    np.ascontiguousarray(plan.speeds(self.ctl_config.speed_mps), dtype=float))
        t_cur, arrival = sim._t_cur.copy(), sim.arrival.copy()
        dyn = (st, cmd, heading, latest_t, latest_pos, alt, tgt, org, dn, t_cur, arrival, next_tick)
        rx_rng, veh_rng = stage.receivers.rng, stage._vehicle_rng
        common = (sim._phase, sim.period, self.thesis, ticks, self.room, self.rx, self.fix, self.est, self.ctl,
                  self.veh, ctl_plan, dyn, est, self.bufs, rec)
        if self.parallel:
            for kb in range(k0, k1, self.block):
                nw = min(self.block, k1 - kb)
                _draw_block(rx_rng, veh_rng, self.draws, self.veh, self.bufs, nw)
                _windows_parallel(kb, nw, self.chunks, *common)
        else:
            _windows_serial(k0, k1, rx_rng, veh_rng, self.draws, self.chunks, *common)
        if self.thesis:
            loop = replace(ob.loop, x_pred=est[0], x_hat=est[1], t_last=est[2], sample_t=est[3])
            track = None
            sim._next_tick = next_tick
        else:
            loop = None
            track = replace(ob.track, t=est[4], x=est[5], P=est[6], n_outliers=est[7])
            sim._last_s = (k1 - 1) * sim.period + sim._phase
        sim.ob = replace(ob, loop=loop, track=track, latest_t=latest_t, latest_pos=latest_pos, altitude=alt,
                         heading=heading, plan_state=PlanState(target=tgt, origin=org, done=dn), command=cmd)
        stage.state = st
        sim._t_cur, sim.arrival = t_cur, arrival


RECORD_BLOCK_BYTES = 32 * 2 ** 20
"""A recorded run's windows are simulated in blocks whose messages take at most this much memory
before they are written (and at most one simulated second)."""
_TICK_VALUES = 12   # a recorded tick: t, x, y, vx, vy, heading, V, ΔV, θ_d, cross-track, target, done


def record_buffers(windows: int, r: int, slots: int = 1) -> tuple:
    """What ``windows`` recorded windows of ``r`` rovers hold, (windows, r, ...) each: the true pose
    at the sample (x, y, heading); the fix (x, y, z, covariance xx, xy, yy in m²); its status; each
    control tick before the sample (call 0) and after it (call 1), up to ``slots`` of each a
    window, its values (t, estimate x, y, vx, vy, heading, V, ΔV, θ_d, cross-track, target, done;
    kept only where it ran; zeros before, as the values of a tick that did not run are added to
    NaN, never read) and whether it ran (had an estimate); the ticks of each call. The rover axis
    is each array's last in memory (the arrays are views of it in this order): a window's value of
    one kind for all rovers is one contiguous row, as the kernel writes them rover after rover and
    as a message's column is read."""
    def rovers_last(shape, dtype=float, zero=False):
        # one rover's buffers are laid out as two rovers' with the second left out: numba types a
        # view as its memory is, and one rover's would be C-contiguous, a fleet's not — every kernel
        # that takes them would be compiled twice
        base = (np.zeros if zero else np.empty)((shape[0],) + shape[2:] + (max(r, 2),), dtype=dtype)
        return np.moveaxis(base, -1, 1)[:, :r]

    return (rovers_last((windows, r, 3)), rovers_last((windows, r, 6)), np.empty((windows, r), dtype=np.int8),
            rovers_last((windows, r, 2, slots, _TICK_VALUES), zero=True),
            rovers_last((windows, r, 2, slots), dtype=np.bool_, zero=True),
            rovers_last((windows, r, 2), dtype=np.int64, zero=True))


def record_bytes(slots: int) -> int:
    """The bytes a rover's recorded window takes (:func:`record_buffers`)."""
    return 8 * (3 + 6 + 2 * slots * _TICK_VALUES + 2) + 1 + 2 * slots


def record_block(r: int, per_second: int, slots: int = 1) -> int:
    """How many windows of ``r`` rovers a recorded run simulates before writing them."""
    return max(1, min(per_second, RECORD_BLOCK_BYTES // (r * record_bytes(slots))))


def tick_slots(ticks: np.ndarray, period: float) -> int:
    """The most control ticks a rover's loop makes within one sensor period, ``ticks`` (R, N) each
    rover's tick times, ascending (inf: no more): every tick of a window has its slot."""
    most = 1
    for row in ticks:
        row = row[np.isfinite(row)]
        if row.size:
            most = max(most, int((np.searchsorted(row, row + period, side="left") - np.arange(row.size)).max()))
    return most


def _chunks(r: int, n: int) -> np.ndarray:
    """(n + 1,) row bounds splitting r rows into at most n contiguous chunks."""
    n = max(1, min(n, r))
    return np.linspace(0, r, n + 1).round().astype(np.int64)


def _buffers(r: int, m: int, w: int = 1):
    """The scratch arrays: the draws of ``w`` windows (their first axis), then one window's sample,
    fix and filter inputs."""
    return (np.empty((w, r, 3)), np.empty((w, r, m)), np.empty((w, r, m)), np.zeros((w, r, m, 2)),
            np.empty((w, r, m, 2)), np.empty((w, r, m), dtype=np.bool_), np.zeros((w, r, 2)),  # lin ... blk, veh
            np.empty((r, 3)), np.empty((r, 3)), np.empty((r, m, 2)), np.empty((r, m, 2, 2)),  # p, off, sweep, acov
            np.empty((r, m, 2, 2)), np.empty((r, 3)), np.empty((r, 3, 3)), np.empty(r), np.empty(r),  # W, pos, cov
            np.empty(r, dtype=np.int64), np.empty((r, m), dtype=np.bool_), np.empty(r, dtype=np.int8),  # dof ...
            np.empty((r, 1)), np.empty((r, 1, 2)), np.empty((r, 1, 2, 2)), np.empty((r, 1), dtype=np.int8),
            np.empty((r, 1)), np.zeros((1, 1), dtype=np.int64),                    # filter: st, sz, sR, status ...
            np.zeros(r, dtype=np.bool_), np.zeros(r, dtype=np.bool_), np.empty((r, 2)),   # ran, took, position
            np.empty(r))                                                           # a tick's time


@njit(cache=True, nogil=True)
def _draw_block(rx_rng, veh_rng, draws, veh, bufs, nw):
    """The draws of windows 0 .. nw of a block, each window's in the reference's order (the
    receivers' and the vehicles' streams are separate Generators)."""
    for w in range(nw):
        _draw(rx_rng, veh_rng, draws, veh, bufs, w)


@njit(cache=True, nogil=True)
def _draw(rx_rng, veh_rng, draws, veh, bufs, w):
    """One window's random draws, in the reference's order (SimulatedReceivers.measure — or
    GaussianFixes.sample: three standard normals a rover, into ``lin`` —, then SkidSteer.evolve),
    into the scratch arrays' window ``w``."""
    linear_sd, mp_rate, mp_sd, occl, gaussian = draws
    lin, za, ze, mp, zm, blk, vn = bufs[0][w], bufs[1][w], bufs[2][w], bufs[3][w], bufs[4][w], bufs[5][w], bufs[6][w]
    r, m = za.shape
    if gaussian:
        for b in range(r):
            for c in range(3):
                lin[b, c] = rx_rng.normal(0.0, 1.0)
    else:
        _draw_receivers(rx_rng, linear_sd, mp_rate, mp_sd, occl, lin, za, ze, mp, zm, blk)
    if veh[19]:   # disturbance
        c = veh[21]
        for b in range(r):
            for j in range(2):
                vn[b, j] = veh_rng.standard_normal() * c


@njit(cache=True, nogil=True)
def _draw_receivers(rx_rng, linear_sd, mp_rate, mp_sd, occl, lin, za, ze, mp, zm, blk):
    """The full sensor model's draws of one window (SimulatedReceivers.measure's order)."""
    r, m = za.shape
    for b in range(r):
        for c in range(3):
            lin[b, c] = rx_rng.normal(0.0, 1.0) * linear_sd
    for b in range(r):
        for i in range(m):
            za[b, i] = rx_rng.normal(0.0, 1.0)
    for b in range(r):
        for i in range(m):
            ze[b, i] = rx_rng.normal(0.0, 1.0)
    for b in range(r):
        for i in range(m):
            blk[b, i] = rx_rng.random() < mp_rate        # the multipath flags, for now
    if mp_rate > 0:
        for b in range(r):
            for i in range(m):
                for j in range(2):
                    mp[b, i, j] = rx_rng.normal(0.0, mp_sd) * (1.0 if blk[b, i] else 0.0)
    for b in range(r):
        for i in range(m):
            for j in range(2):
                zm[b, i, j] = rx_rng.normal(0.0, 1.0)
    for b in range(r):
        for i in range(m):
            blk[b, i] = rx_rng.random() < occl


@njit(cache=True, nogil=True)
def _windows_serial(k0, k1, rx_rng, veh_rng, draws, chunks, phase, period, thesis, ticks, room, rx, fix, est, ctl,
                    veh, plan, dyn, state, bufs, rec):
    for k in range(k0, k1):
        _draw(rx_rng, veh_rng, draws, veh, bufs, 0)
        for c in range(chunks.shape[0] - 1):
            _rows(chunks[c], chunks[c + 1], k, 0, phase, period, thesis, ticks, room, rx, fix, est, ctl, veh, plan,
                  dyn, state, bufs, rec)


@njit(cache=True, nogil=True, parallel=True)
def _windows_parallel(k0, nw, chunks, phase, period, thesis, ticks, room, rx, fix, est, ctl, veh, plan, dyn, state,
                      bufs, rec):
    """Windows k0 .. k0 + nw, their draws made: each chunk of rovers through all of them."""
    for c in prange(chunks.shape[0] - 1):
        for w in range(nw):
            _rows(chunks[c], chunks[c + 1], k0 + w, w, phase, period, thesis, ticks, room, rx, fix, est, ctl, veh,
                  plan, dyn, state, bufs, rec)


@njit(cache=True, nogil=True, _nrt=False)
def _move(i, dt, st, cmd, veh):
    """Rover i's body over ``dt`` s with its command held (SkidSteer.move)."""
    (model, width_plain, track_width, chi_ref, k_v, k_w, v_ref, dv_ref, chi_max, icr_width, vmax, actuation, accel,
     decel, dv_accel, dv_decel, tau, latency, h_max, _, _, _, _) = veh
    if actuation:
        actuated_row(st, i, cmd[i, 0], cmd[i, 1], dt, model, width_plain, track_width, chi_ref, k_v, k_w, v_ref,
                     dv_ref, chi_max, icr_width, vmax, accel, decel, dv_accel, dv_decel, tau, latency, h_max)
    elif dt > 0.0:
        right = min(max(cmd[i, 0] + 0.5 * cmd[i, 1], -vmax), vmax)
        left = min(max(cmd[i, 0] - 0.5 * cmd[i, 1], -vmax), vmax)
        if right != 0.0 or left != 0.0:   # a rover commanded to stop keeps its pose
            _arc(st, st, i, right, left, model, width_plain, track_width, chi_ref, k_v, k_w, v_ref, dv_ref, chi_max,
                 icr_width, dt)


@njit(cache=True, nogil=True, _nrt=False)
def _control(i, t, x0, x1, v0, v1, min_speed, ctl, plan, cmd, heading, tgt, org, dn, arrival, position):
    """Rover i's control tick at ``t`` on its estimate (x0, x1, v0, v1): heading from velocity,
    the built-in law, the command, its arrival (onboard_tick for one rover that ran); returns
    guidance's desired heading and cross-track error."""
    if math.hypot(v0, v1) >= min_speed:
        heading[i] = math.atan2(v1, v0)
    position[i, 0] = x0
    position[i, 1] = x1
    waypoints, count, speed = plan
    proportional, kv, tau, max_intercept, acceptance, passing, band, vmax, dvmax, turn_radius, width_ff, stop_decel, \
        stop_lead = ctl
    v, dv, theta_d, d, _ = control_row(i, waypoints, count, tgt, org, dn, position, heading, proportional, speed, kv,
                                       tau, max_intercept, acceptance, passing, band, vmax, dvmax, turn_radius,
                                       width_ff, stop_decel, stop_lead)
    cmd[i, 0] = v
    cmd[i, 1] = dv
    if math.isnan(arrival[i]) and dn[i]:
        arrival[i] = t
    return theta_d, d


@njit(cache=True, nogil=True, _nrt=False)
def _record_tick(slots, sran, count, row, i, call, t, ok, x0, x1, v0, v1, heading, cmd, theta_d, d, tgt, dn):
    """Rover i's control tick at ``t`` into its next slot of call ``call`` (0: before the sample, 1:
    after) of window row ``row`` (:func:`record_buffers`); ``ok`` it ran (had an estimate). A tick
    beyond the slots is counted, not kept."""
    n = count[row, i, call]
    count[row, i, call] = n + 1
    if n >= slots.shape[3]:
        return
    sran[row, i, call, n] = ok
    if ok:
        v = slots[row, i, call, n]
        v[0], v[1], v[2], v[3], v[4], v[5] = t, x0, x1, v0, v1, heading[i]
        v[6], v[7], v[8], v[9], v[10], v[11] = cmd[i, 0], cmd[i, 1], theta_d, d, tgt[i], 1.0 if dn[i] else 0.0


@njit(cache=True, nogil=True, _nrt=False)
def _thesis_ticks(i, limit, ticks, est, ctl, veh, plan, dyn, x_pred, x_hat, t_last, sample_t, ran, took, tnow,
                  position, rec, row, call):
    """Rover i's loop ticks before ``limit``: move to each, tick (Simulation._thesis_ticks);
    recorded (``rec`` not None), each in its slot of call ``call`` (:func:`_record_tick`)."""
    st, cmd, heading, latest_t, latest_pos, alt, tgt, org, dn, t_cur, arrival, next_tick = dyn
    lp, lv, period, tol, min_speed = est[4], est[5], est[6], est[7], est[8]
    while True:
        t_tick = ticks[i, next_tick[i]]
        if not t_tick < limit:
            return
        _move(i, t_tick - t_cur[i], st, cmd, veh)
        t_cur[i] = t_tick
        ran[i] = False
        took[i] = False
        tnow[i] = t_tick
        tick_row(i, x_pred, x_hat, t_last, sample_t, tnow, latest_t, latest_pos, lp, lv, period, tol, ran, took)
        x0, x1, v0, v1 = x_hat[i, 0], x_hat[i, 1], x_hat[i, 2], x_hat[i, 3]
        ok = ran[i] and math.isfinite(x0) and math.isfinite(x1) and math.isfinite(v0) and math.isfinite(v1)
        theta_d = d = math.nan
        if ok:
            theta_d, d = _control(i, t_tick, x0, x1, v0, v1, min_speed, ctl, plan, cmd, heading, tgt, org, dn,
                                  arrival, position)
        if rec is not None:
            _record_tick(rec[4], rec[5], rec[6], row, i, call, t_tick, ok, x0, x1, v0, v1, heading, cmd, theta_d, d,
                         tgt, dn)
        next_tick[i] += 1


@njit(cache=True, nogil=True)
def _rows(lo, hi, k, w, phase, period, thesis, ticks, room, rx, fix, est, ctl, veh, plan, dyn, state, bufs, rec):
    """Window k for rovers lo .. hi (Simulation.step_window, row by row), its draws at ``w`` of the
    scratch arrays; recorded (``rec``: the first window's number, then :func:`record_buffers`; None:
    not recorded, and numba compiles this function without the recording's code) at row
    ``k - rec[0]`` of its arrays."""
    st, cmd, heading, latest_t, latest_pos, alt, tgt, org, dn, t_cur, arrival, next_tick = dyn
    lin, za, ze, mp, zm, blk, vn = bufs[0][w], bufs[1][w], bufs[2][w], bufs[3][w], bufs[4][w], bufs[5][w], bufs[6][w]
    p, off, sweep, acov, W, pos, cov, chi, sse, dof, used, status = bufs[7:19]
    fst, fsz, fsr, fstatus, fnis, order = bufs[19:25]
    ran, took, position, tnow = bufs[25], bufs[26], bufs[27], bufs[28]
    x_pred, x_hat, t_last, sample_t = state[0], state[1], state[2], state[3]
    T, Q, n0, f0, axes = room
    static_az, static_el, static_linear, per_sample, everything, near_range, weighted, height, gaussian, gtable, gx0, \
        gy0, ginv_h = rx
    gate, n_iter, max_var = fix
    row = 0 if rec is None else k - rec[0]   # the window's row of the recorded arrays
    w0 = k * period
    # a recorded window's values are copied in loops of their own (the counts, the true poses, the
    # fixes): stored from inside the window's loops they slowed those loops, the kernel of 1000
    # rovers by about 12 % (against 3 % now; the tick's values, from their own call, are stored as
    # the tick is made)
    if rec is not None:   # the window's tick counts, from none
        count = rec[6]
        for i in range(lo, hi):
            count[row, i, 0] = 0
            count[row, i, 1] = 0
    # the events before the sample: the loop's ticks (thesis mode), the move to the sample
    for i in range(lo, hi):
        s = w0 + phase[i]
        if thesis:
            _thesis_ticks(i, s, ticks, est, ctl, veh, plan, dyn, x_pred, x_hat, t_last, sample_t, ran, took, tnow,
                          position, rec, row, 0)
        _move(i, s - t_cur[i], st, cmd, veh)
        t_cur[i] = s
        p[i, 0], p[i, 1], p[i, 2] = st[i, 0], st[i, 1], height
        if not gaussian:
            for c in range(3):
                off[i, c] = static_linear[i, c] + lin[i, c]
    if rec is not None:   # the true poses at the samples
        truth = rec[1]
        for i in range(lo, hi):
            truth[row, i, 0] = st[i, 0]
            truth[row, i, 1] = st[i, 1]
            truth[row, i, 2] = st[i, 2]
    # the sample and its fix
    if gaussian:   # the large-fleet model: the map's fix (lin holds its standard normals)
        _gaussian_rows(lo, hi, p, lin, static_linear, gtable, gx0, gy0, ginv_h, pos, cov, status)
    else:
        _measure_rows(lo, hi, p, off, T, Q, n0, f0, static_az, static_el, za, ze, mp, zm, blk, per_sample,
                      everything, near_range, sweep, acov)
        m = T.shape[0]
        for i in range(lo, hi):
            for j in range(m):
                if weighted:   # fix._weights
                    c00, c01, c10, c11 = acov[i, j, 0, 0], acov[i, j, 0, 1], acov[i, j, 1, 0], acov[i, j, 1, 1]
                    det = c00 * c11 - c01 * c10
                    W[i, j, 0, 0] = c11 / det
                    W[i, j, 1, 1] = c00 / det
                    W[i, j, 0, 1] = W[i, j, 1, 0] = -c01 / det
                else:
                    W[i, j, 0, 0] = W[i, j, 1, 1] = 1.0 / _FIX_SIGMA ** 2
                    W[i, j, 0, 1] = W[i, j, 1, 0] = 0.0
        _fix_rows(lo, hi, sweep, W, Q, n0, f0, T, axes, gate, n_iter, max_var, True, pos, cov, chi, sse, dof, used,
                  status)
    # the fix delivered (onboard_receive), then the events after it
    for i in range(lo, hi):
        s = w0 + phase[i]
        code = status[i]
        ok = (code <= 1 or code == 6) and math.isfinite(pos[i, 0]) and math.isfinite(pos[i, 1]) \
            and math.isfinite(s)
        if ok:
            latest_t[i] = s
            latest_pos[i, 0], latest_pos[i, 1] = pos[i, 0], pos[i, 1]
            alt[i] = pos[i, 2]
        if not thesis:
            fst[i, 0] = s if ok else math.nan
            fsz[i, 0, 0], fsz[i, 0, 1] = pos[i, 0], pos[i, 1]
            for a in range(2):
                for b in range(2):
                    fsr[i, 0, a, b] = cov[i, a, b]
    if rec is not None:   # the fixes
        rfix, rstatus = rec[2], rec[3]
        for i in range(lo, hi):
            rstatus[row, i] = status[i]
            rfix[row, i, 0] = pos[i, 0]
            rfix[row, i, 1] = pos[i, 1]
            rfix[row, i, 2] = pos[i, 2]
            rfix[row, i, 3] = cov[i, 0, 0]
            rfix[row, i, 4] = cov[i, 0, 1]
            rfix[row, i, 5] = cov[i, 1, 1]
    if thesis:
        for i in range(lo, hi):
            _thesis_ticks(i, w0 + period, ticks, est, ctl, veh, plan, dyn, x_pred, x_hat, t_last, sample_t, ran,
                          took, tnow, position, rec, row, 1)
    else:
        ft, fx, fP, fn = state[4], state[5], state[6], state[7]
        q, egate, reset_after, v0 = est[0], est[1], est[2], est[3]
        _update_rows(lo, hi, ft, fx, fP, fn, False, order, fst, fsz, fsr, q, egate, reset_after, v0, fstatus, fnis)
        for i in range(lo, hi):   # the tick right after the fix: the filter's mean predicted to it
            s = w0 + phase[i]
            dt = s - ft[i]
            x0, x1 = fx[i, 0] + dt * fx[i, 2], fx[i, 1] + dt * fx[i, 3]
            v0_, v1_ = fx[i, 2], fx[i, 3]
            ok = math.isfinite(x0) and math.isfinite(x1) and math.isfinite(v0_) and math.isfinite(v1_)
            theta_d = d = math.nan
            if ok:
                theta_d, d = _control(i, s, x0, x1, v0_, v1_, est[8], ctl, plan, cmd, heading, tgt, org, dn, arrival,
                                      position)
            if rec is not None:
                _record_tick(rec[4], rec[5], rec[6], row, i, 1, s, ok, x0, x1, v0_, v1_, heading, cmd, theta_d, d,
                             tgt, dn)
    # the vehicles' hidden state: one exact step (SkidSteer.evolve)
    if veh[19]:
        a, err_max = veh[20], veh[22]
        for i in range(lo, hi):
            for j in range(2):
                e = a * st[i, 3 + j] + vn[i, j]
                st[i, 3 + j] = min(max(e, -err_max), err_max)
