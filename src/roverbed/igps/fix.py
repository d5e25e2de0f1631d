"""Position fix from sweep angles: weighted least squares on the fan planes (thesis 1.1.3).

Every fan crossing says that the receiver lies in a plane: ``N_ij · (R − T_i) = 0`` (eq. 1.1), linear
in ``R``. The solver

1. starts from the unweighted linear least-squares point of all planes;
2. refines it by Gauss–Newton on the angle residuals ``e_ij = N_ij·(R − T_i) / s_ij`` with
   ``s_ij = (a_i × N_ij)·(R − T_i)`` (``a_i`` the spin axis), which to first order is the measured
   minus the predicted sweep angle, weighted by the inverse of each transmitter's 2×2 sweep-angle
   covariance — this is maximum likelihood for Gaussian angle noise;
3. returns the covariance ``(Σ Jᵀ C⁻¹ J)⁻¹`` (J = N/s, the sweep-angle Jacobian; it is the
   Cramér–Rao bound at the solution), the χ² of the residuals and which transmitters it used.

A fix needs two transmitters (four planes for three unknowns). A χ² above the gate marks an
inconsistent measurement. With four or more transmitters the solver then drops each transmitter in
turn and keeps the subset that passes best (one outlier — multipath, thesis 1.1.4 — is removed).
With three, each subset left is a pair with one degree of freedom, and a pair holding the faulty
transmitter can absorb its error and pass as well as the clean pair: the outlier is dropped only when
every other pair was solved and fails the best one by more than the gate (a clean pair does that with
probability ``false_alarm``); otherwise the fix is AMBIGUOUS. With two transmitters the one degree
of freedom cannot tell a faulty transmitter from a good one at all, and one fault can move the
position without raising χ²: a fix that passes is UNCHECKED — a position, which the consumers use
(it is the thesis's two-transmitter room), but not OK.

Anything that cannot give a trustworthy position — fewer than two transmitters, a degenerate
geometry, a solution behind a fan, a χ² that fails the gate, an outlier that cannot be told — is a
"no fix": status code, NaN position, never an exception. What the gate cannot promise: a fault
small enough to pass it (a few tens of σ of angle on one transmitter) moves the position without
being seen, with any number of transmitters; ``bench/bench_fix_faults.py`` measures how far.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from .._jit import njit
from .._stats import chi2_isf

from .room import Room

__all__ = ["FixStatus", "FixResult", "has_position", "is_checked", "solve_fixes", "solve_fix"]


class FixStatus(enum.IntEnum):
    """Outcome of one fix. OK, OUTLIER_DROPPED and UNCHECKED carry a position (:func:`has_position`)."""

    OK = 0
    OUTLIER_DROPPED = 1
    TOO_FEW = 2          # fewer than two transmitters seen
    DEGENERATE = 3       # geometry leaves the position (nearly) free
    INCONSISTENT = 4     # residuals fail the χ² gate and no single transmitter explains it
    BEHIND = 5           # the least-squares point lies behind a fan: the angles cannot be right
    UNCHECKED = 6        # two transmitters: a position, but one fault in a transmitter can move it unseen
    AMBIGUOUS = 7        # three transmitters fail the gate and more than one of them could be the faulty one


def has_position(status):
    """True where a fix status (a code or an array of them) carries a position: OK, OUTLIER_DROPPED
    or UNCHECKED. The one test of a usable fix; :attr:`FixResult.ok` is it for a batch."""
    s = np.asarray(status)
    return (s <= FixStatus.OUTLIER_DROPPED) | (s == FixStatus.UNCHECKED)


def is_checked(status):
    """True where a fix status carries a position that the χ² gate has checked against a single faulty
    transmitter: OK or OUTLIER_DROPPED (three or more transmitters). :attr:`FixResult.checked` for a batch."""
    return np.asarray(status) <= FixStatus.OUTLIER_DROPPED


@dataclass(frozen=True)
class FixResult:
    """A batch of fixes. Shapes: position (B, 3) (NaN without a fix), covariance (B, 3, 3),
    chi2 (B,), dof (B,), rms_residual (B,) RMS angle residual in radians, used (B, M) bool, status (B,) int8."""

    position: np.ndarray
    covariance: np.ndarray
    chi2: np.ndarray
    dof: np.ndarray
    rms_residual: np.ndarray
    used: np.ndarray
    status: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        """True where the fix has a position, (B,)."""
        return has_position(self.status)

    @property
    def checked(self) -> np.ndarray:
        """True where the fix has a position checked against one faulty transmitter, (B,)."""
        return is_checked(self.status)

    def __len__(self) -> int:
        return self.position.shape[0]


@njit(cache=True, nogil=True)
def _inv3(H, out):
    """Inverse of a symmetric 3×3 by cofactors; returns the determinant."""
    a, b, c = H[0, 0], H[0, 1], H[0, 2]
    d, e, f = H[1, 1], H[1, 2], H[2, 2]
    A = d * f - e * e
    Bc = c * e - b * f
    C = b * e - c * d
    det = a * A + b * Bc + c * C
    if not (det > 0.0):
        return det
    inv = 1.0 / det
    out[0, 0] = A * inv
    out[0, 1] = Bc * inv
    out[0, 2] = C * inv
    out[1, 0] = Bc * inv
    out[1, 1] = (a * f - c * c) * inv
    out[1, 2] = (b * c - a * e) * inv
    out[2, 0] = C * inv
    out[2, 1] = out[1, 2]
    out[2, 2] = (a * d - b * b) * inv
    return det


@njit(cache=True, nogil=True)
def _solve_subset(use, N, F, T, axes, W, R, cov, n_iter, max_var, chi_out, H, Hi, g, e, J):
    """Solve with the transmitters in ``use``; R holds the start on entry (ignored when its first
    element is NaN: the linear start is used). Returns a FixStatus code; chi_out[0] = χ².
    H, Hi (3, 3), g (3,), e (2,), J (2, 3): scratch."""
    M = T.shape[0]
    if math.isnan(R[0]):
        H[:, :] = 0.0
        g[:] = 0.0
        # 1. linear start: unweighted least squares on the planes N·R = N·T
        for i in range(M):
            if use[i]:
                for j in range(2):
                    nt = N[i, j, 0] * T[i, 0] + N[i, j, 1] * T[i, 1] + N[i, j, 2] * T[i, 2]
                    for p in range(3):
                        g[p] += N[i, j, p] * nt
                        for q in range(3):
                            H[p, q] += N[i, j, p] * N[i, j, q]
        tr = H[0, 0] + H[1, 1] + H[2, 2]
        det = _inv3(H, Hi)
        if not (det > 1e-14 * tr * tr * tr):
            return 3
        for p in range(3):
            R[p] = Hi[p, 0] * g[0] + Hi[p, 1] * g[1] + Hi[p, 2] * g[2]
    chi = 0.0
    sse = 0.0
    for it in range(n_iter + 1):
        H[:, :] = 0.0
        g[:] = 0.0
        chi = 0.0
        sse = 0.0
        for i in range(M):
            if not use[i]:
                continue
            r0 = R[0] - T[i, 0]
            r1 = R[1] - T[i, 1]
            r2 = R[2] - T[i, 2]
            for j in range(2):
                n0, n1, n2 = N[i, j, 0], N[i, j, 1], N[i, j, 2]
                a0, a1, a2 = axes[i, 0], axes[i, 1], axes[i, 2]
                s = (a1 * n2 - a2 * n1) * r0 + (a2 * n0 - a0 * n2) * r1 + (a0 * n1 - a1 * n0) * r2
                if s == 0.0:
                    return 3
                e[j] = (n0 * r0 + n1 * r1 + n2 * r2) / s
                J[j, 0] = n0 / s
                J[j, 1] = n1 / s
                J[j, 2] = n2 / s
            w00, w01, w11 = W[i, 0, 0], W[i, 0, 1], W[i, 1, 1]
            chi += w00 * e[0] * e[0] + 2.0 * w01 * e[0] * e[1] + w11 * e[1] * e[1]
            sse += e[0] * e[0] + e[1] * e[1]
            we0 = w00 * e[0] + w01 * e[1]
            we1 = w01 * e[0] + w11 * e[1]
            for p in range(3):
                g[p] += J[0, p] * we0 + J[1, p] * we1
                wj0 = w00 * J[0, p] + w01 * J[1, p]
                wj1 = w01 * J[0, p] + w11 * J[1, p]
                for q in range(3):
                    H[p, q] += wj0 * J[0, q] + wj1 * J[1, q]
        det = _inv3(H, Hi)
        if not (det > 0.0) or not math.isfinite(det):
            return 3
        if it == n_iter:
            break
        for p in range(3):
            R[p] -= Hi[p, 0] * g[0] + Hi[p, 1] * g[1] + Hi[p, 2] * g[2]
    for p in range(3):
        for q in range(3):
            cov[p, q] = Hi[p, q]
    chi_out[0] = chi
    chi_out[1] = sse
    if Hi[0, 0] + Hi[1, 1] + Hi[2, 2] > max_var:
        return 3
    for i in range(M):
        if use[i]:
            for j in range(2):
                fr = F[i, j, 0] * (R[0] - T[i, 0]) + F[i, j, 1] * (R[1] - T[i, 1]) + F[i, j, 2] * (R[2] - T[i, 2])
                if fr <= 0.0:
                    return 5
    return 0


@njit(cache=True, nogil=True)
def _fix_kernel(sweep, W, Q, n0, f0, T, axes, gate, n_iter, max_var, reject,
                pos, cov, chi_arr, sse_arr, dof_arr, used, status):
    _fix_rows(0, sweep.shape[0], sweep, W, Q, n0, f0, T, axes, gate, n_iter, max_var, reject, pos, cov, chi_arr,
              sse_arr, dof_arr, used, status)


@njit(cache=True, nogil=True)
def _fix_rows(lo, hi, sweep, W, Q, n0, f0, T, axes, gate, n_iter, max_var, reject,
              pos, cov, chi_arr, sse_arr, dof_arr, used, status):
    """The fixes of rows ``lo .. hi`` (:func:`_fix_kernel`: all of them)."""
    M = sweep.shape[1]
    N = np.empty((M, 2, 3))
    F = np.empty((M, 2, 3))
    use = np.zeros(M, dtype=np.bool_)
    trial = np.zeros(M, dtype=np.bool_)
    R = np.empty(3)
    Rt = np.empty(3)
    C = np.empty((3, 3))
    Ct = np.empty((3, 3))
    chi = np.zeros(2)
    chit = np.zeros(2)
    H, Hi, g, e, J = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3), np.zeros(2), np.zeros((2, 3))
    for k in range(lo, hi):
        nvalid = 0
        for i in range(M):
            th0, th1 = sweep[k, i, 0], sweep[k, i, 1]
            use[i] = math.isfinite(th0) and math.isfinite(th1)
            if use[i]:
                nvalid += 1
                for j in range(2):
                    ct = math.cos(sweep[k, i, j])
                    st = math.sin(sweep[k, i, j])
                    hx = n0[i, j, 0] * ct - n0[i, j, 1] * st
                    hy = n0[i, j, 0] * st + n0[i, j, 1] * ct
                    hz = n0[i, j, 2]
                    fx = f0[i, j, 0] * ct - f0[i, j, 1] * st
                    fy = f0[i, j, 0] * st + f0[i, j, 1] * ct
                    fz = f0[i, j, 2]
                    for p in range(3):
                        N[i, j, p] = Q[i, p, 0] * hx + Q[i, p, 1] * hy + Q[i, p, 2] * hz
                        F[i, j, p] = Q[i, p, 0] * fx + Q[i, p, 1] * fy + Q[i, p, 2] * fz
        for p in range(3):
            pos[k, p] = math.nan
            for q in range(3):
                cov[k, p, q] = math.nan
        chi_arr[k] = math.nan
        sse_arr[k] = math.nan
        dof_arr[k] = 0
        for i in range(M):
            used[k, i] = False
        if nvalid < 2:
            status[k] = 2
            continue
        R[0] = math.nan
        st_code = _solve_subset(use, N, F, T, axes, W[k], R, C, n_iter, max_var, chi, H, Hi, g, e, J)
        ndof = 2 * nvalid - 3
        if st_code == 0 and chi[0] > gate[ndof]:
            st_code = 4
        if st_code != 0 and reject and nvalid >= 3:
            # leave one transmitter out at a time; keep the subset that passes the gate best
            best = math.inf
            second = math.inf
            drop = -1
            unsolved = False
            for d in range(M):
                if not use[d]:
                    continue
                for i in range(M):
                    trial[i] = use[i]
                trial[d] = False
                Rt[0] = math.nan
                code = _solve_subset(trial, N, F, T, axes, W[k], Rt, Ct, n_iter, max_var, chit, H, Hi, g, e, J)
                if code == 0:
                    score = chit[0] / gate[ndof - 2]
                    if score < best:
                        second = best
                        best = score
                        drop = d
                    elif score < second:
                        second = score
                elif code == 3:
                    unsolved = True
            if drop >= 0 and best <= 1.0:
                if nvalid == 3 and (unsolved or second - best <= 1.0):
                    # each pair left has one degree of freedom, and a pair holding the faulty
                    # transmitter can absorb its error: unless every other pair was solved and its χ²
                    # exceeds the best one's by more than the gate (a clean pair does so with
                    # probability false_alarm), which transmitter is wrong is not known
                    st_code = 7
                else:
                    use[drop] = False
                    R[0] = math.nan
                    _solve_subset(use, N, F, T, axes, W[k], R, C, n_iter, max_var, chi, H, Hi, g, e, J)
                    ndof -= 2
                    st_code = 1
        elif st_code == 0 and nvalid == 2:
            st_code = 6
        status[k] = st_code
        if st_code <= 1 or st_code == 6:
            for p in range(3):
                pos[k, p] = R[p]
                for q in range(3):
                    cov[k, p, q] = C[p, q]
            chi_arr[k] = chi[0]
            sse_arr[k] = chi[1]
            dof_arr[k] = ndof
            for i in range(M):
                used[k, i] = use[i]


def _inv3_batch(H: np.ndarray) -> np.ndarray:
    """Inverse of symmetric 3×3 matrices (..., 3, 3); NaN where not positive definite."""
    flat = np.ascontiguousarray(H.reshape(-1, 3, 3))
    out = np.full(flat.shape, np.nan)
    _inv3_many(flat, out)
    return out.reshape(H.shape)


@njit(cache=True, nogil=True)
def _inv3_many(H, out):
    tmp = np.empty((3, 3))
    for k in range(H.shape[0]):
        if _inv3(H[k], tmp) > 0.0:
            out[k] = tmp


def _weights(room: Room, B: int, sigma, angle_cov) -> np.ndarray:
    M = len(room)
    if angle_cov is not None:
        C = np.asarray(angle_cov, dtype=float)
        if C.shape[-2:] != (2, 2):
            raise ValueError(f"Expected `angle_cov` to have shape (..., {M}, 2, 2), got {C.shape}.")
        try:
            C = np.broadcast_to(C, (B, M, 2, 2))
        except ValueError:
            raise ValueError(f"Expected `angle_cov` to have shape (..., {M}, 2, 2) broadcastable to "
                             f"({B}, {M}, 2, 2), got {C.shape}.") from None
        det = C[..., 0, 0] * C[..., 1, 1] - C[..., 0, 1] * C[..., 1, 0]
        # NaN marks a transmitter not seen, whose weights are never used
        finite = np.isfinite(det) & np.isfinite(C[..., 0, 0])
        if np.any(finite & ~((det > 0) & (C[..., 0, 0] > 0))):
            raise ValueError("`angle_cov` must be positive definite")
        W = np.empty((B, M, 2, 2))
        W[..., 0, 0] = C[..., 1, 1] / det
        W[..., 1, 1] = C[..., 0, 0] / det
        W[..., 0, 1] = W[..., 1, 0] = -C[..., 0, 1] / det
        return W
    s = np.asarray(sigma, dtype=float)
    try:
        s = np.broadcast_to(s, (B, M))
    except ValueError:
        raise ValueError(f"Expected `sigma` to be a number or an array broadcastable to ({B}, {M}), "
                         f"got shape {s.shape}.") from None
    if not np.all(s > 0):
        raise ValueError("`sigma` must be positive")
    W = np.zeros((B, M, 2, 2))
    W[..., 0, 0] = W[..., 1, 1] = 1.0 / s**2
    return W


_GATES: dict[float, np.ndarray] = {}


def _gate(probability: float, max_dof: int) -> np.ndarray:
    key = (probability, max_dof)
    if key not in _GATES:
        g = np.full(max_dof + 1, np.inf)
        g[1:] = chi2_isf(probability, np.arange(1, max_dof + 1))
        _GATES[key] = g
    return _GATES[key]


def solve_fixes(room: Room, sweep: np.ndarray, *, sigma: float | np.ndarray = 5e-6,
                angle_cov: np.ndarray | None = None, reject_outliers: bool = True,
                false_alarm: float = 1e-4, max_position_std: float = 0.05, iterations: int = 3) -> FixResult:
    """Receiver positions from sweep angles.

    Parameters
    ----------
    sweep : (B, M, 2) array
        Sweep angles (rad) per fix, transmitter (room order) and fan; NaN where a transmitter was
        not seen. One fix is a batch of one: shape (1, M, 2).
    sigma : float or (B, M) array
        Standard deviation of each sweep angle (rad), used when ``angle_cov`` is not given.
    angle_cov : (B, M, 2, 2) array, optional
        Covariance of the two sweep angles of each transmitter (rad²), broadcastable.
    reject_outliers : bool
        With three or more transmitters, drop one that makes the residuals fail the gate (with three,
        only when it can be told from the others; else the fix is AMBIGUOUS).
    false_alarm : float
        Probability that a consistent measurement fails the χ² gate.
    max_position_std : float
        A fix whose √trace(covariance) exceeds this (m) is refused as DEGENERATE.

    Returns
    -------
    FixResult
    """
    s = np.asarray(sweep, dtype=float)
    M = len(room)
    if s.ndim != 3 or s.shape[1:] != (M, 2):
        raise ValueError(f"Expected `sweep` to have shape (B, {M}, 2), got {s.shape}.")
    if not 0 < false_alarm < 1:
        raise ValueError("`false_alarm` must be in (0, 1)")
    if not max_position_std > 0:
        raise ValueError("`max_position_std` must be positive")
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or iterations < 0:
        raise ValueError(f"`iterations` must be a non-negative integer, got {iterations!r}")
    B = s.shape[0]
    W = _weights(room, B, sigma, angle_cov)
    pos = np.empty((B, 3))
    cov = np.empty((B, 3, 3))
    chi = np.empty(B)
    sse = np.empty(B)
    dof = np.empty(B, dtype=np.int64)
    used = np.empty((B, M), dtype=np.bool_)
    status = np.empty(B, dtype=np.int8)
    _fix_kernel(np.ascontiguousarray(s), W, room.matrices, room.normals0, room.rays0, room.positions,
                np.ascontiguousarray(room.spin_axes), _gate(false_alarm, 2 * M - 3), iterations,
                max_position_std**2, reject_outliers, pos, cov, chi, sse, dof, used, status)
    rms = np.sqrt(sse / np.maximum(2 * used.sum(axis=1), 1))
    return FixResult(pos, cov, chi, dof, rms, used, status)


def solve_fix(room: Room, sweep: np.ndarray, **kwargs) -> FixResult:
    """One fix: ``sweep`` (M, 2); a :class:`FixResult` batch of one."""
    return solve_fixes(room, np.asarray(sweep, dtype=float)[None], **kwargs)
