"""The rover's onboard software: estimator + guidance + heading control, for a batch of rovers.

Each rover does its own estimation and control (thesis 3.1.2); this module is that program's
numerical core, the same code the lockstep simulator runs and a live rover runs. Three calls::

    cfg = OnboardConfig(mode="timestamped", controller=ControllerConfig.designed(150 / 257, loop_dt=0.05))
    s = onboard_new(cfg, plan, start_pose)                     # plan: control.Plan; start_pose (R, 3)
    s = onboard_receive(cfg, s, t, position, covariance, ok)   # one fix per rover: (R,), (R, 2|3), (R, 2|3, 2|3)
    s, out = onboard_tick(cfg, plan, s, t_now, active)         # out.command (R, 2): V, ΔV in m/s

The control law is ``cfg.controller``: a :class:`roverbed.control.ControllerConfig` (the
built-in ground-track or proportional law with the thesis's heading loop, run as
:class:`roverbed.control.WaypointController`) or any object of the
:class:`roverbed.control.Controller` protocol — a researcher's own law::

    cfg = OnboardConfig(mode="timestamped", controller=MyLaw(gain=2.0))   # commands (R, MyLaw.command_dim)

Estimator modes:

* ``"thesis"`` — the thesis's loop (2.2): fixed gains (eq. 2.7 with the DARE gains of eq. 2.9–2.11
  at ``thesis_gains.period``), the newest fix read at each call, too-late calls only propagate, no
  time stamps used (:func:`roverbed.estimation.thesis_loop_tick`). The caller calls
  :func:`onboard_tick` on the loop's (jittered) clock.
* ``"timestamped"`` — the time-stamped Kalman filter (4.2.2): each fix enters at its own stamp
  (:func:`roverbed.estimation.update`); a tick predicts the state's mean to ``t_now`` (the mean of
  :func:`roverbed.estimation.predict`).

Heading is the direction of the estimated velocity (the thesis's rovers have one receiver); below
``min_heading_speed_mps`` the last heading is kept, starting from the start pose's (the operator
places the rover and tells it its heading). At each tick the controller is given every ticking
rover's :class:`roverbed.control.Estimate` (the time, position, velocity and heading above, and
the altitude: the z of the newest fix, NaN for none or a 2-D fix), its plan and plan progress
and its own state (kept here, rows selected with the rovers), and returns the commands. A rover
without an estimate yet (no fix) commands zero: its row of the controller's answer (given a zero
position) is discarded, its plan progress and controller state kept. Rovers not ``active`` in a
tick keep their state and their previous command. A controller that raises, or answers with
commands of the wrong shape or not finite, raises :class:`ControllerError` naming it.

Collision avoidance (:func:`onboard_avoid`, after the tick, before the wheels): each rover that
ran has its wheel command ``(V, ΔV)`` made safe against its neighbours' states as they broadcast
them (:func:`roverbed.avoidance.safety_filter`, from its own estimate); the command in force is
the filtered one. A rover the filter holds nearly still may still turn, which the heading from
velocity cannot see: while its estimated speed, or its last commanded speed, is below
``min_heading_speed_mps`` its heading is carried on by the turn its last command made since the
last tick (``ΔV / L`` over that time; the commanded speed too, since a rover that stops to turn
on the spot still shows for a while the velocity it had) — and, with the derived doubt, also
while it is faster wherever the carried heading is the surer. How far it has so turned is kept
(``turned``, ``turned_net``, ``carried_s``, beside ``read_doubt``, the doubt of the heading as
last read) and tells the filter how far the heading may be off (:mod:`roverbed.avoidance.doubt`;
with ``heading_doubt = "assumed"``, the filter's ``heading_error_rad`` and ``turn_error_ratio``).
With the derived doubt each rover also keeps its newest fixes (``latest_sigma`` each one's
standard deviation, ``track_history``) and reads its heading from its own track — the chord of
its fixes, turned on by its commands since (:func:`roverbed.avoidance.doubt.chord_read`) —
wherever that is surer than both the velocity's and the carried heading (``heading_source``
says which was taken).
Given each rover's final waypoint (``goal``), a rover that has arrived keeps station there and
makes way for neighbours still on their way, and one on its way that has made no progress
toward it for a while takes a detour to its right (:func:`roverbed.avoidance.escape_update`).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ._batch import put_rows, take_rows, where_rows
from .avoidance import AvoidanceConfig, EscapeState, Neighbours, escape_update, read_doubt, safety_filter, turn_doubt
from .avoidance.doubt import TrackHistory, chord_read, track_step
from .control import (ControllerConfig, ControlStep, Controller, Estimate, Plan, PlanState, WaypointController,
                      heading_from_velocity, start_plan)
from .estimation import (SteadyStateGains, ThesisLoopState, TrackState, gate_threshold, steady_state_gains,
                         thesis_loop_new, thesis_loop_tick, track_new, update)

__all__ = ["OnboardConfig", "OnboardState", "OnboardOutput", "OnboardAvoidance", "ControllerError", "onboard_new",
           "onboard_join", "onboard_receive", "onboard_tick", "onboard_avoid", "onboard_replan", "target_waypoints", "controller_name",
           "MODES"]

MODES = ("thesis", "timestamped")
_SUBBATCH_MIN = 64  # below this many rovers a sub-batch costs more than computing everyone


@dataclass(frozen=True)
class OnboardConfig:
    """Settings of the onboard software, shared by a batch of rovers.

    mode : "thesis" or "timestamped" (module doc); no default: a mission's is its schema's
        (:class:`roverbed.schema.mission.EstimatorSpec`).
    controller : the control law: guidance and heading-loop settings of the built-in law
        (:class:`roverbed.control.ControllerConfig`), or any :class:`roverbed.control.Controller`.
    thesis_gains : steady-state gains of thesis mode (default: δ = 0.2 s, Qk = 1, Rk = 0.1).
    accel_psd : acceleration spectral density of the time-stamped filter, m²/s³.
    min_heading_speed_mps : below this estimated speed the heading from velocity is not trusted.
    gate : NIS gate of the time-stamped filter (default :func:`roverbed.estimation.gate_threshold`).
    control_law : (not a parameter) the Controller that runs: ``controller`` itself, or
        ``WaypointController(controller)`` for a ControllerConfig.
    """

    mode: str
    controller: ControllerConfig | Controller = field(default_factory=ControllerConfig)
    thesis_gains: SteadyStateGains = field(default_factory=steady_state_gains)
    accel_psd: float = 0.05
    min_heading_speed_mps: float = 0.05
    gate: float = field(default_factory=gate_threshold)
    control_law: Controller = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"`mode` must be one of {', '.join(MODES)}, got {self.mode!r}")
        c = self.controller
        if isinstance(c, ControllerConfig):
            law = WaypointController(c)
        elif isinstance(c, Controller):
            law = c
            dim = getattr(c, "command_dim", None)
            if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim < 1:
                raise ValueError(f"`controller` {controller_name(c)}: `command_dim` must be a positive integer, "
                                 f"got {dim!r}")
        else:
            raise TypeError(f"`controller` must be a ControllerConfig or implement the Controller protocol "
                            f"(command_dim, initial_state, step), got {type(c).__name__}")
        object.__setattr__(self, "control_law", law)
        if not isinstance(self.thesis_gains, SteadyStateGains):
            raise TypeError(f"`thesis_gains` must be a SteadyStateGains, got {type(self.thesis_gains).__name__}")
        for name in ("accel_psd", "min_heading_speed_mps", "gate"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
                raise ValueError(f"`{name}` must be a positive number, got {v!r}")


@dataclass(frozen=True)
class OnboardState:
    """State of R rovers' onboard software. ``loop`` (thesis mode) or ``track`` (time-stamped mode)
    is the estimator's state (the other is None); ``latest_t`` (R,), ``latest_pos`` (R, 2) the newest
    fix received (NaN: none yet), ``altitude`` (R,) its z (NaN: none, or a 2-D fix); ``heading``
    (R,) the last heading estimate, rad; ``plan_state`` the waypoint progress; ``controller_state``
    the controller's own state (None, or rovers on its leading axis); ``command`` (R, command_dim)
    the last command (the built-in law's: V, ΔV); ``turned`` (R,) rad, how far the rover has turned
    (in absolute value, by its commands) since its heading was last read from its velocity (None:
    no avoidance kept it); ``escape`` the deadlock breaker's state
    (:class:`roverbed.avoidance.EscapeState`; None: no avoidance kept it); ``turned_net`` (R,) rad
    the same turn signed (its net), ``carried_s`` (R,) s how long it was carried with the wheels
    turning, ``read_doubt`` (R,) rad the doubt of the heading when it was last read (NaN: the start
    pose's) — :mod:`roverbed.avoidance.doubt` (None: no avoidance kept them); ``latest_sigma`` (R,) m
    the newest fix's standard deviation along its covariance's widest axis (NaN: none; None: not
    received yet); ``track_history`` the rover's newest fixes and its commands' sums
    (:class:`roverbed.avoidance.doubt.TrackHistory`), ``heading_source`` (R,) int8 how the last tick's
    heading was had — 0 carried on by the commands (or the start pose), 1 read from the velocity, 2
    read from the track (None: no avoidance kept them); ``actuator_state`` the avoidance's model of
    the rovers' actuation (:class:`OnboardAvoidance`; None: none kept, NaN rows: rovers not yet
    stepped)."""

    loop: ThesisLoopState | None
    track: TrackState | None
    latest_t: np.ndarray
    latest_pos: np.ndarray
    altitude: np.ndarray
    heading: np.ndarray
    plan_state: PlanState
    controller_state: object
    command: np.ndarray
    turned: np.ndarray | None = None
    escape: EscapeState | None = None
    turned_net: np.ndarray | None = None
    carried_s: np.ndarray | None = None
    read_doubt: np.ndarray | None = None
    latest_sigma: np.ndarray | None = None
    track_history: TrackHistory | None = None
    heading_source: np.ndarray | None = None
    actuator_state: np.ndarray | None = None

    def __len__(self) -> int:
        return self.heading.shape[0]


@dataclass(frozen=True)
class OnboardOutput:
    """What one tick did, per rover (R,): ``ran`` the rover ticked and had an estimate;
    ``command`` (R, command_dim) now in force (the built-in law's: V, ΔV in m/s); ``position`` (R, 2), ``velocity`` (R, 2) and
    ``heading`` (R,) the estimate used; ``heading_desired`` (rad), ``cross_track`` (m, positive
    left), ``target`` (int waypoint index), ``done`` (bool) from guidance (NaN where the controller
    has no such notion). Values of rovers that did not run are NaN (command: the previous one)."""

    ran: np.ndarray
    command: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    heading: np.ndarray
    heading_desired: np.ndarray
    cross_track: np.ndarray
    target: np.ndarray
    done: np.ndarray


@dataclass(frozen=True)
class OnboardAvoidance:
    """Collision avoidance for a batch of R rovers with wheel commands ``(V, ΔV)``: ``filter`` the
    filter's settings; ``ids`` (R,) the rovers' ids (a rover skips its own broadcast state);
    ``radius`` (R,) their footprints, m; ``width_m`` the width that turns ``ΔV`` into a turn rate;
    ``max_wheel_mps`` the wheels' limit; ``max_speed_mps`` the fastest a neighbour moves;
    ``actuator``, optional, a model of the rovers' own actuation — a vehicle (``move(state,
    command, dt)``, ``initial_state(pose)``) such as :class:`roverbed.vehicles.SkidSteer` with
    ``actuation``, ``disturbance`` off, the plain model of ``width_m`` — whose turn over each tick
    is the turn the commands count (its latency and ramps: the wheels turn after the command;
    None: at once, ``ΔV / width_m`` over the tick)."""

    filter: AvoidanceConfig
    ids: np.ndarray
    radius: np.ndarray
    width_m: float
    max_wheel_mps: float
    max_speed_mps: float
    actuator: object | None = None


def onboard_avoid(config: OnboardConfig, avoid: OnboardAvoidance, before: OnboardState, state: OnboardState,
                  out: OnboardOutput, neighbours: Neighbours, dt, goal=None) -> tuple[OnboardState, OnboardOutput]:
    """The rovers that ran in the tick ``out`` (from ``before`` to ``state``, ``dt`` (R,) s since
    each one's last tick): their heading carried on while slow (or where surer), its doubt told
    the filter, and their commands filtered against ``neighbours`` (module doc), in the state and
    the output; the others unchanged. ``goal`` (R, 2),
    optional: each rover's final waypoint, where one that has arrived keeps station and from
    where it makes way (:func:`roverbed.avoidance.safety_filter`)."""
    ran = out.ran
    if not ran.any():
        return state, out
    dt = np.broadcast_to(np.asarray(dt, dtype=float), ran.shape)
    # slow: too slow for the velocity to tell the heading, or commanded so (a rover turning where it
    # stands while its estimated velocity still decays from before would read its old heading)
    slow = ran & ((np.hypot(out.velocity[:, 0], out.velocity[:, 1]) < config.min_heading_speed_mps)
                  | (before.command[:, 0] < config.min_heading_speed_mps)) & np.isfinite(dt)
    fc = avoid.filter
    zero = np.zeros(ran.shape)
    turned0 = zero if before.turned is None else before.turned
    net0 = zero if before.turned_net is None else before.turned_net
    carried0 = zero if before.carried_s is None else before.carried_s
    # the doubt of the heading as last read; a rover not yet read has its start pose's, the assumed doubt
    read0 = np.full(ran.shape, fc.heading_error_rad) if before.read_doubt is None else \
        np.where(np.isnan(before.read_doubt), fc.heading_error_rad, before.read_doubt)
    # time carried with the wheels turning (a rover commanded to stop keeps its pose exactly)
    wheels = np.any(before.command[:, :2] != 0.0, axis=1)
    actuator_state = before.actuator_state
    if avoid.actuator is None:
        step = before.command[:, 1] / avoid.width_m * np.where(np.isfinite(dt), dt, 0.0)
    else:       # the turn the actuation made of the commands held since the last tick
        step, wheels_on, actuator_state = _actuated_turn(avoid.actuator, actuator_state, before.command[:, :2],
                                                         np.where(ran & np.isfinite(dt), dt, 0.0))
        wheels = wheels | wheels_on
    moved = np.where(wheels & np.isfinite(dt), dt, 0.0)
    derived = fc.heading_doubt == "derived"
    history, heading_source = before.track_history, before.heading_source
    if derived:
        read_now = read_doubt(fc, state.track, out.velocity, before.command[:, 1], avoid.width_m)
        kept = read0 + turn_doubt(fc, net0 + step, turned0 + np.abs(step), carried0 + moved)
        carry = slow | (fc.carry_when_surer & ran & np.isfinite(dt) & (kept < read_now))
        chord = np.zeros(ran.shape, dtype=bool)
        if fc.chord_read:
            if history is None:
                history = TrackHistory.new(ran.shape[0], fc.chord_history)
            sigma = np.full(ran.shape, np.nan) if state.latest_sigma is None else state.latest_sigma
            history = track_step(history, ran, step, moved, state.latest_t, state.latest_pos, sigma)
            c_heading, c_doubt, c_read, c_net, c_turned, c_carried = chord_read(fc, history)
            # the track's read where it is the surest of the three (min of sound bounds)
            chord = ran & (c_doubt < np.where(carry, kept, read_now))
    else:
        carry = slow
        chord = np.zeros(ran.shape, dtype=bool)
    carry = carry & ~chord
    heading = state.heading
    turn = np.where(carry, step, 0.0)
    if carry.any():
        heading = np.where(carry, (before.heading + turn + np.pi) % (2 * np.pi) - np.pi, heading)
    if chord.any():
        heading = np.where(chord, c_heading, heading)
    if carry.any() or chord.any():
        out = replace(out, heading=np.where(ran, heading, out.heading))
    turned = np.where(ran, np.where(carry, turned0 + np.abs(turn), 0.0), turned0)
    net = np.where(ran, np.where(carry, net0 + turn, 0.0), net0)
    carried = np.where(ran, np.where(carry, carried0 + moved, 0.0), carried0)
    if chord.any():
        turned, net, carried = (np.where(chord, c_turned, turned), np.where(chord, c_net, net),
                                np.where(chord, c_carried, carried))
    if derived:
        read = np.where(ran & ~carry, np.where(chord, c_read, read_now), read0)
        heading_error = np.minimum(np.pi, np.where(carry | chord, read + turn_doubt(fc, net, turned, carried), read))
        heading_source = np.zeros(ran.shape, dtype=np.int8) if heading_source is None else heading_source
        heading_source = np.where(ran, np.where(chord, 2, np.where(carry, 0, 1)), heading_source).astype(np.int8)
    else:
        read = read0
        heading_error = np.minimum(np.pi, fc.heading_error_rad + fc.turn_error_ratio * turned)
    idx = np.flatnonzero(ran)
    escape = before.escape
    detour = None
    if goal is not None and fc.stuck_s > 0:
        escape = EscapeState.new(ran.shape[0]) if escape is None else escape
        every = idx.size == ran.shape[0]                  # all ran: no rows to take and put back
        sub = escape if every else take_rows(escape, idx)
        sub = escape_update(fc, sub, out.position[idx], np.asarray(goal, dtype=float)[idx],
                            ~np.asarray(out.done[idx], dtype=bool), dt[idx])
        escape = sub if every else put_rows(escape, idx, sub)
        detour = sub.detour
    res = safety_filter(avoid.filter, avoid.ids[idx], out.position[idx], heading[idx], out.command[idx],
                        width_m=avoid.width_m, max_wheel_mps=avoid.max_wheel_mps, radius=avoid.radius[idx],
                        max_speed_mps=avoid.max_speed_mps, neighbours=neighbours,
                        driving=~np.asarray(out.done[idx], dtype=bool),
                        goal=None if goal is None else np.asarray(goal, dtype=float)[idx],
                        heading_error_rad=heading_error[idx], detour=detour)
    command = state.command.copy()
    command[idx] = res.command
    return (replace(state, command=command, heading=heading, turned=turned, turned_net=net, carried_s=carried,
                    read_doubt=read, escape=escape, track_history=history, heading_source=heading_source,
                    actuator_state=actuator_state),
            replace(out, command=command))


def _actuated_turn(actuator, actuator_state, command, dt):
    """The turn (R,) rad ``actuator`` (:class:`OnboardAvoidance`) makes of ``command`` (R, 2) held
    for ``dt`` (R,) s from ``actuator_state`` (None, or rows of NaN: rovers not yet stepped, fresh
    at rest), whether its wheels turned (R,) bool, and its state after."""
    unset = np.ones(command.shape[0], dtype=bool) if actuator_state is None else np.isnan(actuator_state).any(axis=1)
    if unset.any():
        fresh = actuator.initial_state(np.zeros((command.shape[0], 3)))
        actuator_state = fresh if actuator_state is None else np.where(unset[:, None], fresh, actuator_state)
    after = actuator.move(actuator_state, command, dt)
    turn = (after[:, 2] - actuator_state[:, 2] + np.pi) % (2 * np.pi) - np.pi
    wheels = (turn != 0.0) | np.any(after[:, :2] != actuator_state[:, :2], axis=1)
    return turn, wheels, after


def target_waypoints(plan: Plan, target) -> np.ndarray:
    """(R, 2) each rover's waypoint ``target`` (R,) of ``plan``: the goal :func:`onboard_avoid`
    keeps station at once the rover has arrived."""
    wp = plan.waypoints
    return wp[np.arange(wp.shape[0]), np.clip(np.asarray(target), 0, np.asarray(plan.count) - 1)]


def onboard_new(config: OnboardConfig, plan: Plan, start_pose) -> OnboardState:
    """Onboard state of R rovers before their first fix. ``start_pose`` (R, 3): x, y, heading as the
    operator placed them (the first leg starts at x, y; the heading seeds the heading estimate)."""
    if not isinstance(config, OnboardConfig):
        raise TypeError(f"`config` must be an OnboardConfig, got {type(config).__name__}")
    pose = np.asarray(start_pose, dtype=float)
    if pose.ndim != 2 or pose.shape[1] != 3 or pose.shape[0] != plan.waypoints.shape[0]:
        raise ValueError(f"Expected `start_pose` to have shape ({plan.waypoints.shape[0]}, 3), got {pose.shape}.")
    r = pose.shape[0]
    thesis = config.mode == "thesis"
    law = config.control_law
    try:
        memory = law.initial_state(r)
    except Exception as e:
        raise ControllerError(f"controller {controller_name(law)}: initial_state({r}) raised "
                              f"{type(e).__name__}: {e}") from e
    if memory is not None and (not isinstance(memory, np.ndarray) or memory.ndim < 1 or memory.shape[0] != r):
        raise ControllerError(f"controller {controller_name(law)}: initial_state({r}) must be None or an array of "
                              f"{r} rows, got {_describe(memory)}")
    return OnboardState(loop=thesis_loop_new(r) if thesis else None, track=None if thesis else track_new(r),
                        latest_t=np.full(r, np.nan), latest_pos=np.full((r, 2), np.nan), altitude=np.full(r, np.nan),
                        heading=pose[:, 2].copy(), plan_state=start_plan(plan, pose[:, :2]),
                        controller_state=memory, command=np.zeros((r, int(law.command_dim))),
                        latest_sigma=np.full(r, np.nan))


def onboard_join(state: OnboardState, rows, new: OnboardState) -> OnboardState:
    """The batch ``state`` with its rovers ``rows`` replaced by ``new`` (as many fresh rovers, from
    :func:`onboard_new`: a rover of a program given its first plan after the others). What the
    collision avoidance keeps per rover (``turned``, ``escape``), which a batch has once it ran and a
    fresh state has not, is made fresh for them."""
    k = len(new)
    if state.turned is not None and new.turned is None:
        new = replace(new, turned=np.zeros(k))
    for name in ("turned_net", "carried_s"):
        if getattr(state, name) is not None and getattr(new, name) is None:
            new = replace(new, **{name: np.zeros(k)})
    if state.read_doubt is not None and new.read_doubt is None:
        new = replace(new, read_doubt=np.full(k, np.nan))     # NaN: its start pose's heading (the assumed doubt)
    if state.escape is not None and new.escape is None:
        new = replace(new, escape=EscapeState.new(k))
    if state.latest_sigma is not None and new.latest_sigma is None:
        new = replace(new, latest_sigma=np.full(k, np.nan))
    if state.track_history is not None and new.track_history is None:
        new = replace(new, track_history=TrackHistory.new(k, state.track_history.t.shape[1]))
    if state.heading_source is not None and new.heading_source is None:
        new = replace(new, heading_source=np.zeros(k, dtype=np.int8))
    if state.actuator_state is not None and new.actuator_state is None:
        new = replace(new, actuator_state=np.full((k, state.actuator_state.shape[1]), np.nan))
    return put_rows(state, np.asarray(rows), new)


def onboard_receive(config: OnboardConfig, state: OnboardState, t, position, covariance, ok) -> OnboardState:
    """Deliver one fix per rover: stamps ``t`` (R,), ``position`` (R, 2|3), ``covariance``
    (R, 2|3, 2|3) m², ``ok`` (R,) bool (False: no fix for that rover now). Time-stamped mode
    updates the filter at the stamps; thesis mode only stores the newest fix for the next tick."""
    r = len(state)
    t = np.broadcast_to(np.asarray(t, dtype=float), (r,))
    pos = np.asarray(position, dtype=float)
    cov = np.asarray(covariance, dtype=float)
    ok = np.broadcast_to(np.asarray(ok, dtype=bool), (r,))
    if pos.ndim != 2 or pos.shape[0] != r or pos.shape[1] not in (2, 3):
        raise ValueError(f"Expected `position` to have shape ({r}, 2|3), got {pos.shape}.")
    if cov.shape != (r, pos.shape[1], pos.shape[1]):
        raise ValueError(f"Expected `covariance` to have shape ({r}, {pos.shape[1]}, {pos.shape[1]}), got {cov.shape}.")
    ok = ok & np.isfinite(pos[:, :2]).all(axis=1) & np.isfinite(t)
    latest_t = np.where(ok, t, state.latest_t)
    latest_pos = np.where(ok[:, None], pos[:, :2], state.latest_pos)
    altitude = np.where(ok, pos[:, 2] if pos.shape[1] == 3 else np.nan, state.altitude)
    c = cov[:, :2, :2]
    half, mean = 0.5 * (c[:, 0, 0] - c[:, 1, 1]), 0.5 * (c[:, 0, 0] + c[:, 1, 1])
    widest = np.sqrt(np.maximum(mean + np.hypot(half, c[:, 0, 1]), 0.0))     # its largest eigenvalue's root
    previous = np.full(r, np.nan) if state.latest_sigma is None else state.latest_sigma
    latest_sigma = np.where(ok & np.isfinite(widest), widest, np.where(ok, np.nan, previous))
    track = state.track
    if track is not None and ok.any():
        track, _ = update(track, t[:, None], pos[:, None, :2], cov[:, None, :2, :2], config.accel_psd,
                          valid=ok[:, None], gate=config.gate)
    return replace(state, latest_t=latest_t, latest_pos=latest_pos, altitude=altitude, track=track,
                   latest_sigma=latest_sigma)


def onboard_tick(config: OnboardConfig, plan: Plan, state: OnboardState, t_now, active=None
                 ) -> tuple[OnboardState, OnboardOutput]:
    """One control-loop call at clock ``t_now`` (scalar or (R,)) for the ``active`` (R,) rovers
    (default all): estimate, heading, the controller (module doc). Returns the new state and an
    :class:`OnboardOutput`. In a large batch with few active rovers only those are computed (a
    sub-batch: the controller is given those rows alone); otherwise everyone is and the inactive
    rovers keep their state. :class:`ControllerError` if the controller fails."""
    r = len(state)
    t_now = np.broadcast_to(np.asarray(t_now, dtype=float), (r,))
    if active is None or np.all(active):
        return _tick(config, plan, state, t_now)
    active = np.broadcast_to(np.asarray(active, dtype=bool), (r,))
    idx = np.flatnonzero(active)
    if r < _SUBBATCH_MIN or 2 * idx.size > r:
        # small or dense: compute everyone, keep the inactive rovers' old state
        new, out = _tick(config, plan, state, t_now)
        new = where_rows(active, new, state)
        nan = np.where(active, 0.0, np.nan)
        return new, replace(out, ran=out.ran & active, command=new.command, position=out.position + nan[:, None],
                            velocity=out.velocity + nan[:, None], heading=out.heading + nan,
                            heading_desired=out.heading_desired + nan, cross_track=out.cross_track + nan,
                            target=new.plan_state.target, done=new.plan_state.done)
    sub_plan = plan.rows(idx)
    sub, sub_out = _tick(config, sub_plan, take_rows(state, idx), t_now[idx])
    new = put_rows(state, idx, sub)
    ran = np.zeros(r, dtype=bool)
    ran[idx] = sub_out.ran
    return new, OnboardOutput(ran=ran, command=new.command, position=_scatter(r, idx, sub_out.position),
                              velocity=_scatter(r, idx, sub_out.velocity), heading=_scatter(r, idx, sub_out.heading),
                              heading_desired=_scatter(r, idx, sub_out.heading_desired),
                              cross_track=_scatter(r, idx, sub_out.cross_track), target=new.plan_state.target,
                              done=new.plan_state.done)


def _tick(config: OnboardConfig, plan: Plan, state: OnboardState, t_now: np.ndarray
          ) -> tuple[OnboardState, OnboardOutput]:
    """:func:`onboard_tick` for every rover of ``state``."""
    loop, track = state.loop, state.track
    if loop is not None:
        loop, tick = thesis_loop_tick(loop, t_now, state.latest_t, state.latest_pos, config.thesis_gains)
        x = tick.x_hat
        ran = tick.ran & np.isfinite(x).all(axis=1)
    else:
        # the mean of roverbed.estimation.predict (control needs no covariance): x + (t − t_f) v
        x = track.x.copy()
        x[:, 0:2] += (t_now - track.t)[:, None] * track.x[:, 2:4]
        ran = np.isfinite(x).all(axis=1)
    pos = np.where(ran[:, None], x[:, 0:2], 0.0)
    vel = np.where(ran[:, None], x[:, 2:4], 0.0)
    heading = heading_from_velocity(vel, state.heading, min_speed_mps=config.min_heading_speed_mps)
    heading = np.where(ran, heading, state.heading)
    law = config.control_law
    estimate = Estimate(t=t_now, position=pos, velocity=vel, heading=heading, altitude=state.altitude)
    try:
        step = law.step(plan, state.plan_state, estimate, state.controller_state)
    except Exception as e:
        raise ControllerError(f"controller {controller_name(law)}: step raised {type(e).__name__}: {e}") from e
    if type(law) is WaypointController:  # the built-in law's answer is right by construction
        step_command, plan_state, memory = step.command, step.plan_state, None
        heading_desired, cross_track = step.heading_desired, step.cross_track
    else:
        step_command, plan_state, memory, heading_desired, cross_track = _checked(law, step, ran, state)
    if not ran.all():
        ps = state.plan_state
        plan_state = PlanState(target=np.where(ran, plan_state.target, ps.target),
                               origin=np.where(ran[:, None], plan_state.origin, ps.origin),
                               done=np.where(ran, plan_state.done, ps.done))
        memory = where_rows(ran, memory, state.controller_state)
    command = np.where(ran[:, None], step_command, state.command)
    nan = np.where(ran, 0.0, np.nan)
    new = replace(state, loop=loop, track=track, heading=heading, plan_state=plan_state, controller_state=memory,
                  command=command)
    return new, OnboardOutput(ran=ran, command=command, position=pos + nan[:, None], velocity=vel + nan[:, None],
                              heading=heading + nan, heading_desired=heading_desired + nan,
                              cross_track=cross_track + nan, target=plan_state.target, done=plan_state.done)


class ControllerError(RuntimeError):
    """The onboard software's controller failed (it raised, or its answer is not one); the text
    names the controller and what went wrong."""


def controller_name(controller) -> str:
    """How errors name ``controller``: ``file.py:Class`` for a class loaded from a file
    (:mod:`roverbed.plugins`), ``module:Class`` otherwise."""
    cls = type(controller)
    module = sys.modules.get(cls.__module__)
    where = getattr(module, "__file__", None) if cls.__module__.startswith("roverbed_user_") else None
    return f"{Path(where).name if where else cls.__module__}:{cls.__qualname__}"


def _describe(value) -> str:
    return f"an array of shape {value.shape}" if isinstance(value, np.ndarray) else type(value).__name__


def _checked(law, step, ran: np.ndarray, state: OnboardState):
    """The controller's answer ``step`` for the rovers of ``state``, checked: (command, plan_state,
    controller state, heading_desired, cross_track), the last two NaN where it gave none."""
    r = ran.shape[0]

    def bad(what):
        return ControllerError(f"controller {controller_name(law)}: step {what}")

    if not isinstance(step, ControlStep):
        raise bad(f"returned {type(step).__name__}, not a ControlStep")
    command = step.command
    if not isinstance(command, np.ndarray) or command.dtype != float:
        command = np.asarray(command, dtype=float)
    if command.shape != (r, law.command_dim):
        raise bad(f"returned commands of shape {command.shape}, expected ({r}, {law.command_dim})")
    if not (np.isfinite(command).all(axis=1) | ~ran).all():
        raise bad("returned commands that are not finite")
    ps = step.plan_state
    if not isinstance(ps, PlanState) or np.shape(ps.target) != (r,) or np.shape(ps.origin) != (r, 2) \
            or np.shape(ps.done) != (r,):
        raise bad(f"returned a plan_state that is not a PlanState of {r} rovers")
    memory = step.state
    if (memory is None) != (state.controller_state is None) or (
            memory is not None and np.shape(memory) != np.shape(state.controller_state)):
        raise bad(f"returned a state of another shape ({_describe(memory)}) than it was given "
                  f"({_describe(state.controller_state)})")
    diag = []
    for name in ("heading_desired", "cross_track"):
        v = getattr(step, name)
        v = np.full(r, np.nan) if v is None else np.asarray(v, dtype=float)
        if v.shape != (r,):
            raise bad(f"returned {name} of shape {v.shape}, expected ({r},)")
        diag.append(v)
    return command, ps, memory, diag[0], diag[1]


def _scatter(r: int, idx: np.ndarray, values: np.ndarray) -> np.ndarray:
    """A new (r, ...) array of NaN with ``values`` at rows ``idx``."""
    out = np.full((r,) + values.shape[1:], np.nan)
    out[idx] = values
    return out


def onboard_replan(config: OnboardConfig, state: OnboardState, plan: Plan, rows, start_position=None
                   ) -> OnboardState:
    """Give rovers ``rows`` (an index array, or an (R,) bool mask) the plans of ``plan`` (the
    batch's new plan, every row) while they drive: their waypoint progress restarts (target 0,
    not done) with the first leg from where each rover is — its newest estimate, or
    ``start_position`` (R, 2) for a rover without an estimate yet — while the estimator, the
    heading, the controller's own state and the last command are kept (the rover has not moved
    because its plan changed)."""
    if not isinstance(config, OnboardConfig):
        raise TypeError(f"`config` must be an OnboardConfig, got {type(config).__name__}")
    r = len(state)
    if plan.waypoints.shape[0] != r:
        raise ValueError(f"`plan` holds {plan.waypoints.shape[0]} rovers, the state {r}")
    rows = np.asarray(rows)
    mask = rows if rows.dtype == bool else np.isin(np.arange(r), rows)
    if mask.shape != (r,):
        raise ValueError(f"Expected `rows` to be indices or a mask of shape ({r},), got {rows.shape}")
    est = state.loop.x_hat[:, 0:2] if state.loop is not None else state.track.x[:, 0:2]
    fallback = state.plan_state.origin if start_position is None else np.asarray(start_position, dtype=float)
    here = np.where(np.isfinite(est).all(axis=1)[:, None], est, fallback)
    ps = state.plan_state
    fresh = start_plan(plan, here)
    return replace(state, plan_state=PlanState(target=np.where(mask, fresh.target, ps.target),
                                               origin=np.where(mask[:, None], fresh.origin, ps.origin),
                                               done=np.where(mask, fresh.done, ps.done)))
