"""The rover's onboard software: estimator + guidance + heading control, for a batch of rovers.

Each rover does its own estimation and control (thesis 3.1.2); this module is that program's
numerical core, the same code the lockstep simulator runs and a live rover runs. Three calls::

    cfg = OnboardConfig(mode="timestamped", controller=ControllerConfig.designed(150 / 257, loop_dt=0.05))
    s = onboard_new(cfg, plan, start_pose)                     # plan: control.Plan; start_pose (R, 3)
    s = onboard_receive(cfg, s, t, position, covariance, ok)   # one fix per rover: (R,), (R, 2|3), (R, 2|3, 2|3)
    s, out = onboard_tick(cfg, plan, s, t_now, active)         # out.command (R, 2): V, ΔV in m/s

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
places the rover and tells it its heading). Guidance and the heading loop are
:func:`roverbed.control.controller_step`. A rover without an estimate yet (no fix) commands zero.
Rovers not ``active`` in a tick keep their state and their previous command.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ._batch import put_rows, take_rows, where_rows
from .control import ControllerConfig, Plan, PlanState, controller_step, heading_from_velocity, start_plan
from .estimation import (SteadyStateGains, ThesisLoopState, TrackState, gate_threshold, steady_state_gains,
                         thesis_loop_new, thesis_loop_tick, track_new, update)

__all__ = ["OnboardConfig", "OnboardState", "OnboardOutput", "onboard_new", "onboard_receive", "onboard_tick",
           "onboard_replan",
           "MODES"]

MODES = ("thesis", "timestamped")
_SUBBATCH_MIN = 64  # below this many rovers a sub-batch costs more than computing everyone


@dataclass(frozen=True)
class OnboardConfig:
    """Settings of the onboard software, shared by a batch of rovers.

    mode : "thesis" or "timestamped" (module doc); no default: a mission's is its schema's
        (:class:`roverbed.schema.mission.EstimatorSpec`).
    controller : guidance and heading-loop settings (:class:`roverbed.control.ControllerConfig`).
    thesis_gains : steady-state gains of thesis mode (default: δ = 0.2 s, Qk = 1, Rk = 0.1).
    accel_psd : acceleration spectral density of the time-stamped filter, m²/s³.
    min_heading_speed_mps : below this estimated speed the heading from velocity is not trusted.
    gate : NIS gate of the time-stamped filter (default :func:`roverbed.estimation.gate_threshold`).
    """

    mode: str
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    thesis_gains: SteadyStateGains = field(default_factory=steady_state_gains)
    accel_psd: float = 0.05
    min_heading_speed_mps: float = 0.05
    gate: float = field(default_factory=gate_threshold)

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"`mode` must be one of {', '.join(MODES)}, got {self.mode!r}")
        if not isinstance(self.controller, ControllerConfig):
            raise TypeError(f"`controller` must be a ControllerConfig, got {type(self.controller).__name__}")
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
    fix received (NaN: none yet); ``heading`` (R,) the last heading estimate, rad; ``plan_state`` the
    waypoint progress; ``command`` (R, 2) the last command (V, ΔV)."""

    loop: ThesisLoopState | None
    track: TrackState | None
    latest_t: np.ndarray
    latest_pos: np.ndarray
    heading: np.ndarray
    plan_state: PlanState
    command: np.ndarray

    def __len__(self) -> int:
        return self.heading.shape[0]


@dataclass(frozen=True)
class OnboardOutput:
    """What one tick did, per rover (R,): ``ran`` the rover ticked and had an estimate;
    ``command`` (R, 2) V, ΔV (m/s) now in force; ``position`` (R, 2), ``velocity`` (R, 2) and
    ``heading`` (R,) the estimate used; ``heading_desired`` (rad), ``cross_track`` (m, positive
    left), ``target`` (int waypoint index), ``done`` (bool) from guidance. Values of rovers that did
    not run are NaN (command: the previous one)."""

    ran: np.ndarray
    command: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    heading: np.ndarray
    heading_desired: np.ndarray
    cross_track: np.ndarray
    target: np.ndarray
    done: np.ndarray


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
    return OnboardState(loop=thesis_loop_new(r) if thesis else None, track=None if thesis else track_new(r),
                        latest_t=np.full(r, np.nan), latest_pos=np.full((r, 2), np.nan),
                        heading=pose[:, 2].copy(), plan_state=start_plan(plan, pose[:, :2]),
                        command=np.zeros((r, 2)))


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
    track = state.track
    if track is not None and ok.any():
        track, _ = update(track, t[:, None], pos[:, None, :2], cov[:, None, :2, :2], config.accel_psd,
                          valid=ok[:, None], gate=config.gate)
    return replace(state, latest_t=latest_t, latest_pos=latest_pos, track=track)


def onboard_tick(config: OnboardConfig, plan: Plan, state: OnboardState, t_now, active=None
                 ) -> tuple[OnboardState, OnboardOutput]:
    """One control-loop call at clock ``t_now`` (scalar or (R,)) for the ``active`` (R,) rovers
    (default all): estimate, heading, guidance, heading loop. Returns the new state and an
    :class:`OnboardOutput`. In a large batch with few active rovers only those are computed (a
    sub-batch); otherwise everyone is and the inactive rovers keep their state."""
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
    out, plan_state = controller_step(config.controller, plan, state.plan_state, pos, heading)
    if not ran.all():
        ps = state.plan_state
        plan_state = PlanState(target=np.where(ran, plan_state.target, ps.target),
                               origin=np.where(ran[:, None], plan_state.origin, ps.origin),
                               done=np.where(ran, plan_state.done, ps.done))
    command = np.where(ran[:, None], out.command, state.command)
    nan = np.where(ran, 0.0, np.nan)
    new = replace(state, loop=loop, track=track, heading=heading, plan_state=plan_state, command=command)
    return new, OnboardOutput(ran=ran, command=command, position=pos + nan[:, None], velocity=vel + nan[:, None],
                              heading=heading + nan, heading_desired=out.heading_desired + nan,
                              cross_track=out.cross_track + nan, target=plan_state.target, done=plan_state.done)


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
    heading and the last command are kept (the rover has not moved because its plan changed)."""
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
