"""Identification of a skid-steer's effective width by circle tests (thesis 2.3.2, Figure 2-9).

The rover drives with constant ``V`` and ``ΔV``; its track ``(t, x, y)`` — estimated, from the
positioning system, or a log of a real run — gives the circle's radius ``R`` and turn rate
``ω`` (:func:`fit_circle`); the observed speed is ``V' = R |ω|`` and the period ``2π/|ω|``.
The width follows from ``θ̇ = ΔV / L`` (eq. 2.20): :func:`identify_width` fits ``1/L`` by least
squares over all runs; :func:`thesis_width` repeats the thesis's rule (the ``ΔV`` whose observed
speed is closest to the commanded one, at the nominal ``V``, gives ``L = ΔV/ω``).
:func:`simulate_circle_test` drives a vehicle model through the test and returns noisy tracks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._base import Vehicle

__all__ = ["CircleFit", "CircleTest", "WidthFit", "fit_circle", "identify_width", "simulate_circle_test",
           "summarize_circle_test", "thesis_width"]


@dataclass(frozen=True)
class CircleFit:
    """Circles fitted to B tracks. center (B, 2) m; radius (B,) m; turn_rate (B,) rad/s, signed
    (counter-clockwise positive); period (B,) s; speed (B,) m/s = R|ω|; rms_residual (B,) m,
    the RMS distance of the samples from the circle."""

    center: np.ndarray
    radius: np.ndarray
    turn_rate: np.ndarray
    period: np.ndarray
    speed: np.ndarray
    rms_residual: np.ndarray


def fit_circle(t, x, y, *, iterations: int = 10) -> CircleFit:
    """Fit a circle and a constant turn rate to tracks.

    t, x, y : (N,) or (B, N) sample times (s, any spacing, increasing) and positions (m).
    The circle is the algebraic (Kåsa) fit refined by Gauss–Newton on the geometric distance;
    the turn rate is the least-squares slope of the unwrapped angle about the centre against ``t``.
    Needs at least 5 samples spanning a noticeable arc. Returns a :class:`CircleFit` of batch B
    (B = 1 for 1-D input).
    """
    t, x, y = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (t, x, y))
    if not (t.shape == x.shape == y.shape):
        raise ValueError(f"`t`, `x`, `y` must have the same shape, got {t.shape}, {x.shape}, {y.shape}")
    if t.ndim != 2 or t.shape[1] < 5:
        raise ValueError(f"Expected tracks of shape (N,) or (B, N) with N >= 5, got {t.shape}")
    if not (np.isfinite(t).all() and np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError("`t`, `x`, `y` must be finite (drop missing samples before fitting)")
    if (np.diff(t, axis=1) <= 0).any():
        raise ValueError("`t` must be strictly increasing along each track")
    mx, my = x.mean(axis=1, keepdims=True), y.mean(axis=1, keepdims=True)
    u, v = x - mx, y - my
    # Kåsa: u² + v² + D u + E v + F = 0, linear least squares in (D, E, F).
    a = np.stack([u, v, np.ones_like(u)], axis=-1)                       # (B, N, 3)
    rhs = -(u * u + v * v)
    ata = np.einsum("bni,bnj->bij", a, a)
    atb = np.einsum("bni,bn->bi", a, rhs)
    d, e, f = np.linalg.solve(ata, atb[..., None])[..., 0].T
    cu, cv = -0.5 * d, -0.5 * e
    r = np.sqrt(np.maximum(cu * cu + cv * cv - f, 0.0))
    for _ in range(iterations):                                          # geometric refinement
        du, dv = u - cu[:, None], v - cv[:, None]
        rho = np.maximum(np.hypot(du, dv), 1e-12)
        res = rho - r[:, None]
        jac = np.stack([-du / rho, -dv / rho, -np.ones_like(rho)], axis=-1)
        step = np.linalg.solve(np.einsum("bni,bnj->bij", jac, jac),
                               -np.einsum("bni,bn->bi", jac, res)[..., None])[..., 0]
        cu, cv, r = cu + step[:, 0], cv + step[:, 1], r + step[:, 2]
    du, dv = u - cu[:, None], v - cv[:, None]
    rms = np.sqrt(np.mean((np.hypot(du, dv) - r[:, None]) ** 2, axis=1))
    phase = np.unwrap(np.arctan2(dv, du), axis=1)
    tc = t - t.mean(axis=1, keepdims=True)
    w = np.sum(tc * (phase - phase.mean(axis=1, keepdims=True)), axis=1) / np.sum(tc * tc, axis=1)
    with np.errstate(divide="ignore"):
        period = 2.0 * np.pi / np.abs(w)
    center = np.stack([cu + mx[:, 0], cv + my[:, 0]], axis=-1)
    return CircleFit(center, np.abs(r), w, period, np.abs(r) * np.abs(w), rms)


@dataclass(frozen=True)
class WidthFit:
    """The width identified from ``θ̇ = ΔV/L``: inverse_width_per_m (1/L), width_m (L), and the
    standard deviation of the turn-rate residuals, rad/s, and of 1/L, 1/m."""

    inverse_width_per_m: float
    width_m: float
    residual_std_radps: float
    inverse_width_std_per_m: float


def identify_width(differential, turn_rate) -> WidthFit:
    """Least squares through the origin of ``|ω| = (1/L) |ΔV|`` (eq. 2.20) over runs.

    differential : (R,) commanded ΔV, m/s; turn_rate : (R,) measured ω, rad/s.
    """
    dv = np.abs(np.asarray(differential, dtype=float)).ravel()
    w = np.abs(np.asarray(turn_rate, dtype=float)).ravel()
    if dv.shape != w.shape or dv.size < 1:
        raise ValueError(f"`differential` and `turn_rate` must have the same non-zero size, got {dv.size}, {w.size}")
    sxx = float(np.sum(dv * dv))
    if sxx <= 0:
        raise ValueError("`differential` must not be all zero")
    k = float(np.sum(dv * w) / sxx)
    res = w - k * dv
    dof = max(dv.size - 1, 1)
    s = float(np.sqrt(np.sum(res * res) / dof))
    return WidthFit(k, 1.0 / k, s, s / np.sqrt(sxx))


def thesis_width(speed_cmd, differential, observed_speed, turn_rate, nominal_speed: float):
    """The thesis's rule (2.3.2): among the runs commanded at ``nominal_speed``, average the runs of
    each ``ΔV``, take the ``ΔV`` whose observed speed ``V'`` is closest to ``nominal_speed``, and
    return ``(ΔV, V', ω, L = ΔV/ω)`` for it (floats)."""
    v = np.asarray(speed_cmd, dtype=float).ravel()
    dv = np.asarray(differential, dtype=float).ravel()
    vo = np.asarray(observed_speed, dtype=float).ravel()
    w = np.abs(np.asarray(turn_rate, dtype=float)).ravel()
    at = np.isclose(v, nominal_speed)
    if not at.any():
        raise ValueError(f"no run was commanded at `nominal_speed` = {nominal_speed!r}")
    levels = np.unique(dv[at])
    mean_vo = np.array([vo[at & (dv == lv)].mean() for lv in levels])
    mean_w = np.array([w[at & (dv == lv)].mean() for lv in levels])
    i = int(np.argmin(np.abs(mean_vo - nominal_speed)))
    return float(levels[i]), float(mean_vo[i]), float(mean_w[i]), float(abs(levels[i]) / mean_w[i])


@dataclass(frozen=True)
class CircleTest:
    """Tracks of a simulated circle test: R runs of N samples.

    speed_cmd, differential : (R,) commands, m/s; t : (N,) s; x, y : (R, N) noisy positions, m;
    true_width_m : (R,) the width each run actually turned with: ΔV over its true mean turn rate
    (model truth, for checks)."""

    speed_cmd: np.ndarray
    differential: np.ndarray
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    true_width_m: np.ndarray


def simulate_circle_test(vehicle: Vehicle, speeds, differentials, *, runs: int = 3, duration: float | None = None,
                         rate_hz: float = 20.0, position_noise_m: float = 0.5e-3,
                         rng: np.random.Generator) -> CircleTest:
    """Drive ``vehicle`` in circles for every pair of ``speeds`` × ``differentials`` (m/s), ``runs``
    times each, all in one batch, and sample positions at ``rate_hz`` with white noise of std
    ``position_noise_m`` on x and y. ``duration`` (s) defaults to 1.2 turns of the slowest circle
    at 1.5× the thesis's effective width. Returns a :class:`CircleTest` with R = runs·len(speeds)·len(differentials).
    """
    speeds = np.asarray(speeds, dtype=float).ravel()
    differentials = np.asarray(differentials, dtype=float).ravel()
    if runs < 1 or speeds.size < 1 or differentials.size < 1:
        raise ValueError("`runs`, `speeds` and `differentials` must be non-empty")
    if not (rate_hz > 0 and position_noise_m >= 0):
        raise ValueError("`rate_hz` must be positive and `position_noise_m` non-negative")
    if np.any(differentials == 0):
        raise ValueError("`differentials` must be non-zero (a circle needs a turn)")
    vv, dd = np.meshgrid(speeds, differentials, indexing="ij")
    v_cmd = np.repeat(vv.ravel(), runs)
    dv_cmd = np.repeat(dd.ravel(), runs)
    if duration is None:
        duration = 1.2 * 2.0 * np.pi * 1.5 * (150.0 / 257.0) / np.min(np.abs(differentials))
    dt = 1.0 / rate_hz
    n = int(np.floor(duration * rate_hz)) + 1
    r = v_cmd.size
    state = vehicle.initial_state(np.zeros((r, 3)), rng)
    command = np.stack([v_cmd, dv_cmd], axis=-1)
    xs, ys = np.empty((r, n)), np.empty((r, n))
    turned = np.zeros(r)
    for k in range(n):
        xs[:, k], ys[:, k] = state[:, 0], state[:, 1]
        if k < n - 1:
            new = vehicle.step(state, command, dt, rng)
            turned += (new[:, 2] - state[:, 2] + np.pi) % (2 * np.pi) - np.pi
            state = new
    noise = rng.standard_normal((2, r, n)) * position_noise_m
    # the width each run turned with: ΔV over its true mean turn rate
    true_width = np.abs(dv_cmd) / np.maximum(np.abs(turned) / ((n - 1) * dt), 1e-12)
    return CircleTest(v_cmd, dv_cmd, np.arange(n) * dt, xs + noise[0], ys + noise[1], true_width)


def summarize_circle_test(test: CircleTest, fit: CircleFit) -> dict[str, np.ndarray]:
    """Per (V, ΔV) pair, the run averages the thesis plots in Figure 2-9: arrays of length P with
    keys speed_cmd, differential, radius, period, turn_rate, observed_speed, and their run std."""
    pairs, inverse = np.unique(np.stack([test.speed_cmd, test.differential], axis=-1), axis=0, return_inverse=True)
    inverse = inverse.ravel()
    out = {"speed_cmd": pairs[:, 0], "differential": pairs[:, 1]}
    for key, values in (("radius", fit.radius), ("period", fit.period), ("turn_rate", np.abs(fit.turn_rate)),
                        ("observed_speed", fit.speed)):
        out[key] = np.array([values[inverse == i].mean() for i in range(len(pairs))])
        out[key + "_std"] = np.array([values[inverse == i].std() for i in range(len(pairs))])
    return out
