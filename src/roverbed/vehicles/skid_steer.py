"""The ActivMedia P3-AT as a skid-steer vehicle (thesis 2.3.1, 2.3.2, 3.1.1).

Kinematics (eq. 2.14–2.20): the right and left sides run at ``V + ΔV/2`` and ``V − ΔV/2``;
the centre moves at ``V`` and turns at ``θ̇ = ΔV / L``. ``ΔV = V_right − V_left``, so a positive
differential turns counter-clockwise (heading is measured counter-clockwise from +x).

Two models of ``L``:

* **plain** — the thesis's model, ``θ̇ = ΔV / L`` with one constant width (0.4 m as measured, or
  the identified 150/257 m of eq. 2.23).
* **slip** — the tyres skid, so the rover turns as if it were wider than its 0.4 m track. The
  effective width is ``L_eff = L_track · χ · (1 + ε_run)`` with the expansion factor

      χ(V, ω_k) = min(χ_max, 1 + (χ_ref − 1) · max(0, 1 + k_v (|V|/V_ref − 1) + k_ω (|ω_k|/ω_ref − 1))),

  ``ω_k = ΔV / L_track`` the kinematic turn rate, ``χ_ref = (150/257)/0.4`` the thesis's value at
  its identification point (V_ref = 0.259 m/s, ΔV_ref = 60 mm/s). Faster and tighter turns skid
  more (``k_v``, ``k_ω`` > 0), the direction found for the P3-AT by Mandow et al., "Experimental
  kinematics for wheeled skid-steer mobile robots", IROS 2007 (ICR expansion factor ≈ 1.5).
  Each run also draws a width scatter ``ε_run`` (floor and tyre condition) and a wheel-speed
  scale ``η_run`` (tyre radius, longitudinal slip) once, in :meth:`SkidSteer.initial_state`.
  Together they make a circle test scatter as the thesis's Figure 2-9 does: no clean trend of
  ω against ΔV, observed speeds a few per cent off the commanded one (0.271 vs 0.259 m/s).

* **icr** — a physically based model (thesis future work 4.2.1): the wheel tracks' instantaneous
  centres of rotation (ICRs; Mandow et al., IROS 2007) from a quasi-static lateral-friction
  balance. Four wheels at ``(±l/2, ±B/2)`` (wheelbase ``l``, track ``B``), equal loads, Coulomb
  friction ``μ_long`` along and ``μ_lat`` across each tyre: the longitudinal forces balance when
  the two sides slip equally and oppositely (so ``V = (V_r + V_l)/2``), the moment balances when
  each side's longitudinal slip is ``k ω (l/2)²/(B/2)`` (``k = μ_lat/μ_long``), which puts the
  tracks' ICRs at ``±(B/2)(1 + k (l/B)²)``: the rover turns with ``θ̇ = ΔV / L_icr``,
  ``L_icr = B (1 + k (l/B)²)`` (:attr:`P3ATParams.icr_width_m`: 0.580 m for the P3-AT's 0.4 m
  track and 0.268 m wheelbase, within 0.7 % of the thesis's identified 150/257 m), at any speed
  — Coulomb friction has no scale. The per-run scatter ``ε_run`` scales it as it does the slip
  model's width (floor and tyre condition).

Actuation (``actuation=True``; off: the wheels take each command at once, the thesis's model).
A command reaches the wheels ``latency_s`` after it is given (a queue of up to four commands in
transit in the state; a fifth pushes the oldest through early). The firmware ramps its set
points towards it — ``V`` at ``accel_mps2`` away from zero and ``decel_mps2`` towards it, ``ΔV``
at ``rot_accel_radps2``/``rot_decel_radps2`` times the effective width (ARCOS's translational and
rotational profiles) — and each side's speed loop follows its ramped set point as a first-order
lag of ``speed_loop_time_s``. Over a step the ramps and the lag are integrated in closed form
(each ends exactly where it ends); the pose moves on arcs of the exact mean speed and turn rate
over substeps of at most :data:`MAX_SUBSTEP_S` while the speeds change (one arc when they do
not). A stop from ``V`` covers ``V (τ + T) + V²/(2a)`` (latency ``τ``, lag ``T``, deceleration
``a``): 0.104 m from 0.25 m/s with the P3-AT's ramps (0.129 m with 0.05 s of latency and lag). The actuation is carried by the motion
itself (``move``), deterministically; state columns 7–13 are the ramped set points ``V, ΔV``, the
speed loop's outputs ``V, ΔV``, the command at the wheels ``V, ΔV`` and the number of commands
in transit, then four ``(V, ΔV, time to go)`` slots (``(B, 26)``).

The on-board speed loop (2.3.1) holds each side within about 3 mm/s of its command: each side's
error is an Ornstein–Uhlenbeck process (std ``wheel_speed_error_std_mps``, correlation time
``wheel_speed_error_time_s``, clipped at ``wheel_speed_error_max_mps``), constant over a step;
a side commanded to zero speed stands still, and a rover commanded to stop (``V = ΔV = 0``) keeps
its pose exactly: its wheel errors do not make it creep.

Integration over a step is exact for wheel speeds held constant: a circular arc, whose chord is
``V·dt·sinc(Δθ/2)`` along ``θ + Δθ/2`` — the straight line is its ``Δθ → 0`` limit, with no
division by the turn rate. The :class:`~roverbed.vehicles.Vehicle` protocol's two halves of a
step: :meth:`SkidSteer.move` (the arc, wheel errors held) and :meth:`SkidSteer.evolve` (the
wheel errors' step, pose held); :meth:`SkidSteer.step` is both in one compiled kernel.

State columns (``(B, 7)``; 26 with actuation): ``x, y, heading, err_right, err_left, width_scale,
speed_scale``.
Command columns (``(B, 2)``): ``V, ΔV`` in m/s.
"""

from __future__ import annotations

from dataclasses import dataclass

import math

import numpy as np

from ..drivers.arcos import Config as _ArcosConfig
from ._base import CommandLimits, as_batch
from ._kernel import ACT, QUEUE, QUEUE_SLOTS, actuated_move_kernel, skid_steer_kernel

__all__ = ["P3AT", "P3ATParams", "SkidSteer", "clamp_wheel_command", "integrate_arc", "wrap_angle"]

X, Y, HEADING, ERR_RIGHT, ERR_LEFT, WIDTH_SCALE, SPEED_SCALE = range(7)
SET_V, SET_DV, OUT_V, OUT_DV, TARGET_V, TARGET_DV, QUEUED = range(ACT, ACT + 7)
MODELS = ("slip", "plain", "icr")
_MODEL_CODE = {"plain": 0, "slip": 1, "icr": 2}   # the kernels' codes
_ARCOS = _ArcosConfig()
MAX_SUBSTEP_S = 0.01
"""The longest substep over which the actuated vehicle's wheel speeds are averaged while they
change (their integrals are exact; the pose's error is of second order in it)."""


def wrap_angle(angle):
    """Angles wrapped to ``[-π, π)``; same shape as the input."""
    return (np.asarray(angle, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class P3ATParams:
    """The P3-AT's numbers, each defined here once.

    track_width_m : 0.40 m, the measured width (2.3.2).
    effective_width_m : 150/257 m ≈ 0.584 m, identified by the circle test (eq. 2.23).
    max_wheel_speed_mps : 0.7 m/s on a level floor (3.1.1).
    nominal_speed_mps : 0.25 m/s (2.3.1).
    wheel_speed_error_max_mps : 3 mm/s, the largest fluctuation seen on the encoders (2.3.1).
    wheel_speed_error_std_mps, wheel_speed_error_time_s : the speed loop's error process (assumed).
    slip_ref_speed_mps, slip_ref_differential_mps : the thesis's identification point (2.3.2).
    slip_speed_gain, slip_turn_gain : ``k_v``, ``k_ω`` of the slip model (assumed, see module doc).
    slip_max_expansion : ``χ_max``, the cap on the expansion factor (assumed).
    slip_run_std : std of the per-run effective-width scatter ``ε_run`` (assumed).
    speed_scale_run_std : std of the per-run wheel-speed scale ``η_run`` (assumed).
    body_length_m, body_width_m : the body's outline, 0.508 m × 0.497 m (the Pioneer 3-AT's
        specification by its maker, ActivMedia/MobileRobots: 50.8 cm long, 49.7 cm wide, tyres
        included); :attr:`footprint_radius_m` is the radius of the circle around it.
    accel_mps2, decel_mps2 : the translational acceleration and deceleration limits, 0.3 m/s²
        each: the firmware's defaults for the P3-AT (ARCOS ``TransAccel``/``TransDecel`` 300 mm/s²,
        :class:`roverbed.drivers.arcos.Config`).
    rot_accel_radps2, rot_decel_radps2 : the rotational ones, 100 deg/s² each (ARCOS
        ``RotAccel``/``RotDecel``); the differential ``ΔV`` ramps at this times
        ``effective_width_m`` (1.02 m/s²): the firmware turns a rotation into wheel speeds with its
        DiffConvFactor, 2/0.0034 mm = 0.588 m, the identified width within 1 %
        (:mod:`roverbed.drivers.p3at`, which commands it so).
    speed_loop_time_s : the first-order time constant of each side's speed loop behind the ramp,
        0 s by default: no figure for the P3-AT's PID loop is at hand, so none is assumed (a mission
        may give one; 0.05 s adds ``V·T`` = 12.5 mm to a stop from 0.25 m/s).
    latency_s : fix-to-wheels latency of a command beyond the loop's own, 0 s by default: no
        measured figure is at hand (a mission may give one — an onboard computation plus a serial
        packet to the microcontroller; 0.05 s adds ``V·τ`` = 12.5 mm to a stop from 0.25 m/s). With
        0.05 s of each the thesis configuration is underdamped: its 45° line settles in 17 s, not the
        thesis's 4 s (README), so values that large are not the thesis's rover.
    wheelbase_m : axle to axle, 0.268 m (assumed: the figure quoted for the Pioneer 3-AT; not
        checked against a drawing here); the lateral-friction model's ICR width (``model="icr"``)
        moves by ``2·wheelbase/track`` = 1.34 m per m of it.
    lateral_friction_ratio : ``μ_lateral/μ_longitudinal`` of the tyres in the lateral-friction model,
        1 (isotropic Coulomb friction, assumed).
    """

    track_width_m: float = 0.40
    effective_width_m: float = 150.0 / 257.0
    max_wheel_speed_mps: float = 0.7
    nominal_speed_mps: float = 0.25
    wheel_speed_error_max_mps: float = 0.003
    wheel_speed_error_std_mps: float = 0.001
    wheel_speed_error_time_s: float = 0.5
    slip_ref_speed_mps: float = 0.259
    slip_ref_differential_mps: float = 0.060
    slip_speed_gain: float = 0.3
    slip_turn_gain: float = 0.15
    slip_max_expansion: float = 2.0
    slip_run_std: float = 0.05
    speed_scale_run_std: float = 0.03
    body_length_m: float = 0.508
    body_width_m: float = 0.497
    accel_mps2: float = _ARCOS.trans_accel / 1000.0
    decel_mps2: float = _ARCOS.trans_decel / 1000.0
    rot_accel_radps2: float = math.radians(_ARCOS.rot_accel)
    rot_decel_radps2: float = math.radians(_ARCOS.rot_decel)
    speed_loop_time_s: float = 0.0
    latency_s: float = 0.0
    wheelbase_m: float = 0.268
    lateral_friction_ratio: float = 1.0

    @property
    def icr_width_m(self) -> float:
        """The lateral-friction model's effective width: the distance between the wheel tracks'
        instantaneous centres of rotation, ``B (1 + k (l/B)²)`` with ``B`` the track, ``l`` the
        wheelbase and ``k`` the friction ratio (module doc; 0.580 m for the P3-AT)."""
        b, l = self.track_width_m, self.wheelbase_m
        return b * (1.0 + self.lateral_friction_ratio * (l / b) ** 2)

    @property
    def footprint_radius_m(self) -> float:
        """The radius of the circle about the centre that holds the body's outline: half its
        diagonal, ``hypot(length, width) / 2`` (0.355 m for the P3-AT)."""
        return 0.5 * float(np.hypot(self.body_length_m, self.body_width_m))

    def __post_init__(self):
        for name, value in vars(self).items():
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"`{name}` must be a finite non-negative number, got {value!r}")
        for name in ("track_width_m", "effective_width_m", "max_wheel_speed_mps", "slip_ref_speed_mps",
                     "slip_ref_differential_mps", "wheel_speed_error_time_s", "body_length_m", "body_width_m",
                     "accel_mps2", "decel_mps2", "rot_accel_radps2", "rot_decel_radps2"):
            if getattr(self, name) <= 0:
                raise ValueError(f"`{name}` must be positive, got {getattr(self, name)!r}")


P3AT = P3ATParams()
"""The thesis's P3-AT."""


def integrate_arc(pose, speed, turn_rate, dt: float) -> np.ndarray:
    """Exact pose after ``dt`` seconds at constant speed and turn rate (a circular arc).

    pose : (B, 3) x, y, heading. speed, turn_rate : (B,) or scalars, m/s and rad/s.
    Returns (B, 3); the heading is wrapped to ``[-π, π)``. Safe at ``turn_rate = 0``
    (the straight line), via ``sinc``.
    """
    pose = as_batch(pose, "pose", 3)
    v = np.broadcast_to(np.asarray(speed, dtype=float), pose.shape[:1])
    w = np.broadcast_to(np.asarray(turn_rate, dtype=float), pose.shape[:1])
    half = 0.5 * w * dt
    chord = v * dt * np.sinc(half / np.pi)  # 2 (v/ω) sin(ωdt/2), continuous at ω = 0
    mid = pose[:, 2] + half
    out = np.empty_like(pose)
    out[:, 0] = pose[:, 0] + chord * np.cos(mid)
    out[:, 1] = pose[:, 1] + chord * np.sin(mid)
    out[:, 2] = wrap_angle(pose[:, 2] + 2.0 * half)
    return out


def clamp_wheel_command(speed, differential, max_wheel_speed: float, max_differential: float = np.inf):
    """Clamp ``(V, ΔV)`` as the robot does: ``|ΔV| ≤ max_differential``, then each side
    ``V ± ΔV/2`` to ``±max_wheel_speed``. Returns ``(right, left)`` wheel speeds, each (B,)."""
    dv = np.clip(np.asarray(differential, dtype=float), -max_differential, max_differential)
    v = np.asarray(speed, dtype=float)
    right = np.clip(v + 0.5 * dv, -max_wheel_speed, max_wheel_speed)
    left = np.clip(v - 0.5 * dv, -max_wheel_speed, max_wheel_speed)
    return right, left


class SkidSteer:
    """A batch of skid-steer rovers (default: the P3-AT with tyre slip and speed-loop errors).

    Parameters
    ----------
    params : P3ATParams
    slip : bool, keyword-only
        True: the slip model (module doc). False: the plain model ``θ̇ = ΔV / width_m``.
    model : "slip", "plain" or "icr", keyword-only
        The model by name (overrides ``slip``).
    actuation : bool, keyword-only
        Latency, acceleration limits and the speed loop's lag (module doc); False: the wheels take
        each command at once.
    width_m : float, optional, keyword-only
        The plain model's width; default ``params.effective_width_m``. Ignored when ``slip``.
    disturbance : bool, keyword-only
        Wheel-speed errors of the on-board speed loop and, with ``slip``, the per-run scatter.
        When True, ``step`` and ``initial_state`` need an ``rng``.

    Examples
    --------
    >>> car = SkidSteer(slip=False, disturbance=False, width_m=0.5)
    >>> s = car.initial_state([[0.0, 0.0, 0.0]])
    >>> s = car.step(s, [[0.25, 0.1]], 1.0)   # one second on an arc of radius 1.25 m
    >>> s.shape
    (1, 7)
    """

    state_dim = 7       # with ``actuation``: 26 (module doc)
    command_dim = 2

    def __init__(self, params: P3ATParams = P3AT, *, slip: bool = True, width_m: float | None = None,
                 disturbance: bool = True, model: str | None = None, actuation: bool = False):
        if not isinstance(params, P3ATParams):
            raise TypeError(f"`params` must be a P3ATParams, got {type(params).__name__}")
        if width_m is not None and not (np.isfinite(width_m) and width_m > 0):
            raise ValueError(f"`width_m` must be a positive number, got {width_m!r}")
        if model is not None and model not in MODELS:
            raise ValueError(f"`model` must be one of {', '.join(MODELS)}, got {model!r}")
        self.params = params
        self.model = model if model is not None else ("slip" if slip else "plain")
        self.slip = self.model == "slip"
        self.width_m = float(params.effective_width_m if width_m is None else width_m)
        self.disturbance = bool(disturbance)
        self.actuation = bool(actuation)
        self.state_dim = QUEUE + 3 * QUEUE_SLOTS if self.actuation else 7

    def actuation_model(self, width_m: float) -> SkidSteer | None:
        """This vehicle's actuation on its own — latency, ramps, speed loop, no disturbance — on the
        plain model of ``width_m``: what a rover's software knows of how its wheels follow its
        commands (None: no actuation, the wheels take each command at once)."""
        if not self.actuation:
            return None
        return SkidSteer(self.params, model="plain", width_m=width_m, disturbance=False, actuation=True)

    def __repr__(self) -> str:
        model = f"plain, width {self.width_m:.4g} m" if self.model == "plain" else self.model
        act = ", actuation" if self.actuation else ""
        return f"SkidSteer({model}, disturbance={self.disturbance}{act})"

    @property
    def limits(self) -> CommandLimits:
        return CommandLimits(self.params.max_wheel_speed_mps)

    @property
    def footprint_radius_m(self) -> float:
        """The body's footprint, a circle about the centre (:attr:`P3ATParams.footprint_radius_m`), m."""
        return self.params.footprint_radius_m

    def initial_state(self, pose, rng: np.random.Generator | None = None) -> np.ndarray:
        """State ``(B, 7)`` at poses ``(B, 3)``. With ``disturbance``, draws each rover's wheel errors
        (stationary) and, with ``slip``, its run scatter from ``rng``."""
        pose = as_batch(pose, "pose", 3)
        b = pose.shape[0]
        state = np.zeros((b, self.state_dim))
        state[:, :3] = pose
        state[:, HEADING] = wrap_angle(pose[:, 2])
        state[:, WIDTH_SCALE] = 1.0
        state[:, SPEED_SCALE] = 1.0
        if self.disturbance:
            rng = _need_rng(rng)
            p = self.params
            state[:, [ERR_RIGHT, ERR_LEFT]] = np.clip(rng.normal(0.0, p.wheel_speed_error_std_mps, (b, 2)),
                                                      -p.wheel_speed_error_max_mps, p.wheel_speed_error_max_mps)
            if self.model != "plain":
                state[:, WIDTH_SCALE] = 1.0 + p.slip_run_std * rng.standard_normal(b)
                state[:, SPEED_SCALE] = 1.0 + p.speed_scale_run_std * rng.standard_normal(b)
        return state

    def effective_width(self, speed, differential, width_scale=1.0) -> np.ndarray:
        """The width the rover turns with, ``L_eff`` (m), for wheel commands ``V``, ``ΔV`` (B,)."""
        v = np.abs(np.asarray(speed, dtype=float))
        dv = np.asarray(differential, dtype=float)
        if self.model == "plain":
            return np.full(np.broadcast(v, dv).shape, self.width_m)
        p = self.params
        if self.model == "icr":
            return p.icr_width_m * np.broadcast_to(np.asarray(width_scale, dtype=float), np.broadcast(v, dv).shape)
        chi_ref = p.effective_width_m / p.track_width_m
        g = (1.0 + p.slip_speed_gain * (v / p.slip_ref_speed_mps - 1.0)
             + p.slip_turn_gain * (np.abs(dv) / p.slip_ref_differential_mps - 1.0))
        chi = np.minimum(1.0 + (chi_ref - 1.0) * np.maximum(g, 0.0), max(p.slip_max_expansion, 1.0))
        return p.track_width_m * chi * np.asarray(width_scale, dtype=float)

    def motion(self, state, command) -> tuple[np.ndarray, np.ndarray]:
        """Forward speed (m/s) and turn rate (rad/s), each (B,), that ``command`` gives in ``state``."""
        return self._motion(*self._batch(state, command))

    def _batch(self, state, command) -> tuple[np.ndarray, np.ndarray]:
        state = as_batch(state, "state", self.state_dim)
        command = as_batch(command, "command", self.command_dim)
        if command.shape[0] != state.shape[0]:
            raise ValueError(f"`command` has {command.shape[0]} rows, `state` has {state.shape[0]}")
        return state, command

    def _motion(self, state, command) -> tuple[np.ndarray, np.ndarray]:
        right, left = clamp_wheel_command(command[:, 0], command[:, 1], self.params.max_wheel_speed_mps)
        # the speed loop's error rides on a moving wheel; a wheel commanded to stop stays put
        right = (right + np.where(right != 0, state[:, ERR_RIGHT], 0.0)) * state[:, SPEED_SCALE]
        left = (left + np.where(left != 0, state[:, ERR_LEFT], 0.0)) * state[:, SPEED_SCALE]
        v = 0.5 * (right + left)
        dv = right - left
        return v, dv / self.effective_width(v, dv, state[:, WIDTH_SCALE])

    def move(self, state, command, dt) -> np.ndarray:
        """Poses after ``dt`` s (a float or ``(B,)``) on the exact arcs of commands ``(B, 2)`` = (V, ΔV),
        the wheel errors and run scatter held; returns ``(B, 7)``. No random draws. A rover
        commanded to stop keeps its pose exactly."""
        state, command = self._batch(state, command)
        dt = np.asarray(dt, dtype=float)
        if dt.shape not in ((), state.shape[:1]) or not 0.0 <= dt.min() <= dt.max() < np.inf:  # NaN fails too
            raise ValueError(f"`dt` must be finite non-negative numbers, one or one per vehicle, got {dt!r}")
        if self.actuation:
            return self._actuated_move(state, command, np.broadcast_to(dt, state.shape[:1]))
        v, w = self._motion(state, command)
        out = state.copy()
        out[:, :3] = integrate_arc(state[:, :3], v, w, dt)
        if not command.all():  # some zero: rovers commanded to stop keep their pose
            still = ~command.any(axis=1)
            out[still, :3] = state[still, :3]
        return out

    def evolve(self, state, command, dt: float, rng: np.random.Generator | None = None) -> np.ndarray:
        """The wheel errors' exact Ornstein–Uhlenbeck step over ``dt`` s (with ``disturbance``; its
        draws from ``rng``), the pose held; returns ``(B, 7)``. The errors do not depend on ``command``."""
        state, command, dt, noise, a = self._prepare(state, command, dt, rng)
        out = state.copy()
        if self.disturbance:
            m = self.params.wheel_speed_error_max_mps
            errors = a * state[:, ERR_RIGHT:ERR_LEFT + 1] + noise
            out[:, ERR_RIGHT:ERR_LEFT + 1] = np.minimum(np.maximum(errors, -m), m)
        return out

    def step(self, state, command, dt: float, rng: np.random.Generator | None = None) -> np.ndarray:
        """Advance ``(B, 7)`` states by ``dt`` s with commands ``(B, 2)`` = (V, ΔV) held; returns ``(B, 7)``.

        The pose moves on the exact arc (eq. 2.20 integrated); the wheel errors then take one exact
        Ornstein–Uhlenbeck step (with ``disturbance``). Compiled; :meth:`step_reference` is the
        same computation in plain numpy, :meth:`move` then :meth:`evolve`."""
        if self.actuation:
            return self.evolve(self.move(state, command, dt), command, dt, rng)
        state, command, dt, noise, a = self._prepare(state, command, dt, rng)
        p = self.params
        return skid_steer_kernel(np.ascontiguousarray(state), np.ascontiguousarray(command), dt, noise,
                                 self.disturbance, a, p.wheel_speed_error_max_mps, _MODEL_CODE[self.model],
                                 self.width_m, p.track_width_m, p.effective_width_m / p.track_width_m,
                                 p.slip_speed_gain, p.slip_turn_gain, p.slip_ref_speed_mps,
                                 p.slip_ref_differential_mps, max(p.slip_max_expansion, 1.0), p.icr_width_m,
                                 p.max_wheel_speed_mps)

    def _actuated_move(self, state, command, dt) -> np.ndarray:
        p = self.params
        return actuated_move_kernel(np.ascontiguousarray(state), np.ascontiguousarray(command),
                                    np.ascontiguousarray(dt, dtype=float), _MODEL_CODE[self.model], self.width_m, p.track_width_m,
                                    p.effective_width_m / p.track_width_m, p.slip_speed_gain, p.slip_turn_gain,
                                    p.slip_ref_speed_mps, p.slip_ref_differential_mps, max(p.slip_max_expansion, 1.0),
                                    p.icr_width_m, p.max_wheel_speed_mps, p.accel_mps2, p.decel_mps2,
                                    p.rot_accel_radps2 * p.effective_width_m, p.rot_decel_radps2 * p.effective_width_m,
                                    p.speed_loop_time_s, p.latency_s, MAX_SUBSTEP_S)

    def wheel_speeds(self, state) -> np.ndarray:
        """(B, 2): the speed loop's output ``V, ΔV`` (m/s) of an actuated vehicle, before the speed-loop
        errors and the run's speed scale (zeros for a vehicle without ``actuation``)."""
        state = as_batch(state, "state", self.state_dim)
        if not self.actuation:
            return np.zeros((state.shape[0], 2))
        return state[:, [OUT_V, OUT_DV]].copy()

    def step_reference(self, state, command, dt: float, rng: np.random.Generator | None = None) -> np.ndarray:
        """:meth:`step` composed from :meth:`move` and :meth:`evolve` (numpy)."""
        if not (np.isfinite(dt) and dt >= 0):
            raise ValueError(f"`dt` must be a finite non-negative number, got {dt!r}")
        return self.evolve(self.move(state, command, dt), command, dt, rng)

    def _prepare(self, state, command, dt, rng):
        if not (np.isfinite(dt) and dt >= 0):
            raise ValueError(f"`dt` must be a finite non-negative number, got {dt!r}")
        state, command = self._batch(state, command)
        p = self.params
        a = float(np.exp(-dt / p.wheel_speed_error_time_s))
        if self.disturbance:
            rng = _need_rng(rng)
            noise = rng.standard_normal((state.shape[0], 2)) * (p.wheel_speed_error_std_mps * np.sqrt(1.0 - a * a))
        else:
            noise = np.zeros((0, 2))
        return state, command, float(dt), noise, a


def _need_rng(rng) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise TypeError("`rng` must be a numpy.random.Generator when the vehicle's disturbance is on "
                        f"(got {type(rng).__name__}); pass disturbance=False for a noise-free vehicle")
    return rng
