"""Heading control of a skid-steer rover and its design (thesis 2.3.2, eq. 2.21–2.23, Figures 2-11 to 2-14).

The plant from the wheel differential to the cross-track error is ``d/ΔV = V / (L s²)`` (eq. 2.22):
``θ̇ = ΔV/L`` and ``ḋ = V sin(θ − θ_ref) ≈ V (θ − θ_ref)``. The PD controller
``H(s) = K_v (s + α)`` acting on ``−d`` closes the loop with the characteristic polynomial

    L s² + V K_v (s + α) = 0.

Cascade form. With ``ḋ = V (θ − θ_ref)``, the PD law ``ΔV = −K_v (ḋ + α d)`` is exactly

    ΔV = K_v V (θ_d − θ),   θ_d = θ_ref − d / (τ V),   τ = 1/α,

a proportional heading loop (gain ``K_v V``, m/s per rad) under the ground-track guidance law of
eq. 2.31, with cross-track error ``d`` positive LEFT of the path and heading counter-clockwise. The
thesis prints ``θ_ref + d/(τV)``; with its stated sign of ``d`` that would steer away from the path.
(Its eq. 2.27 takes the sign from ``det[p, r]``, which is negative on the left, so the printed
formulas taken together do steer back; roverbed uses the stated convention and the minus sign.)

Design by pole placement (:func:`design_pd`): closed-loop poles ``p1, p2`` give
``V K_v / L = −(p1 + p2)`` and ``V K_v α / L = p1 p2``. The thesis's double pole at −1 rad/s gives
``α = 0.5`` and ``K_v = 2L/V``: 4.8 for L = 0.6 m (the thesis's number), 4.67 for L = 150/257 m,
at V = 0.25 m/s. :func:`design_pd_discrete` places the poles of the loop sampled at ``dt`` with a
zero-order hold (``z = exp(s dt)``).

Limits and windup: :func:`heading_command` keeps ``V`` and limits ``ΔV`` to the margin the wheels
leave (``|V ± ΔV/2| ≤ v_max``) and to a differential limit. The controller holds no integrator and
differentiates nothing (the derivative term is the heading), so saturation cannot wind up and a
step in ``θ_d`` gives no derivative kick.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..vehicles.skid_steer import wrap_angle

THESIS_KV = 4.8
"""The thesis's heading gain K_v (2.3.2: the double pole at −1 rad/s for L = 0.6 m at 0.25 m/s)."""
THESIS_KP = 2.4
"""The thesis's K_p = K_v·α with α = 0.5 (τ = K_v/K_p = 2 s)."""

__all__ = ["THESIS_KV", "THESIS_KP", "PDGains", "closed_loop_poles", "design_pd", "design_pd_discrete", "discrete_closed_loop_poles",
           "heading_command", "initial_condition_response", "root_locus", "settling_time", "step_response"]


@dataclass(frozen=True)
class PDGains:
    """PD gains ``H(s) = kv (s + alpha)``; ``kp = kv·alpha`` (the thesis's K_p); ``tau_s = 1/alpha``
    is the ground-track time constant of the equivalent cascade."""

    kv: float
    alpha: float

    @property
    def kp(self) -> float:
        return self.kv * self.alpha

    @property
    def tau_s(self) -> float:
        return 1.0 / self.alpha


def _positive(value, name: str) -> float:
    v = float(value)
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"`{name}` must be a positive number, got {value!r}")
    return v


def _two_poles(poles) -> np.ndarray:
    p = np.asarray(poles, dtype=complex).ravel()
    if p.size != 2:
        raise ValueError(f"Expected `poles` to hold 2 poles, got {p.size}")
    if abs(p[0].imag + p[1].imag) > 1e-12 * max(1.0, abs(p[0])) or (p[0].imag != 0 and abs(p[0] - np.conj(p[1])) > 1e-9):
        raise ValueError(f"`poles` must be real or a conjugate pair, got {p.tolist()}")
    return p


def design_pd(poles, width_m: float, speed_mps: float) -> PDGains:
    """Gains placing the closed-loop poles of ``L s² + V K_v (s + α)`` at ``poles`` (2 poles, rad/s,
    real or a conjugate pair, in the left half plane).

    ``K_v = −(p1 + p2) L / V``, ``α = p1 p2 / (−(p1 + p2))``. Example: ``design_pd([-1, -1], 0.6, 0.25)``
    gives ``kv = 4.8, alpha = 0.5`` (thesis 2.3.2)."""
    p = _two_poles(poles)
    L, V = _positive(width_m, "width_m"), _positive(speed_mps, "speed_mps")
    s1, s0 = -(p[0] + p[1]).real, (p[0] * p[1]).real
    if s1 <= 0 or s0 <= 0:
        raise ValueError(f"`poles` must lie in the open left half plane, got {p.tolist()}")
    return PDGains(kv=s1 * L / V, alpha=s0 / s1)


def closed_loop_poles(gains: PDGains, width_m, speed_mps) -> np.ndarray:
    """Roots of ``L s² + V K_v (s + α)``; width and speed may be arrays (B,): returns (..., 2) complex,
    ordered by increasing real part."""
    L = np.asarray(width_m, dtype=float)
    V = np.asarray(speed_mps, dtype=float)
    b1 = V * gains.kv / L
    b0 = b1 * gains.alpha
    return _quadratic_roots(b1, b0)


def _quadratic_roots(b1, b0) -> np.ndarray:
    """Roots of s² + b1 s + b0 (broadcast), (..., 2) complex."""
    disc = np.sqrt(np.asarray(b1 * b1 - 4.0 * b0, dtype=complex))
    return np.stack([(-b1 - disc) / 2.0, (-b1 + disc) / 2.0], axis=-1)


def root_locus(width_m: float, speed_mps: float, alpha: float, kv) -> np.ndarray:
    """Closed-loop poles for gains ``kv`` (K,) of ``G(s)H(s) = V/(L s²) · K_v (s + α)`` (Figure 2-13):
    (K, 2) complex. The branches leave the double pole at 0 on a circle of radius α about −α and
    rejoin the real axis at −2α, where ``K_v = 4 α L / V``."""
    L, V, a = _positive(width_m, "width_m"), _positive(speed_mps, "speed_mps"), _positive(alpha, "alpha")
    b1 = V * np.asarray(kv, dtype=float).ravel() / L
    return _quadratic_roots(b1, b1 * a)


def _zoh_double_integrator(gain: float, dt: float):
    """ZOH discretisation of ``d'' = gain·u`` with state ``[d, ḋ]``: (Φ, Γ)."""
    phi = np.array([[1.0, dt], [0.0, 1.0]])
    gam = gain * np.array([0.5 * dt * dt, dt])
    return phi, gam


def design_pd_discrete(poles, width_m: float, speed_mps: float, dt: float) -> PDGains:
    """Gains placing the poles of the loop sampled every ``dt`` s (zero-order hold, state and command
    at the same instant) at ``z = exp(p dt)`` for the continuous ``poles`` (Ackermann's formula on
    the ZOH double integrator of eq. 2.22). Tends to :func:`design_pd` as ``dt → 0``."""
    p = _two_poles(poles)
    L, V, T = _positive(width_m, "width_m"), _positive(speed_mps, "speed_mps"), _positive(dt, "dt")
    phi, gam = _zoh_double_integrator(V / L, T)
    z = np.exp(p * T)
    c1, c0 = -(z[0] + z[1]).real, (z[0] * z[1]).real
    delta = phi @ phi + c1 * phi + c0 * np.eye(2)
    ctrb = np.column_stack([gam, phi @ gam])
    k = np.array([0.0, 1.0]) @ np.linalg.solve(ctrb, delta)     # u = −k·[d, ḋ] = −K_v (ḋ + α d)
    if k[1] <= 0 or k[0] <= 0:
        raise ValueError(f"`poles` {p.tolist()} need non-positive gains at dt = {T:g} s")
    return PDGains(kv=float(k[1]), alpha=float(k[0] / k[1]))


def discrete_closed_loop_poles(gains: PDGains, width_m: float, speed_mps: float, dt: float) -> np.ndarray:
    """Eigenvalues (2,) of the ZOH-sampled closed loop ``Φ − Γ K`` (z-plane)."""
    L, V, T = _positive(width_m, "width_m"), _positive(speed_mps, "speed_mps"), _positive(dt, "dt")
    phi, gam = _zoh_double_integrator(V / L, T)
    k = np.array([gains.kv * gains.alpha, gains.kv])
    return np.linalg.eigvals(phi - np.outer(gam, k))


def step_response(gains: PDGains, width_m: float, speed_mps: float, t) -> np.ndarray:
    """Cross-track response (t.shape,) of the continuous loop to a unit step of the commanded
    cross-track (Figure 2-14): ``T(s) = V K_v (s + α) / (L s² + V K_v (s + α))``, via scipy.signal.
    For a double pole at −1 with α = 0.5: ``y = 1 − e^{−t} + t e^{−t}`` (13.5 % overshoot at t = 2 s,
    caused by the controller's zero acting on the step)."""
    from scipy import signal
    L, V = _positive(width_m, "width_m"), _positive(speed_mps, "speed_mps")
    t = np.asarray(t, dtype=float)
    b1 = V * gains.kv / L
    b0 = b1 * gains.alpha
    _, y = signal.step(signal.TransferFunction([b1, b0], [1.0, b1, b0]), T=t.ravel())
    return y.reshape(t.shape)


def initial_condition_response(gains: PDGains, width_m: float, speed_mps: float, t, *,
                               dt: float | None = None) -> np.ndarray:
    """Cross-track error (t.shape,) from ``d(0) = 1`` with the rover on the path's heading
    (``ḋ(0) = 0``): what the loop does after a sideways offset, with the derivative on the
    measurement (the cascade form: no kick). Continuous (``dt`` None), closed form of the
    state-space solution via ``scipy.linalg.expm``; double pole at −1, α = 0.5: ``y = (1 + t) e^{−t}``.
    Sampled (``dt``): the loop with command ``ΔV_k = −K_v (ḋ_k + α d_k)`` held for ``dt`` (ZOH),
    evaluated exactly between samples."""
    from scipy.linalg import expm
    L, V = _positive(width_m, "width_m"), _positive(speed_mps, "speed_mps")
    t = np.asarray(t, dtype=float)
    b1 = V * gains.kv / L
    b0 = b1 * gains.alpha
    if dt is None:
        a = np.array([[0.0, 1.0], [-b0, -b1]])                        # state [d, ḋ]
        return np.array([expm(a * ti)[0, 0] for ti in t.ravel()]).reshape(t.shape)
    T = _positive(dt, "dt")
    phi, gam = _zoh_double_integrator(V / L, T)
    k = np.array([gains.kv * gains.alpha, gains.kv])
    n = int(np.ceil(t.max() / T)) + 1 if t.size else 1
    x = np.array([1.0, 0.0])
    samples = np.empty((n + 1, 2))
    for i in range(n + 1):
        samples[i] = x
        x = phi @ x - gam * (k @ x)
    i = np.minimum((t // T).astype(int), n)
    tau = t - i * T
    u = -(samples[i] @ k)
    return samples[i, 0] + samples[i, 1] * tau + 0.5 * (V / L) * u * tau * tau


def settling_time(t, y, *, final: float, band: float) -> float:
    """First time after which ``|y − final| ≤ band`` for good (same units as ``t``); NaN if the
    response is still outside the band at the last sample, 0 if it never leaves it."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    outside = np.flatnonzero(np.abs(y - final) > band)
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    if last == t.size - 1:
        return float("nan")
    # linear interpolation of the crossing between the last sample outside and the next one
    y0, y1 = abs(y[last] - final), abs(y[last + 1] - final)
    f = (y0 - band) / (y0 - y1) if y0 != y1 else 0.0
    return float(t[last] + f * (t[last + 1] - t[last]))


def heading_command(heading_desired, heading, speed, kv, *, max_wheel_speed: float,
                    max_differential: float = np.inf):
    """Wheel command of the heading loop: ``ΔV = K_v V wrap(θ_d − θ)`` (the PD of eq. 2.22 in cascade form).

    heading_desired, heading : (B,) rad; speed : (B,) or scalar V, m/s; kv : scalar or (B,).
    ``ΔV`` is limited to ``max_differential`` and to the margin ``2 (v_max − |V|)`` the wheel limit
    leaves; ``V`` is clipped to ``±v_max``. Returns ``(V (B,), ΔV (B,), saturated (B,) bool)``."""
    err = wrap_angle(np.asarray(heading_desired, dtype=float) - np.asarray(heading, dtype=float))
    v = np.clip(np.broadcast_to(np.asarray(speed, dtype=float), err.shape), -max_wheel_speed, max_wheel_speed)
    raw = np.asarray(kv, dtype=float) * v * err
    limit = np.minimum(max_differential, 2.0 * (max_wheel_speed - np.abs(v)))
    dv = np.clip(raw, -limit, limit)
    return v, dv, np.abs(raw) > limit
