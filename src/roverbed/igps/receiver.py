"""Simulated iGPS receivers: time-stamped sweep angles with the error budget's noise (thesis 1.1.4–1.1.5).

A receiver outputs samples at its own rate (1–40 Hz; the thesis uses 2, 5, 10 and 20) and phase.
Each output sample averages the revolutions of each transmitter that fall in its period,
⌊spin_hz / rate⌋ of them, so the per-revolution measurement noise (rotation noise, sampling
clock) shrinks as 1/√n: more averaging at lower rates. Every sample is stamped with the middle of
its averaging window; for a receiver moving at constant velocity the average of its angles is,
to second order, the angles of its position at that time.

Noise, per :mod:`roverbed.igps.budget`: static errors drawn once per receiver set (per
transmitter: calibration, beam shape, steering, wobble, mis-closure; per receiver: detector
offset), per-sample errors (beam symmetry, the amplifier — 2.5″ within 10 m of a transmitter and
0.5″ beyond — and detector symmetry) and averaged errors. Azimuth errors turn both fans'
crossings together, elevation errors move them apart, measurement errors are per fan.

Besides noise: occlusion (a blocked transmitter gives no angles: walls as floor-plan segments,
and a random per-sample blocking probability) and multipath outliers at a set rate (a reflected
pulse: a gross error of the sample's angles). Randomness comes only from the Generator given.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import math

import numpy as np
from .._jit import njit

from ..units import ARCSEC
from .budget import AMPLIFIER_NEAR_RANGE_M, TABLE_1_1, BudgetEntry, angle_variances, linear_variance, \
    revolutions_averaged
from .fix import FixResult, has_position, solve_fixes
from .geometry import TWO_PI, _crossing
from .room import Room

__all__ = ["ReceiverConfig", "SimulatedReceivers", "Measurements", "Samples", "MIN_RATE_HZ", "MAX_RATE_HZ"]

MIN_RATE_HZ = 1.0
MAX_RATE_HZ = 40.0
ALL_KINDS = ("static", "sample", "averaged")


@dataclass(frozen=True)
class ReceiverConfig:
    """Settings of simulated receivers.

    rate_hz : output sample rate, 1–40 Hz.
    phase_s : time of the first sample after t = 0, in [0, 1/rate).
    budget : the error budget rows (Table 1.1 by default).
    static_errors : draw the static (bias) errors; False gives an ideally calibrated room.
    noise_scale : multiplies every angle and linear standard deviation (0 for noiseless angles).
    occlusion_probability : chance that a transmitter is blocked for one sample.
    walls : floor-plan segments ((x1, y1), (x2, y2)) that block any line of sight crossing them.
    multipath_rate : chance per sample and transmitter of a reflected pulse.
    multipath_arcsec : size (standard deviation) of a multipath error, arcsec.
    """

    rate_hz: float = 20.0
    phase_s: float = 0.0
    budget: tuple[BudgetEntry, ...] = TABLE_1_1
    static_errors: bool = True
    noise_scale: float = 1.0
    occlusion_probability: float = 0.0
    walls: tuple[tuple[tuple[float, float], tuple[float, float]], ...] = ()
    multipath_rate: float = 0.0
    multipath_arcsec: float = 600.0

    def __post_init__(self) -> None:
        if not MIN_RATE_HZ <= self.rate_hz <= MAX_RATE_HZ:
            raise ValueError(f"`rate_hz` must be within [{MIN_RATE_HZ:g}, {MAX_RATE_HZ:g}] Hz, got {self.rate_hz:g}")
        if not 0.0 <= self.phase_s < 1.0 / self.rate_hz:
            raise ValueError(f"`phase_s` must be within [0, 1/rate), got {self.phase_s:g}")
        for name in ("occlusion_probability", "multipath_rate"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"`{name}` must be within [0, 1], got {v:g}")
        if self.noise_scale < 0 or self.multipath_arcsec < 0:
            raise ValueError("`noise_scale` and `multipath_arcsec` must be non-negative")


@dataclass(frozen=True)
class Measurements:
    """One sample per receiver: sweep angles (B, M, 2) (NaN where not seen), the covariance of each
    transmitter's sweep pair (B, M, 2, 2) as the receiver knows it from the whole budget (static
    errors included: they are errors of every single fix, even if they do not scatter a still
    receiver's fixes), and which (receiver, transmitter) pairs were hit by multipath (B, M), for
    evaluation."""

    sweep: np.ndarray
    angle_cov: np.ndarray
    multipath: np.ndarray


@dataclass(frozen=True)
class Samples:
    """Time-stamped fixes of a batch of receivers over time: shapes (B, K) for K samples each.

    time (B, K) s, position (B, K, 3) m (NaN without a fix), covariance (B, K, 3, 3) m²,
    status (B, K) :class:`~roverbed.igps.fix.FixStatus`, sweep (B, K, M, 2) the raw angles; ``ok``
    (B, K) where a sample has a position.
    """

    time: np.ndarray
    position: np.ndarray
    covariance: np.ndarray
    status: np.ndarray
    sweep: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        return has_position(self.status)


def _blocked_by_walls(walls, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """True where the floor-plan segment a→b (..., 2) crosses any wall."""
    blocked = np.zeros(np.broadcast_shapes(a.shape, b.shape)[:-1], dtype=bool)
    for (x1, y1), (x2, y2) in walls:
        p = np.array([x1, y1])
        q = np.array([x2, y2])

        def orient(u, v, w):
            return (v[..., 0] - u[..., 0]) * (w[..., 1] - u[..., 1]) - (v[..., 1] - u[..., 1]) * (w[..., 0] - u[..., 0])

        d1 = orient(a, b, p)
        d2 = orient(a, b, q)
        d3 = orient(p, q, a)
        d4 = orient(p, q, b)
        blocked |= (d1 * d2 < 0) & (d3 * d4 < 0)
    return blocked


@njit(cache=True, nogil=True)
def _local(T, Q, i, x0, x1, x2):
    d0, d1, d2 = x0 - T[i, 0], x1 - T[i, 1], x2 - T[i, 2]
    return (Q[i, 0, 0] * d0 + Q[i, 1, 0] * d1 + Q[i, 2, 0] * d2,
            Q[i, 0, 1] * d0 + Q[i, 1, 1] * d1 + Q[i, 2, 1] * d2,
            Q[i, 0, 2] * d0 + Q[i, 1, 2] * d1 + Q[i, 2, 2] * d2)


@njit(cache=True, nogil=True)
def _elevation_slope(rho, psi, u0, u1, u2, cos2, c, A, beta, f):
    """∂θ/∂e of the fan's crossing in the direction of u (its elevation e: ``cos2`` = cos²e;
    :func:`_measure_kernel`)."""
    _, sgn, x = _crossing(rho, psi, u0, u1, u2, c, A, beta, f)
    if sgn == 0.0:
        return math.nan
    return sgn * c / (A * cos2 * math.sqrt(1.0 - x * x))


@njit(cache=True, nogil=True)
def _measure_kernel(p, offset, T, Q, n0, f0, static_az, static_el, za, ze, mp, zm, blocked, per_sample,
                    everything, near_range, sweep, cov):
    _measure_rows(0, p.shape[0], p, offset, T, Q, n0, f0, static_az, static_el, za, ze, mp, zm, blocked, per_sample,
                  everything, near_range, sweep, cov)


@njit(cache=True, nogil=True)
def _measure_rows(lo, hi, p, offset, T, Q, n0, f0, static_az, static_el, za, ze, mp, zm, blocked, per_sample,
                  everything, near_range, sweep, cov):
    """Noisy sweep angles and the receiver's covariance of them, for receivers at p (B, 3).

    Per (receiver, transmitter): the true direction of the point the fans hit (p + offset) in the
    transmitter frame, turned by the azimuth and elevation errors, back to sweep angles, plus
    per-fan measurement noise. The covariance: azimuth errors common to both fans, elevation
    errors through ∂θ_j/∂e, measurement errors per fan — at p, with the budget's amplifier term
    chosen by the range to the transmitter. ∂θ_j/∂e in closed form: the crossing is
    ``θ = ψ − β + s·acos(x)`` with ``x = −c tan(e) / A`` at the unit direction of elevation e, so
    ``∂θ/∂e = s c / (A cos²e √(1 − x²))`` (tests hold it to the central difference of the angles).
    Rows ``lo .. hi`` (:func:`_measure_kernel`: all of them).
    """
    M = T.shape[0]
    fa = np.empty((M, 2))
    fb = np.empty((M, 2))
    for i in range(M):
        for j in range(2):
            fa[i, j] = math.hypot(n0[i, j, 0], n0[i, j, 1])
            fb[i, j] = math.atan2(n0[i, j, 1], n0[i, j, 0])
    for b in range(lo, hi):
        for i in range(M):
            r0, r1, r2 = _local(T, Q, i, p[b, 0] + offset[b, 0], p[b, 1] + offset[b, 1], p[b, 2] + offset[b, 2])
            q0, q1, q2 = _local(T, Q, i, p[b, 0], p[b, 1], p[b, 2])
            rng_ = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
            k = 0 if rng_ <= near_range else 1
            seen = not blocked[b, i]
            rho, psi = math.hypot(r0, r1), math.atan2(r1, r0)
            if seen:
                for j in range(2):
                    if math.isnan(_crossing(rho, psi, r0, r1, r2, n0[i, j, 2], fa[i, j], fb[i, j], f0[i, j])[0]):
                        seen = False
            if not seen:
                for j in range(2):
                    sweep[b, i, j] = math.nan
                    for jj in range(2):
                        cov[b, i, j, jj] = math.nan
                continue
            az = psi + static_az[i] + za[b, i] * math.sqrt(per_sample[k, 0, i]) + mp[b, i, 0]
            el = math.atan2(r2, rho) + static_el[i] + ze[b, i] * math.sqrt(per_sample[k, 1, i]) + mp[b, i, 1]
            ce = math.cos(el)
            u0, u1, u2 = ce * math.cos(az), ce * math.sin(az), math.sin(el)
            rho, psi = math.hypot(u0, u1), math.atan2(u1, u0)
            for j in range(2):
                th = _crossing(rho, psi, u0, u1, u2, n0[i, j, 2], fa[i, j], fb[i, j], f0[i, j])[0]
                sweep[b, i, j] = (th + zm[b, i, j] * math.sqrt(per_sample[k, 2, i])) % TWO_PI
            # at the true direction: the crossing of the point q itself (the same as of its unit
            # direction: x and the branch depend on the direction alone), cos²e = ρ²/|q|²
            rho, psi = math.hypot(q0, q1), math.atan2(q1, q0)
            cos2 = (rho / rng_) ** 2
            je0 = _elevation_slope(rho, psi, q0, q1, q2, cos2, n0[i, 0, 2], fa[i, 0], fb[i, 0], f0[i, 0])
            je1 = _elevation_slope(rho, psi, q0, q1, q2, cos2, n0[i, 1, 2], fa[i, 1], fb[i, 1], f0[i, 1])
            va, ve, vm = everything[k, 0, i], everything[k, 1, i], everything[k, 2, i]
            cov[b, i, 0, 0] = va + je0 * je0 * ve + vm
            cov[b, i, 1, 1] = va + je1 * je1 * ve + vm
            cov[b, i, 0, 1] = cov[b, i, 1, 0] = va + je0 * je1 * ve


@dataclass
class SimulatedReceivers:
    """A set of B simulated receivers in a room, with their static errors drawn from ``rng``.

    >>> import numpy as np
    >>> from roverbed.igps import default_room
    >>> rx = SimulatedReceivers(default_room(), ReceiverConfig(rate_hz=5.0), 1, np.random.default_rng(0))
    >>> rx.measure(np.array([[16.0, 4.0, 0.4]])).sweep.shape
    (1, 2, 2)
    """

    room: Room
    config: ReceiverConfig
    count: int
    rng: np.random.Generator
    static_az: np.ndarray = field(init=False)
    static_el: np.ndarray = field(init=False)
    static_linear: np.ndarray = field(init=False)
    _tables: tuple | None = field(init=False, default=None, repr=False)

    def __post_init__(self) -> None:
        if self.count < 1:
            raise ValueError(f"`count` must be at least 1, got {self.count}")
        M = len(self.room)
        cfg = self.config
        s = cfg.noise_scale if cfg.static_errors else 0.0
        va, ve, _ = angle_variances(cfg.budget, np.full(M, np.inf), np.ones(M), kinds=("static",))
        self.static_az = self.rng.normal(0.0, 1.0, M) * np.sqrt(va) * s
        self.static_el = self.rng.normal(0.0, 1.0, M) * np.sqrt(ve) * s
        self.static_linear = self.rng.normal(0.0, 1.0, (self.count, 3)) * np.sqrt(
            linear_variance(cfg.budget, kinds=("static",))) * s
        self._revs = revolutions_averaged(self.room.spin_hz, cfg.rate_hz)
        self._tables = None

    def sample_times(self, t_start: float, t_end: float) -> np.ndarray:
        """Output sample times in [t_start, t_end): phase + k / rate."""
        rate, phase = self.config.rate_hz, self.config.phase_s
        k0 = int(np.ceil((t_start - phase) * rate - 1e-9))
        k1 = int(np.ceil((t_end - phase) * rate - 1e-9))
        return phase + np.arange(k0, k1) / rate

    def noise_variances(self, points: np.ndarray, kinds=("sample", "averaged")) -> tuple[np.ndarray, ...]:
        """Azimuth, elevation and per-fan measurement variances at ``points`` (B, 3) → (B, M), from the
        budget rows of the given kinds (by default the errors drawn anew for every sample)."""
        dist = np.linalg.norm(points[:, None, :] - self.room.positions, axis=-1)
        va, ve, vm = angle_variances(self.config.budget, dist, np.broadcast_to(self._revs, dist.shape),
                                     kinds=kinds)
        k = self.config.noise_scale ** 2
        return va * k, ve * k, vm * k

    def _variance_table(self, kinds) -> np.ndarray:
        """(2, 3, M): near/far × azimuth/elevation/measurement variances (rad²) of the given kinds."""
        M = len(self.room)
        out = np.empty((2, 3, M))
        for k, dist in enumerate((0.0, np.inf)):
            out[k] = angle_variances(self.config.budget, np.full(M, dist), self._revs, kinds)
        return out * self.config.noise_scale ** 2

    def measure(self, points: np.ndarray) -> Measurements:
        """One output sample of each receiver at its true position ``points`` (B, 3)."""
        p = np.ascontiguousarray(points, dtype=float)
        if p.shape != (self.count, 3):
            raise ValueError(f"Expected `points` to have shape ({self.count}, 3), got {p.shape}.")
        cfg = self.config
        rng = self.rng
        B, M = self.count, len(self.room)
        if self._tables is None:
            self._tables = (self._variance_table(("sample", "averaged")), self._variance_table(ALL_KINDS),
                            np.sqrt(linear_variance(cfg.budget, ("sample",))) * cfg.noise_scale)
        per_sample, everything, linear_sd = self._tables
        # the random stream, in a fixed order: detector symmetry, azimuth, elevation, multipath,
        # per-fan measurement noise, occlusion
        sample_linear = rng.normal(0.0, 1.0, (B, 3)) * linear_sd
        za = rng.normal(0.0, 1.0, (B, M))
        ze = rng.normal(0.0, 1.0, (B, M))
        multipath = rng.random((B, M)) < cfg.multipath_rate
        mp = np.zeros((B, M, 2))
        if cfg.multipath_rate > 0:
            mp = rng.normal(0.0, cfg.multipath_arcsec * ARCSEC, (B, M, 2)) * multipath[..., None]
        zm = rng.normal(0.0, 1.0, (B, M, 2))
        blocked = rng.random((B, M)) < cfg.occlusion_probability
        if cfg.walls:
            blocked |= _blocked_by_walls(cfg.walls, p[:, None, :2], self.room.positions[None, :, :2])
        sweep = np.empty((B, M, 2))
        cov = np.empty((B, M, 2, 2))
        room = self.room
        _measure_kernel(p, np.ascontiguousarray(self.static_linear + sample_linear), room.positions, room.matrices,
                        room.normals0, room.rays0, self.static_az, self.static_el, za, ze, mp, zm, blocked,
                        per_sample, everything, AMPLIFIER_NEAR_RANGE_M, sweep, cov)
        return Measurements(sweep, cov, multipath & ~blocked)

    def track(self, times: np.ndarray, positions: np.ndarray, **fix_options) -> Samples:
        """Sample a batch of trajectories and solve the fixes.

        times : (K,) sample times (e.g. :meth:`sample_times`); positions : (B, K, 3) true positions at
        those times. Returns :class:`Samples` with shapes (B, K, ...).
        """
        t = np.asarray(times, dtype=float)
        P = np.asarray(positions, dtype=float)
        if P.shape != (self.count, t.size, 3):
            raise ValueError(f"Expected `positions` to have shape ({self.count}, {t.size}, 3), got {P.shape}.")
        M = len(self.room)
        sweeps = np.empty((self.count, t.size, M, 2))
        covs = np.empty((self.count, t.size, M, 2, 2))
        for k in range(t.size):  # sequential in time: the random stream follows the samples' order
            m = self.measure(P[:, k])
            sweeps[:, k] = m.sweep
            covs[:, k] = m.angle_cov
        fixes: FixResult = solve_fixes(self.room, sweeps.reshape(-1, M, 2), angle_cov=covs.reshape(-1, M, 2, 2),
                                       **fix_options)
        shape = (self.count, t.size)
        return Samples(np.broadcast_to(t, shape).copy(), fixes.position.reshape(shape + (3,)),
                       fixes.covariance.reshape(shape + (3, 3)), fixes.status.reshape(shape), sweeps)
