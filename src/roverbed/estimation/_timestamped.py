"""Time-stamped mode: a time-varying Kalman filter on each sample's own time stamp (the thesis's
future work 4.2.2, done in software instead of with a real-time operating system).

Model, per axis: constant velocity driven by continuous white-noise acceleration of spectral density
``q`` (m²/s³); over a step ``dt`` the transition is ``[[1, dt], [0, 1]]`` and the process noise
``q [[dt³/3, dt²/2], [dt²/2, dt]]`` — the noise still enters through the velocity, as in the thesis's
model, but scaled with the real step. Measurements are floor positions with their own 2×2 covariance
(correlation between x and y kept, hence a 4-state filter).

Sample policy (per rover, on each call of :func:`update`):

* the samples of one call are sorted by time stamp first, so samples delivered out of order within a
  call are used in order;
* the filter's time is the time stamp of the newest sample it has used; a sample stamped at or before
  it is **stale** and dropped — a duplicate (same stamp) or a sample that arrived after a newer one
  (out of order across calls). The filter never rewinds; a dropped sample is counted, not used;
* a skipped sample is simply a longer step; a late sample (delivered long after its stamp but newer
  than the filter time) is used at its stamp;
* a sample whose normalised innovation squared (NIS) exceeds the χ² gate is an **outlier** and is not
  used; after ``reset_after`` consecutive outliers the filter re-initialises on the sample (the
  track was lost, not the samples wrong);
* the first sample initialises the filter at that position with zero velocity and variance
  ``init_velocity_var``.

Estimates for control are predictions to the caller's time (:func:`predict`), which never change the
filter. :func:`innovation_health` turns the NIS of used samples into a consistency test.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from .._jit import njit
from .._stats import chi2_ppf

from ._model import array, floor_part, positive

__all__ = ["SampleStatus", "TrackState", "UpdateReport", "InnovationHealth", "track_new", "predict", "update",
           "innovation_health", "gate_threshold", "thesis_equivalent_accel_psd"]


class SampleStatus(enum.IntEnum):
    """What :func:`update` did with one sample."""

    ACCEPTED = 0
    INITIALISED = 1   # first sample of the track
    RESET = 2         # used to re-initialise after ``reset_after`` consecutive outliers
    EMPTY = 3         # no sample in this slot (padding, not valid, or not finite)
    STALE = 4         # stamped at or before the filter time: duplicate or out of order
    OUTLIER = 5       # failed the innovation gate


@dataclass(frozen=True)
class TrackState:
    """R time-stamped filters. ``t`` (R,) filter time = stamp of the newest used sample (NaN: no
    sample yet); ``x`` (R, 4) ``[px, py, vx, vy]`` at ``t``; ``P`` (R, 4, 4); ``n_outliers`` (R,) int
    consecutive outliers so far."""

    t: np.ndarray
    x: np.ndarray
    P: np.ndarray
    n_outliers: np.ndarray

    def __len__(self) -> int:
        return self.t.shape[0]


@dataclass(frozen=True)
class UpdateReport:
    """Per sample, in the order given (R, K): ``status`` int8 (:class:`SampleStatus`), ``nis`` the
    normalised innovation squared against the prediction (NaN where not computed)."""

    status: np.ndarray
    nis: np.ndarray

    @property
    def used(self) -> np.ndarray:
        """(R, K) bool: the sample entered the filter as a measurement update."""
        return self.status == SampleStatus.ACCEPTED


@dataclass(frozen=True)
class InnovationHealth:
    """NIS consistency per rover (R,): ``mean_nis``, ``count`` of used samples, the two-sided χ²
    acceptance interval ``[lower, upper]`` of the mean at the chosen confidence, ``consistent`` (inside
    it) and ``too_high`` (above it: the innovations are larger than the filter expects — a sensor
    worse than its covariance says, or motion the process noise does not cover; the alarm). Below
    the interval the filter is merely conservative."""

    mean_nis: np.ndarray
    count: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    consistent: np.ndarray
    too_high: np.ndarray


def gate_threshold(probability: float = 0.9999, dof: int = 2) -> float:
    """χ² gate on the NIS: the ``probability`` quantile of χ²(dof). For 2 dof it is ``−2 ln(1 − p)``."""
    if not 0.0 < probability < 1.0:
        raise ValueError(f"Expected `probability` in (0, 1), got {probability!r}.")
    return float(chi2_ppf(probability, dof))


_DEFAULT_GATE = -2.0 * math.log(1.0 - 0.9999)   # gate_threshold(0.9999, 2) in closed form


def thesis_equivalent_accel_psd(measurement_var: float, period: float = 0.2, q: float = 1.0, r: float = 0.1) -> float:
    """The acceleration spectral density that gives this filter the thesis's ``Qk/Rk`` ratio at its
    period for measurements of variance ``measurement_var`` (m²): ``(Qk/Rk) σ² / δ`` (m²/s³), so that
    the velocity process noise of one step, ``q δ``, is ``Qk σ²/Rk``."""
    return positive(q, "q") / positive(r, "r") * positive(measurement_var, "measurement_var") / positive(period, "period")


def track_new(n_rovers: int) -> TrackState:
    """R filters without a sample yet."""
    if isinstance(n_rovers, bool) or not isinstance(n_rovers, (int, np.integer)) or n_rovers < 1:
        raise ValueError(f"Expected `n_rovers` to be a positive integer, got {n_rovers!r}.")
    return TrackState(t=np.full(n_rovers, np.nan), x=np.full((n_rovers, 4), np.nan),
                      P=np.full((n_rovers, 4, 4), np.nan), n_outliers=np.zeros(n_rovers, np.int64))


def predict(state: TrackState, t, accel_psd: float) -> tuple[np.ndarray, np.ndarray]:
    """State and covariance predicted to time ``t`` (scalar or (R,)), without changing the filter.

    Returns ``(x (R, 4), P (R, 4, 4))``; NaN for rovers without a sample. A ``t`` before the filter
    time moves the mean back along the velocity and grows the covariance by the process noise of
    ``|t − t_filter|`` (conservative).
    """
    q = positive(accel_psd, "accel_psd")
    r = len(state)
    dt = np.broadcast_to(np.asarray(t, dtype=float), (r,)) - state.t
    x = state.x.copy()
    x[:, 0:2] += dt[:, None] * state.x[:, 2:4]
    F = np.broadcast_to(np.eye(4), (r, 4, 4)).copy()
    F[:, 0, 2] = F[:, 1, 3] = dt
    P = F @ state.P @ F.transpose(0, 2, 1)
    a = np.abs(dt)
    for i in (0, 1):
        P[:, i, i] += q * a ** 3 / 3.0
        P[:, i, i + 2] += q * a ** 2 / 2.0
        P[:, i + 2, i] += q * a ** 2 / 2.0
        P[:, i + 2, i + 2] += q * a
    return x, P


@njit(cache=True, nogil=True)
def _update_kernel(t, x, P, n_out, sort, order, st, sz, sR, q, gate, reset_after, v0, status, nis):
    _update_rows(0, st.shape[0], t, x, P, n_out, sort, order, st, sz, sR, q, gate, reset_after, v0, status, nis)


@njit(cache=True, nogil=True)
def _update_rows(lo, hi, t, x, P, n_out, sort, order, st, sz, sR, q, gate, reset_after, v0, status, nis):
    """The filters of rows ``lo .. hi`` (:func:`_update_kernel`: all of them)."""
    n_k = st.shape[1]
    for r in range(lo, hi):
        for kk in range(n_k):
            k = order[r, kk] if sort else kk  # time order; results stored at the sample's own slot
            ts = st[r, k]
            z0 = sz[r, k, 0]
            z1 = sz[r, k, 1]
            r00 = sR[r, k, 0, 0]
            r01 = 0.5 * (sR[r, k, 0, 1] + sR[r, k, 1, 0])
            r11 = sR[r, k, 1, 1]
            if not (math.isfinite(ts) and math.isfinite(z0) and math.isfinite(z1) and math.isfinite(r00)
                    and math.isfinite(r01) and math.isfinite(r11)):
                status[r, k] = 3
                continue
            init = math.isnan(t[r])
            if not init and ts <= t[r]:
                status[r, k] = 4
                continue
            if not init:
                dt = ts - t[r]
                # predict: Pp = F P Fᵀ + Q(dt), F = [[I, dt I], [0, I]], on the 10 entries of a symmetric P
                qd1 = q * dt
                qd2 = 0.5 * q * dt * dt
                qd3 = q * dt * dt * dt / 3.0
                a00, a01, a02, a03 = P[r, 0, 0], P[r, 0, 1], P[r, 0, 2], P[r, 0, 3]
                a11, a12, a13 = P[r, 1, 1], P[r, 1, 2], P[r, 1, 3]
                a22, a23, a33 = P[r, 2, 2], P[r, 2, 3], P[r, 3, 3]
                b00 = a00 + 2.0 * dt * a02 + dt * dt * a22 + qd3
                b01 = a01 + dt * (a03 + a12) + dt * dt * a23
                b11 = a11 + 2.0 * dt * a13 + dt * dt * a33 + qd3
                b02 = a02 + dt * a22 + qd2
                b03 = a03 + dt * a23
                b12 = a12 + dt * a23
                b13 = a13 + dt * a33 + qd2
                b22 = a22 + qd1
                b23 = a23
                b33 = a33 + qd1
                xp0 = x[r, 0] + dt * x[r, 2]
                xp1 = x[r, 1] + dt * x[r, 3]
                # innovation and its covariance S = H Pp Hᵀ + R
                e0 = z0 - xp0
                e1 = z1 - xp1
                s00 = b00 + r00
                s01 = b01 + r01
                s11 = b11 + r11
                det = s00 * s11 - s01 * s01
                if not (det > 0.0):
                    status[r, k] = 3
                    continue
                i00 = s11 / det
                i01 = -s01 / det
                i11 = s00 / det
                d = e0 * (i00 * e0 + i01 * e1) + e1 * (i01 * e0 + i11 * e1)
                nis[r, k] = d
                if d > gate:
                    n_out[r] += 1
                    if n_out[r] < reset_after:
                        status[r, k] = 5
                        continue
                    init = True
                    status[r, k] = 2
                else:
                    n_out[r] = 0
                    # K = Pp Hᵀ S⁻¹ (4×2), rows [Pp_i0, Pp_i1] S⁻¹; x = xp + K e; P = Pp − K H Pp
                    k00, k01 = b00 * i00 + b01 * i01, b00 * i01 + b01 * i11
                    k10, k11 = b01 * i00 + b11 * i01, b01 * i01 + b11 * i11
                    k20, k21 = b02 * i00 + b12 * i01, b02 * i01 + b12 * i11
                    k30, k31 = b03 * i00 + b13 * i01, b03 * i01 + b13 * i11
                    x[r, 0] = xp0 + k00 * e0 + k01 * e1
                    x[r, 1] = xp1 + k10 * e0 + k11 * e1
                    x[r, 2] += k20 * e0 + k21 * e1
                    x[r, 3] += k30 * e0 + k31 * e1
                    # row j of H Pp is [Pp_0j] and [Pp_1j]
                    c00 = b00 - k00 * b00 - k01 * b01
                    c01 = b01 - k00 * b01 - k01 * b11
                    c02 = b02 - k00 * b02 - k01 * b12
                    c03 = b03 - k00 * b03 - k01 * b13
                    c11 = b11 - k10 * b01 - k11 * b11
                    c12 = b12 - k10 * b02 - k11 * b12
                    c13 = b13 - k10 * b03 - k11 * b13
                    c22 = b22 - k20 * b02 - k21 * b12
                    c23 = b23 - k20 * b03 - k21 * b13
                    c33 = b33 - k30 * b03 - k31 * b13
                    P[r, 0, 0], P[r, 1, 1], P[r, 2, 2], P[r, 3, 3] = c00, c11, c22, c33
                    P[r, 0, 1] = P[r, 1, 0] = c01
                    P[r, 0, 2] = P[r, 2, 0] = c02
                    P[r, 0, 3] = P[r, 3, 0] = c03
                    P[r, 1, 2] = P[r, 2, 1] = c12
                    P[r, 1, 3] = P[r, 3, 1] = c13
                    P[r, 2, 3] = P[r, 3, 2] = c23
                    t[r] = ts
                    status[r, k] = 0
            if init:
                if status[r, k] != 2:
                    status[r, k] = 1
                n_out[r] = 0
                t[r] = ts
                x[r, 0] = z0
                x[r, 1] = z1
                x[r, 2] = 0.0
                x[r, 3] = 0.0
                for i in range(4):
                    for j in range(4):
                        P[r, i, j] = 0.0
                P[r, 0, 0] = r00
                P[r, 0, 1] = P[r, 1, 0] = r01
                P[r, 1, 1] = r11
                P[r, 2, 2] = v0
                P[r, 3, 3] = v0


def update(state: TrackState, t, position, covariance, accel_psd: float, *, valid=None,
           gate: float | None = None, reset_after: int = 5, init_velocity_var: float = 1.0
           ) -> tuple[TrackState, UpdateReport]:
    """Use the samples delivered now: K samples a rover (pad with ``valid`` False or NaN).

    ``t`` (R, K) time stamps; ``position`` (R, K, 2) or (R, K, 3) and ``covariance`` (R, K, 2, 2) or
    (R, K, 3, 3) (the floor part is used); ``accel_psd`` q in m²/s³; ``gate`` the NIS threshold
    (default :func:`gate_threshold` (0.9999, 2) ≈ 18.4); see the module docstring for the policy.
    Returns the new state and an :class:`UpdateReport` (R, K) in the order given. The input state is
    not modified.
    """
    q = positive(accel_psd, "accel_psd")
    gate = _DEFAULT_GATE if gate is None else positive(gate, "gate")
    if isinstance(reset_after, bool) or not isinstance(reset_after, (int, np.integer)) or reset_after < 1:
        raise ValueError(f"Expected `reset_after` to be a positive integer, got {reset_after!r}.")
    v0 = positive(init_velocity_var, "init_velocity_var")
    r = len(state)
    ts = array(t, "t", (), 2)
    pos, cov = floor_part(position, covariance)
    if ts.shape[0] != r or pos.shape[:2] != ts.shape:
        raise ValueError(f"Expected `t` (R, K) and `position` (R, K, 2|3) with R = {r}, got {ts.shape} and {pos.shape}.")
    if valid is not None:
        valid = np.asarray(valid, dtype=bool)
        if valid.shape != ts.shape:
            raise ValueError(f"Expected `valid` to have shape {ts.shape}, got {valid.shape}.")
        ts = np.where(valid, ts, np.nan)
    sort = ts.shape[1] > 1 and not np.all(ts[:, 1:] >= ts[:, :-1])   # a NaN also fails the test
    order = np.argsort(ts, axis=1, kind="stable") if sort else np.zeros((1, 1), np.int64)  # NaN sorts last
    ts, pos, cov = np.ascontiguousarray(ts), np.ascontiguousarray(pos), np.ascontiguousarray(cov)
    tt, x, P, n_out = state.t.copy(), state.x.copy(), state.P.copy(), state.n_outliers.copy()
    status = np.full(ts.shape, SampleStatus.EMPTY, dtype=np.int8)
    nis = np.full(ts.shape, np.nan)
    _update_kernel(tt, x, P, n_out, sort, order.astype(np.int64, copy=False), ts, pos, cov, q, gate, int(reset_after), v0, status, nis)
    return TrackState(t=tt, x=x, P=P, n_outliers=n_out), UpdateReport(status=status, nis=nis)


def innovation_health(nis, used, *, dof: int = 2, confidence: float = 0.95) -> InnovationHealth:
    """Is each filter consistent? ``nis`` (R, N) and ``used`` (R, N) bool over a window of samples.

    For a consistent filter the NIS of used samples are χ²(dof), so ``N · mean`` is χ²(N·dof) (Bar-Shalom
    et al. 2001, 5.4.2); the mean is tested against that distribution's two-sided interval.
    """
    nis = array(nis, "nis", (), 2)
    used = np.asarray(used, dtype=bool)
    if used.shape != nis.shape:
        raise ValueError(f"Expected `used` to have shape {nis.shape}, got {used.shape}.")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"Expected `confidence` in (0, 1), got {confidence!r}.")
    used = used & np.isfinite(nis)
    n = used.sum(axis=1)
    total = np.where(used, nis, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, total / np.maximum(n, 1), np.nan)
        alpha = 1.0 - confidence
        lower = np.where(n > 0, chi2_ppf(alpha / 2, np.maximum(n, 1) * dof) / np.maximum(n, 1), np.nan)
        upper = np.where(n > 0, chi2_ppf(1 - alpha / 2, np.maximum(n, 1) * dof) / np.maximum(n, 1), np.nan)
    return InnovationHealth(mean_nis=mean, count=n, lower=lower, upper=upper,
                            consistent=(n > 0) & (mean >= lower) & (mean <= upper), too_high=(n > 0) & (mean > upper))
