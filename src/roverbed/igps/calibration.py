"""Transmitter calibration by bundle adjustment (thesis 1.1.2–1.1.3).

A receiver is placed at P unknown points and every transmitter that sees it records its two sweep
angles. Each fan crossing says that the point lies in a fan plane (eq. 1.1–1.2)

    N_ij · (R_k − T_i) = 0,   N_ij = Q_i · Rz(θ_ij) · n0_j,

the same model the position fix uses (:mod:`roverbed.igps.fix`). The bundle adjustment solves for
every transmitter pose (T_i, Q_i) and every point R_k at once by minimising the angle residuals

    e_ijk = atan2(−N_ij·(R_k − T_i), −(a_i × N_ij)·(R_k − T_i))      (a_i = Q_i·ez, the spin axis)

which near a fit is N·(R − T)/((a × N)·(R − T)) — to first order the measured minus the predicted
sweep angle, the form :func:`solve_fixes` uses — and stays within ±π, reaching ±π on the far half of
the fan plane (where (a × N)·(R − T) > 0; it is < 0 on the fan itself). ``scipy.optimize.least_squares``
works on an analytic sparse Jacobian (LSMR steps; exact dense steps where those stall), first with a
Huber loss whose knee comes down to 3σ, to find the odd bad ray; rays that fail a χ² test (one per
point per round) are left out, rays the solution explains are taken back, and a final plain
least-squares pass gives the solution and, from its Jacobian, the covariance (Schur complement on
the points).

**Gauge.** Angles fix the layout only up to a similarity (7 degrees of freedom). The thesis fixes
transmitter 1 at the origin with its spin axis along Z, and transmitter 2 on the X axis; that is 8
constraints (with the scale bar) and holds only when transmitter 2 is level in transmitter 1's
frame. The parameters the thesis actually eliminates — X, Y, Z and the tilt about x of transmitter
1, Y and Z of transmitter 2 — are 6, and with the scale they make a consistent 7-dof gauge, which
roverbed uses:

* transmitter 1 (the lowest id) at the origin;
* transmitter 2 (the next id) on the +X axis (Y = Z = 0);
* transmitter 1's spin axis in the XZ plane, pointing to +Z (its rotation is Ry(β)·Rz(γ));
* the scale from the scale bar: two observed points a known distance apart.

These hold exactly: they are not free parameters. Surveyed points (known coordinates) may be given
instead of, or beside, the scale bar; the solution is then mapped into their frame by a similarity
(:func:`similarity_transform`, Umeyama's method) — the "simple linear transformation" of 1.1.2.

**Initial guess** (nobody types rough poses): sweep angles give unit directions in each transmitter
frame (:func:`roverbed.igps.geometry.directions_from_sweep`). For the two transmitters that share
most points, the relative pose comes from the essential matrix on those bearing vectors (as for
omnidirectional cameras), refined and checked for cheirality (every point in front of both
transmitters along its ray); with fewer than 8 shared points or a failed linear estimate, a
multi-start search over rotations finds it. Points are triangulated; every further transmitter is
placed by resection (bearing vectors to known points: a linear estimate, refined, with the same
fall-back search) and more points are triangulated, until all are placed.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation
from scipy.stats import chi2 as _chi2

from .._validate import InputError
from .fix import solve_fixes
from .geometry import directions_from_sweep, sweep_angles
from .room import Room, Transmitter

__all__ = ["CalibrationResult", "SimulatedCalibration", "calibrate", "simulate_calibration", "to_gauge",
           "similarity_transform", "transform_room", "MIN_POINTS", "MIN_POINTS_PER_TRANSMITTER"]

log = logging.getLogger(__name__)

MIN_POINTS = 6
"""Fewest points a calibration accepts (thesis 1.1.2: "six distinct locations")."""
MIN_POINTS_PER_TRANSMITTER = 6
"""Fewest points (seen by another transmitter too) each transmitter must see."""

_EZ = np.array([0.0, 0.0, 1.0])
_EY = np.array([0.0, 1.0, 0.0])
_FLAT = 0.01          # a point cloud thinner than this fraction of its extent counts as planar (or linear)
_OUTLIER_P = 1e-4     # false-alarm probability of the per-observation residual test
_DENSE_MAX = 800      # bundles with at most this many parameters may take exact (dense) trust-region steps
_REFINE = 4          # multi-start: refine this many of the best distinct local solutions
_INIT_SCALE = 1e-4    # rad: the initial guess's robust loss treats misfits well above this as bad rays
_MAX_REL_STD = 0.05   # a transmitter position known worse than this fraction of the layout's size is "free"


# ---------------------------------------------------------------------------------------------
# small rotation helpers (batched)

def _skew(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def _left_jacobian(w: np.ndarray) -> np.ndarray:
    """Left Jacobian of SO(3) at rotation vectors w (..., 3): Exp(w + δ) ≈ Exp(J·δ)·Exp(w). (..., 3, 3)."""
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    K = _skew(w)
    small = th < 1e-6
    ths = np.where(small, 1.0, th)
    a = np.where(small, 0.5 - th**2 / 24.0, (1.0 - np.cos(ths)) / ths**2)
    b = np.where(small, 1.0 / 6.0 - th**2 / 120.0, (ths - np.sin(ths)) / ths**3)
    return np.eye(3) + a * K + b * (K @ K)


def _ry(b: float) -> np.ndarray:
    c, s = math.cos(b), math.sin(b)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(g: float) -> np.ndarray:
    c, s = math.cos(g), math.sin(g)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# ---------------------------------------------------------------------------------------------
# similarity transforms and the gauge

def similarity_transform(src: np.ndarray, dst: np.ndarray, *, with_scale: bool = True
                         ) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity ``dst ≈ s·R·src + t`` (Umeyama 1991) for point sets (N, 3), N ≥ 3.

    Returns (s, R (3, 3) proper rotation, t (3,)); s = 1 when ``with_scale`` is False.
    """
    a = np.asarray(src, dtype=float)
    b = np.asarray(dst, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape != b.shape:
        raise ValueError(f"Expected `src` and `dst` to have the same shape (N, 3), got {a.shape} and {b.shape}.")
    if a.shape[0] < 3:
        raise ValueError("`src` needs at least 3 points")
    ma, mb = a.mean(0), b.mean(0)
    A, B = a - ma, b - mb
    U, S, Vt = np.linalg.svd(B.T @ A / a.shape[0])
    D = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2] = -1.0
    R = U @ np.diag(D) @ Vt
    s = float((S * D).sum() / (A**2).sum(1).mean()) if with_scale else 1.0
    return s, R, mb - s * R @ ma


def transform_room(room: Room, s: float, R: np.ndarray, t: np.ndarray, name: str | None = None) -> Room:
    """The room mapped by the similarity x → s·R·x + t (transmitter positions and orientations)."""
    txs = []
    for tr in room.transmitters:
        p = s * R @ np.asarray(tr.position) + t
        Q = R @ tr.matrix
        txs.append(Transmitter(tr.id, tuple(float(v) for v in p),
                               tuple(float(v) for v in Rotation.from_matrix(Q).as_euler("xyz")), tr.spin_hz, tr.fans))
    return Room(tuple(txs), name=name or room.name, floor=None)


def _gauge_frame(T1: np.ndarray, T2: np.ndarray, a1: np.ndarray) -> np.ndarray:
    """Rotation G (rows ex', ey', ez') putting T2 − T1 on +X and the spin axis a1 in the XZ plane, +Z side."""
    ex = _unit(T2 - T1)
    ey = np.cross(a1, ex)
    n = np.linalg.norm(ey)
    if n < 1e-6:
        raise InputError("transmitter 2 lies on transmitter 1's spin axis: the gauge (transmitter 2 on the X axis, "
                         "transmitter 1's spin axis in the XZ plane) is undefined")
    ey /= n
    return np.stack([ex, ey, np.cross(ex, ey)])


def to_gauge(room: Room) -> tuple[Room, np.ndarray, np.ndarray]:
    """The room in the calibration gauge (rigid motion, no scaling): its first transmitter at the
    origin with its spin axis in the XZ plane (+Z side), its second on the +X axis.

    Returns (room in the gauge, R (3, 3), t (3,)) with x_gauge = R·x + t.
    """
    G = _gauge_frame(room.positions[0], room.positions[1], room.spin_axes[0])
    t = -G @ room.positions[0]
    return transform_room(room, 1.0, G, t), G, t


# ---------------------------------------------------------------------------------------------
# measurement model

def _fan_vectors(fans: Room, tx: np.ndarray, sweep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Transmitter-frame fan normals and centre rays at the measured head angles, (K, 2, 3) each."""
    n0 = fans.normals0[tx]
    f0 = fans.rays0[tx]
    c, s = np.cos(sweep)[..., None], np.sin(sweep)[..., None]

    def rot(v):
        return np.concatenate([v[..., :1] * c - v[..., 1:2] * s, v[..., :1] * s + v[..., 1:2] * c, v[..., 2:]], -1)
    return rot(n0), rot(f0)


def _local_directions(fans: Room, tx: np.ndarray, sweep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions (K, 3) from each transmitter to its receiver (its own frame), and whether the
    two angles are consistent (the line common to both fan planes lies on both fans' half-planes)."""
    K, M = tx.shape[0], len(fans)
    full = np.full((K, M, 2), np.nan)
    full[np.arange(K), tx] = sweep
    d = directions_from_sweep(fans, full)[np.arange(K), tx]
    _, f = _fan_vectors(fans, tx, sweep)
    ok = np.all(np.isfinite(d), axis=1) & (np.einsum("ki,ki->k", d, f[:, 1]) > 0) & \
        (np.einsum("ki,ki->k", d, f[:, 0]) > 0)
    return d, ok


# ---------------------------------------------------------------------------------------------
# initial guess

def _triangulate(T: np.ndarray, W: np.ndarray, pt: np.ndarray, P: int) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares intersection of rays T[k] + λ W[k] grouped by point index pt → (P, 3), count (P,)."""
    A = np.zeros((P, 3, 3))
    b = np.zeros((P, 3))
    Pm = np.eye(3) - W[:, :, None] * W[:, None, :]
    np.add.at(A, pt, Pm)
    np.add.at(b, pt, np.einsum("kij,kj->ki", Pm, T))
    cnt = np.bincount(pt, minlength=P)
    X = np.full((P, 3), np.nan)
    good = cnt >= 2
    if good.any():
        X[good] = np.linalg.solve(A[good] + 1e-15 * np.eye(3), b[good][..., None])[..., 0]
    return X, cnt


def _epipolar_residual(R: np.ndarray, c: np.ndarray, da: np.ndarray, db: np.ndarray) -> np.ndarray:
    nrm = np.cross(c, db @ R.T)
    return np.einsum("ki,ki->k", da, nrm) / np.maximum(np.linalg.norm(nrm, axis=1), 1e-12)


def _two_view_depths(R: np.ndarray, c: np.ndarray, da: np.ndarray, db: np.ndarray) -> np.ndarray:
    """Depths (λa, λb) with λa·da ≈ c + λb·R·db, (n, 2)."""
    wb = db @ R.T
    A = np.stack([da, -wb], axis=-1)                       # (n, 3, 2)
    AtA = np.einsum("kia,kib->kab", A, A)
    Atb = np.einsum("kia,i->ka", A, c)
    det = AtA[:, 0, 0] * AtA[:, 1, 1] - AtA[:, 0, 1] ** 2
    det = np.where(np.abs(det) < 1e-15, np.nan, det)
    la = (AtA[:, 1, 1] * Atb[:, 0] - AtA[:, 0, 1] * Atb[:, 1]) / det
    lb = (AtA[:, 0, 0] * Atb[:, 1] - AtA[:, 0, 1] * Atb[:, 0]) / det
    return np.stack([la, lb], -1)


def _cheirality(R, c, da, db) -> float:
    lam = _two_view_depths(R, c, da, db)
    return float(np.mean(np.all(lam > 0, axis=1)))


def _in_front(frac: float, n: int) -> bool:
    """Enough points in front of the transmitters: all but one in ten (at least one may be a bad ray)."""
    return frac * n >= n - max(1, n // 10) - 1e-9


def _refine_relative(R0: np.ndarray, c0: np.ndarray, da: np.ndarray, db: np.ndarray):
    e1 = np.cross(c0, [1.0, 0.0, 0.0] if abs(c0[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(c0, e1)

    def unpack(x):
        return Rotation.from_rotvec(x[:3]).as_matrix() @ R0, _unit(c0 + x[3] * e1 + x[4] * e2)

    def fun(x):
        R, c = unpack(x)
        return _epipolar_residual(R, c, da, db)

    sol = least_squares(fun, np.zeros(5), method="trf", loss="soft_l1", f_scale=_INIT_SCALE, xtol=1e-10, ftol=1e-10,
                        max_nfev=100)
    R, c = unpack(sol.x)
    return R, c, np.abs(sol.fun)


def _essential_candidates(da: np.ndarray, db: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The four (R, c) decompositions of the linear 8-point essential matrix (da·[c]×R·db = 0)."""
    A = (da[:, :, None] * db[:, None, :]).reshape(-1, 9)
    E = np.linalg.svd(A, full_matrices=False)[2][-1].reshape(3, 3)
    U, _, Vt = np.linalg.svd(E)
    if np.linalg.det(U) < 0:
        U = -U
    if np.linalg.det(Vt) < 0:
        Vt = -Vt
    W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    out = []
    for R in (U @ W @ Vt, U @ W.T @ Vt):
        for c in (U[:, 2], -U[:, 2]):
            out.append((R, c.copy()))
    return out


def _distinct(Rs: np.ndarray, cs: np.ndarray, tol: float = 1e-3) -> list[int]:
    """Indices of the poses (Rs (S, 3, 3), cs (S, 3)) that differ from every earlier one by more than tol."""
    keep: list[int] = []
    for k in range(Rs.shape[0]):
        if not np.all(np.isfinite(Rs[k])) or not np.all(np.isfinite(cs[k])):
            continue
        if all(np.abs(Rs[k] - Rs[j]).max() > tol or np.abs(cs[k] - cs[j]).max() > tol for j in keep):
            keep.append(k)
    return keep


def _start_rotations() -> np.ndarray:
    g = Rotation.create_group("I")
    half = Rotation.from_rotvec([0.25, 0.35, 0.45])
    return np.concatenate([g.as_matrix(), (g * half).as_matrix()])


def _best(cands, score_fn) -> tuple | None:
    best, best_key = None, None
    for cand in cands:
        key = score_fn(cand)
        if key is not None and (best_key is None or key < best_key):
            best, best_key = cand, key
    return best


def _batched_lm(fun: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, iterations: int = 40,
                scale: float = 1e-2) -> np.ndarray:
    """Levenberg–Marquardt (iteratively reweighted for a Cauchy loss of knee ``scale``) on S independent
    small problems at once: fun maps (S, p) → residuals (S, m). Forward-difference Jacobian; returns
    the parameters (S, p) reached."""
    x = x0.copy()
    S, p = x.shape
    lam = np.full(S, 1e-3)

    def rho(r):      # Cauchy loss: misfits well above `scale` count little (bad rays)
        return (scale**2 * np.log1p((r / scale) ** 2)).sum(1)

    r = fun(x)
    cost = rho(r)
    h = 1e-7
    for _ in range(iterations):
        J = np.stack([(fun(x + h * np.eye(p)[j]) - r) / h for j in range(p)], -1)   # (S, m, p)
        w = 1.0 / (1.0 + (r / scale) ** 2)
        A = np.einsum("smi,sm,smj->sij", J, w, J)
        g = np.einsum("smi,sm->si", J, w * r)
        A_ = A + lam[:, None, None] * (np.eye(p) * np.maximum(np.diagonal(A, axis1=1, axis2=2), 1e-12)[:, None, :])
        step = -np.linalg.solve(A_, g[..., None])[..., 0]
        xn = x + step
        rn = fun(xn)
        cn = rho(rn)
        better = cn < cost
        x[better], r[better], cost[better] = xn[better], rn[better], cn[better]
        lam = np.where(better, lam * 0.3, lam * 10.0)
        if np.all(lam > 1e8):
            break
    return x, cost


def _relative_orientation(da: np.ndarray, db: np.ndarray, ok_rms: float) -> tuple[np.ndarray, np.ndarray]:
    """Pose (R, c) of transmitter b in a's frame (|c| = 1) from shared bearing vectors (n, 3), n ≥ 6."""
    def score(cand):
        R, c, r = cand
        if not _in_front(_cheirality(R, c, da, db), da.shape[0]):
            return None
        return (-int(np.sum(r < ok_rms)), float(np.median(r)))

    cands = []
    if da.shape[0] >= 8:
        for R0, c0 in _essential_candidates(da, db):
            if _cheirality(R0, c0, da, db) > 0.5:
                cands.append(_refine_relative(R0, c0, da, db))
        pick = _best(cands, score)
        if pick is not None and _in_front(float(np.mean(pick[2] < ok_rms)), pick[2].size):
            return pick[0], pick[1]
    # multi-start: local searches from rotations spread over SO(3), batched
    sub = np.linspace(0, da.shape[0] - 1, min(da.shape[0], 24)).astype(int)
    a_, b_ = da[sub], db[sub]
    R0 = np.repeat(_start_rotations(), 2, axis=0)                             # (S, 3, 3)
    rows = np.cross(np.einsum("sij,kj->ski", R0, b_), a_)
    c0 = np.linalg.svd(rows, full_matrices=False)[2][:, -1]
    c0[1::2] *= -1.0
    E1 = _unit(np.cross(c0, np.where(np.abs(c0[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])))
    E2 = np.cross(c0, E1)

    def unpack(x):
        R = Rotation.from_rotvec(x[:, :3]).as_matrix() @ R0
        return R, _unit(c0 + x[:, 3:4] * E1 + x[:, 4:5] * E2)

    def fun(x):
        R, c = unpack(x)
        nrm = np.cross(c[:, None, :], np.einsum("sij,kj->ski", R, b_))
        return np.einsum("ki,ski->sk", a_, nrm) / np.maximum(np.linalg.norm(nrm, axis=-1), 1e-12)

    x, cost = _batched_lm(fun, np.zeros((R0.shape[0], 5)))
    order = np.argsort(cost)
    Rs, cs = unpack(x)
    Rs, cs = Rs[order], cs[order]
    for k in [k for k in _distinct(Rs, cs) if _in_front(_cheirality(Rs[k], cs[k], a_, b_), a_.shape[0])][:_REFINE]:
        cands.append(_refine_relative(Rs[k], cs[k], da, db))
    pick = _best(cands, score)
    if pick is None:
        raise InputError("no consistent relative pose for the first two transmitters: the points leave the geometry "
                         "free (on a line?) or the angles are inconsistent")
    return pick[0], pick[1]


def _resection_residual(Q, c, X, d):
    v = _unit((X - c) @ Q)                                 # Qᵀ(X − c), transmitter frame
    return np.cross(v, d).ravel(), np.einsum("ki,ki->k", v, d)


def _refine_resection(Q0, c0, X, d):
    def fun(x):
        return _resection_residual(Rotation.from_rotvec(x[:3]).as_matrix() @ Q0, c0 + x[3:], X, d)[0]

    sol = least_squares(fun, np.zeros(6), method="trf", loss="soft_l1", f_scale=_INIT_SCALE, xtol=1e-10, ftol=1e-10,
                        max_nfev=100)
    Q, c = Rotation.from_rotvec(sol.x[:3]).as_matrix() @ Q0, c0 + sol.x[3:]
    return Q, c, np.abs(sol.fun).reshape(-1, 3).max(1)


def _resection(X: np.ndarray, d: np.ndarray, ok_rms: float) -> tuple[np.ndarray, np.ndarray]:
    """Pose (Q, c) of a transmitter from its bearing vectors d (n, 3) to known points X (n, 3), n ≥ 4."""
    def score(cand):
        Q, c, r = cand
        front = np.mean(_resection_residual(Q, c, X, d)[1] > 0)
        if not _in_front(front, X.shape[0]):
            return None
        return (-int(np.sum(r < ok_rms)), float(np.median(r)))

    cands = []
    mu, sc = X.mean(0), np.sqrt(((X - X.mean(0)) ** 2).sum(1).mean())
    Xn = (X - mu) / sc
    if X.shape[0] >= 6:
        Xh = np.concatenate([Xn, np.ones((X.shape[0], 1))], 1)
        A = np.einsum("kij,kl->kijl", _skew(d), Xh).reshape(-1, 12)
        Am = np.linalg.svd(A, full_matrices=False)[2][-1].reshape(3, 4)
        M3 = Am[:, :3] if np.linalg.det(Am[:, :3]) > 0 else -Am[:, :3]
        Am = Am if np.linalg.det(Am[:, :3]) > 0 else -Am
        U, S, Vt = np.linalg.svd(M3)
        Qt = U @ Vt
        lam = S.mean()
        Q0 = Qt.T
        c0 = mu + sc * (-Q0 @ Am[:, 3] / lam)
        cands.append(_refine_resection(Q0, c0, X, d))
        pick = _best(cands, score)
        if pick is not None and _in_front(float(np.mean(pick[2] < ok_rms)), pick[2].size):
            return pick[0], pick[1]
    # multi-start: local searches from rotations spread over SO(3), batched; c by linear least squares
    sub = np.linspace(0, X.shape[0] - 1, min(X.shape[0], 24)).astype(int)
    X_all, d_all = X, d
    X, d = X[sub], d[sub]
    Q0 = _start_rotations()
    W = np.einsum("sij,kj->ski", Q0, d)                                     # (S, n, 3) world directions
    S_ = _skew(W)
    lhs = S_.reshape(Q0.shape[0], -1, 3)
    rhs = np.einsum("skij,kj->ski", S_, X).reshape(Q0.shape[0], -1)
    c0 = np.linalg.solve(np.einsum("sai,saj->sij", lhs, lhs) + 1e-12 * np.eye(3),
                         np.einsum("sai,sa->si", lhs, rhs)[..., None])[..., 0]

    def fun(x):
        Q = Rotation.from_rotvec(x[:, :3]).as_matrix() @ Q0
        v = _unit(np.einsum("sji,skj->ski", Q, X[None] - (c0 + x[:, 3:])[:, None, :]))
        return np.cross(v, d[None]).reshape(x.shape[0], -1)

    x, cost = _batched_lm(fun, np.zeros((Q0.shape[0], 6)))
    order = np.argsort(cost)
    Qs, cs = (Rotation.from_rotvec(x[:, :3]).as_matrix() @ Q0)[order], (c0 + x[:, 3:])[order]
    size = max(float(np.linalg.norm(X - X.mean(0), axis=1).max()), 1e-9)
    for k in [k for k in _distinct(Qs, cs / size)
              if _in_front(np.mean(_resection_residual(Qs[k], cs[k], X, d)[1] > 0), X.shape[0])][:_REFINE]:
        cands.append(_refine_resection(Qs[k], cs[k], X_all, d_all))
    X, d = X_all, d_all
    pick = _best(cands, score)
    if pick is None:
        raise InputError("cannot place a transmitter from its points: its angles are inconsistent with the others'")
    return pick[0], pick[1]


def _spread_check(X: np.ndarray, which: str) -> None:
    s = np.linalg.svd(X - X.mean(0), compute_uv=False) / math.sqrt(X.shape[0])
    if s[1] < _FLAT * s[0]:
        raise InputError(f"the points{which} lie (nearly) on a line ({s[0]:.3g} along it, {s[1]:.2g} across, in units of the "
                         "first two transmitters' distance): the transmitters could turn about it; spread the points out")
    if s[2] < _FLAT * s[0]:
        raise InputError(f"the points{which} lie (nearly) on a plane (thickness {s[2] / s[0]:.2%} of their extent): angles to a "
                         "plane of points leave the room ambiguous; place the receiver at several heights")


def _initial_guess(tx, pt, dirs, M, P, ok_rms, ids):
    """Poses (Q (M,3,3), T (M,3)) and points (P,3) in an arbitrary frame with |T_a − T_b| = 1."""
    seen = np.zeros((P, M), dtype=bool)
    seen[pt, tx] = True
    common = seen.T.astype(int) @ seen.astype(int)
    np.fill_diagonal(common, -1)
    a, b = np.unravel_index(np.argmax(common), common.shape)
    if common[a, b] < MIN_POINTS:
        raise InputError(f"no two transmitters see {MIN_POINTS} points in common (best: {common[a, b]}); "
                         "the relative pose of a pair cannot be found")
    obs_of = np.full((P, M), -1)
    obs_of[pt, tx] = np.arange(tx.shape[0])
    both = np.flatnonzero(seen[:, a] & seen[:, b])
    R, c = _relative_orientation(dirs[obs_of[both, a]], dirs[obs_of[both, b]], ok_rms)
    Q = np.full((M, 3, 3), np.nan)
    T = np.full((M, 3), np.nan)
    Q[a], T[a] = np.eye(3), 0.0
    Q[b], T[b] = R, c
    placed = np.zeros(M, dtype=bool)
    placed[[a, b]] = True

    def triangulate():
        use = placed[tx]
        W = np.einsum("kij,kj->ki", Q[tx[use]], dirs[use])
        X, cnt = _triangulate(T[tx[use]], W, pt[use], P)
        X[cnt < 2] = np.nan
        return X

    X = triangulate()
    _spread_check(X[np.all(np.isfinite(X), 1)], f" (those seen by transmitters {ids[a]} and {ids[b]})")
    while not placed.all():
        known = np.all(np.isfinite(X), 1)
        n_known = (seen & known[:, None]).sum(0)
        n_known[placed] = -1
        n = int(np.argmax(n_known))
        if n_known[n] < 4:
            raise InputError(f"transmitter {ids[n]} shares only {n_known[n]} points with the transmitters placed so "
                             "far; it cannot be located")
        rows = np.flatnonzero(seen[:, n] & known)
        Q[n], T[n] = _resection(X[rows], dirs[obs_of[rows, n]], ok_rms)
        placed[n] = True
        X = triangulate()
    _spread_check(X[np.all(np.isfinite(X), 1)], "")
    return Q, T, X


# ---------------------------------------------------------------------------------------------
# the bundle adjustment

def _angle_residual(c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Sweep-angle residual from c = N·(R − T) and s = (a × N)·(R − T) at the measured angle:
    atan2(−c, −s), which is c/s (the fix solver's first-order form) near a fit, stays within ±π, and
    is ±π where the point lies on the far half of the fan plane (s > 0 there; s < 0 on the fan)."""
    return np.arctan2(-c, -s)


class _Bundle:
    """Parameter layout, residuals and sparse Jacobian of the bundle in the gauge with |T2 − T1| = 1.

    x = [β, γ (transmitter 1: Q1 = Ry(β)·Rz(γ)), ω_2 (3), (ω_i, T_i) for i ≥ 3, R_k (3 each)] with
    Q_i = Exp(ω_i)·Q0_i; T1 = 0 and T2 = (1, 0, 0) are constants.
    """

    def __init__(self, Q0, tx, pt, u, P, sigma):
        self.M, self.P, self.Q0 = Q0.shape[0], P, Q0
        self.tx, self.pt = tx, pt
        self.u = u                                          # (K, 2, 3) measured fan normals, transmitter frame
        self.v = np.stack([-u[..., 1], u[..., 0], np.zeros(u.shape[:2])], -1)   # ez × u
        self.sigma = sigma
        M = self.M
        # column offsets: rotation columns per transmitter and position columns (−1 when constant)
        rot_col = np.zeros((M, 3), dtype=int)
        pos_col = np.full((M, 3), -1, dtype=int)
        rot_col[0, :2] = [0, 1]
        rot_col[0, 2] = -1
        rot_col[1] = [2, 3, 4]
        off = 5
        for i in range(2, M):
            rot_col[i] = off + np.arange(3)
            pos_col[i] = off + 3 + np.arange(3)
            off += 6
        self.n_tx = off
        self.rot_col, self.pos_col = rot_col, pos_col
        self.n = off + 3 * P
        K = tx.shape[0]
        rows = np.arange(2 * K).reshape(K, 2)
        # Jacobian structure: per residual row, 3 point columns, the rotation columns, the position columns
        pcol = off + 3 * pt[:, None] + np.arange(3)          # (K, 3)
        rc, pc = rot_col[tx], pos_col[tx]                   # (K, 3)
        blocks_r, blocks_c, self._masks = [], [], []
        for cols in (pcol, rc, pc):
            cc = np.broadcast_to(cols[:, None, :], (K, 2, 3))
            rr = np.broadcast_to(rows[:, :, None], (K, 2, 3))
            m = cc >= 0
            self._masks.append(m)
            blocks_r.append(rr[m])
            blocks_c.append(cc[m])
        self._rows = np.concatenate(blocks_r)
        self._cols = np.concatenate(blocks_c)
        self.sparsity = sp.csr_matrix((np.ones(self._rows.size), (self._rows, self._cols)), shape=(2 * K, self.n))

    def pack(self, Q1):
        b = math.atan2(Q1[0, 2], Q1[2, 2])
        Rzg = _ry(-b) @ Q1
        x = np.zeros(self.n)
        x[0], x[1] = b, math.atan2(Rzg[1, 0], Rzg[0, 0])
        return x

    def unpack(self, x):
        M = self.M
        Q = np.empty((M, 3, 3))
        T = np.zeros((M, 3))
        Q[0] = _ry(x[0]) @ _rz(x[1])
        T[1] = [1.0, 0.0, 0.0]
        w = np.zeros((M, 3))
        w[1:] = x[self.rot_col[1:]]
        Q[1:] = Rotation.from_rotvec(w[1:]).as_matrix() @ self.Q0[1:]
        if M > 2:
            T[2:] = x[self.pos_col[2:]]
        R = x[self.n_tx:].reshape(self.P, 3)
        return Q, T, R, w

    def _parts(self, x):
        Q, T, R, w = self.unpack(x)
        d = R[self.pt] - T[self.tx]                          # (K, 3) world
        r = np.einsum("kji,kj->ki", Q[self.tx], d)            # Qᵀ d, transmitter frame
        s = np.einsum("kfi,ki->kf", self.v, r)
        c = np.einsum("kfi,ki->kf", self.u, r)
        return Q, T, R, w, d, r, s, c, _angle_residual(c, s)

    def residuals(self, x):
        return (self._parts(x)[-1] / self.sigma).ravel()

    def jacobian(self, x):
        Q, T, R, w, d, r, s, c, e = self._parts(x)
        gl = (s[..., None] * self.u - c[..., None] * self.v) / (s**2 + c**2)[..., None]   # de/dr (K, 2, 3)
        g = np.einsum("kij,kfj->kfi", Q[self.tx], gl) / self.sigma      # de/dR, world
        gxd = np.cross(g, d[:, None, :])                                 # de/dφ (world small rotation)
        Jl = _left_jacobian(w)
        drot = np.einsum("kfi,kij->kfj", gxd, Jl[self.tx])
        t0 = self.tx == 0
        a1 = Q[0][:, 2]
        drot[t0, :, 0] = gxd[t0] @ _EY
        drot[t0, :, 1] = gxd[t0] @ a1
        data = np.concatenate([g[self._masks[0]], drot[self._masks[1]], -g[self._masks[2]]])
        return sp.csr_matrix((data, (self._rows, self._cols)), shape=(self.sparsity.shape))


# ---------------------------------------------------------------------------------------------
# results

@dataclass(frozen=True)
class CalibrationResult:
    """A solved calibration. M transmitters (the template's order), P points, K observations.

    room : the solved :class:`Room` (the template's ids, fans and spin rates).
    points (P, 3) : the solved points (NaN for points seen once; points whose rays were all left out are
        fixed from the solved poses). point_std (P,) √trace of their covariance, m (NaN if not solved).
    position_cov (M, 3, 3) m², rotation_cov (M, 3, 3) rad²: covariance of each transmitter's position and of a
        small rotation of its frame (world axes), in the result's frame, from the final Jacobian.
    residuals (K, 2) rad: measured minus predicted sweep angle (:func:`roverbed.igps.geometry.sweep_angles` on the
        solved room; NaN where the solved room puts the point outside coverage).
    normalized (K,) : √(e₁² + e₂²)/σ. outlier (K,) bool: excluded from the final solution.
    sigma : the angle standard deviation the covariance uses (rad); sigma_estimated: from the residuals.
    chi2, dof : of the final solution. frame: "gauge" or "survey".
    bar (2,) point indices or None, bar_length (m): the scale bar's points and given length (or NaN).
    bar_remeasured (m): the distance between the scale bar's points as fixed by :func:`solve_fixes` on the solved room.
    scale_std_ppm : standard deviation of the scale the scale bar gives (1e-6).
    survey_rms (m): RMS residual of the surveyed points after the similarity fit (NaN without surveys).
    nfev : residual evaluations. used_points (P,) bool. converged: the final solve met its tolerances.
    """

    room: Room
    points: np.ndarray
    point_std: np.ndarray
    position_cov: np.ndarray
    rotation_cov: np.ndarray
    residuals: np.ndarray
    normalized: np.ndarray
    outlier: np.ndarray
    sigma: float
    sigma_estimated: float
    chi2: float
    dof: int
    frame: str
    bar: np.ndarray | None
    bar_length: float
    bar_remeasured: float
    scale_std_ppm: float
    survey_rms: float
    nfev: int
    used_points: np.ndarray
    converged: bool = True

    @property
    def position_std(self) -> np.ndarray:
        """Per-axis standard deviation of each transmitter position, (M, 3), m."""
        return np.sqrt(np.maximum(np.diagonal(self.position_cov, axis1=1, axis2=2), 0.0))

    @property
    def rotation_std(self) -> np.ndarray:
        """Per-axis standard deviation of each transmitter's orientation, (M, 3), rad."""
        return np.sqrt(np.maximum(np.diagonal(self.rotation_cov, axis1=1, axis2=2), 0.0))

    def transmitter_rms(self, tx: np.ndarray) -> np.ndarray:
        """RMS residual per transmitter (M,), rad, over its non-outlier observations (``tx`` as given to calibrate)."""
        M = len(self.room)
        ok = ~self.outlier & np.all(np.isfinite(self.residuals), 1)
        ss = np.bincount(tx[ok], weights=(self.residuals[ok] ** 2).sum(1), minlength=M)
        n = np.bincount(tx[ok], minlength=M) * 2
        return np.sqrt(ss / np.maximum(n, 1))


# ---------------------------------------------------------------------------------------------
# the solver

def _initial_residuals(Q, T, X, tx, pt, u, sigma):
    """Angle residuals (K, 2), in units of σ, of poses and points in any frame."""
    r = np.einsum("kji,kj->ki", Q[tx], X[pt] - T[tx])
    v = np.stack([-u[..., 1], u[..., 0], np.zeros(u.shape[:2])], -1)
    return _angle_residual(np.einsum("kfi,ki->kf", u, r), np.einsum("kfi,ki->kf", v, r)) / sigma


def _refine_points(Q, T, X, tx, pt, u, P, iterations: int = 5):
    """Gauss–Newton on the points alone (poses fixed), from X (P, 3): the maximum-likelihood points of
    the observations (tx, pt, u) as in a position fix. Points without two observations keep X."""
    X = X.copy()
    v = np.stack([-u[..., 1], u[..., 0], np.zeros(u.shape[:2])], -1)
    ok = (np.bincount(pt, minlength=P) >= 2) & np.all(np.isfinite(X), 1)

    def parts(X):
        r = np.einsum("kji,kj->ki", Q[tx], X[pt] - T[tx])
        s, c = np.einsum("kfi,ki->kf", v, r), np.einsum("kfi,ki->kf", u, r)
        e = _angle_residual(c, s)
        return s, c, e, np.bincount(pt, weights=(e**2).sum(1), minlength=P)

    s, c, e, cost = parts(X)
    for _ in range(iterations):
        g = np.einsum("kij,kfj->kfi", Q[tx], (s[..., None] * u - c[..., None] * v) / (s**2 + c**2)[..., None])
        H = np.zeros((P, 3, 3))
        b = np.zeros((P, 3))
        np.add.at(H, pt, np.einsum("kfi,kfj->kij", g, g))
        np.add.at(b, pt, np.einsum("kfi,kf->ki", g, e))
        good = ok & (np.linalg.det(H) > 0)
        Xn = X.copy()
        Xn[good] -= np.linalg.solve(H[good], b[good][..., None])[..., 0]
        sn, cn, en, costn = parts(Xn)
        better = good & (costn < cost)        # a step is kept only where it lowers that point's misfit
        X[better] = Xn[better]
        s, c, e, cost = parts(X)
    return X


def _check_inputs(fans: Room, transmitter, point, sweep, lab):
    tx = np.asarray(transmitter)
    pt = np.asarray(point)
    sw = np.asarray(sweep, dtype=float)
    if tx.ndim != 1 or pt.shape != tx.shape or sw.shape != tx.shape + (2,):
        raise ValueError(f"Expected `transmitter` and `point` to have shape (K,) and `sweep` (K, 2), got {tx.shape}, {pt.shape} "
                         f"and {sw.shape}.")
    if not (np.issubdtype(tx.dtype, np.integer) and np.issubdtype(pt.dtype, np.integer)):
        raise TypeError("`transmitter` and `point` must be integer indices")
    M = len(fans)
    if tx.size and (tx.min() < 0 or tx.max() >= M):
        raise ValueError(f"`transmitter` indices must be in [0, {M})")
    if pt.size and pt.min() < 0:
        raise ValueError("`point` indices must be non-negative")
    bad = ~np.all(np.isfinite(sw), 1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputError(f"observation {k} (point {lab(pt[k])}, transmitter {fans.ids[tx[k]]}): sweep angle is not a number")
    if np.any((sw < 0) | (sw >= 2 * math.pi)):
        k = int(np.flatnonzero(np.any((sw < 0) | (sw >= 2 * math.pi), 1))[0])
        raise InputError(f"observation {k} (point {lab(pt[k])}, transmitter {fans.ids[tx[k]]}): sweep angle "
                         f"{math.degrees(sw[k].min() if sw[k].min() < 0 else sw[k].max()):.6g}° is outside [0, 360)")
    key = pt.astype(np.int64) * M + tx
    uniq, first, counts = np.unique(key, return_index=True, return_counts=True)
    if np.any(counts > 1):
        k = int(uniq[np.flatnonzero(counts > 1)[0]])
        raise InputError(f"point {lab(k // M)} is observed twice by transmitter {fans.ids[k % M]}; average repeated "
                         "samples before calibrating")
    return tx.astype(np.int64), pt.astype(np.int64), sw


def _survey_frame_cov(B, x, Ccc, Y, Z, Dinv, pts_here, survey_point, survey_xyz, bar, bar_length):
    """Covariance (unit variance) of the transmitter positions and orientations in the surveyed frame,
    (M, 3, 3) each: the frame itself is fitted to estimated points, so its uncertainty is carried by a
    first-order (finite-difference) propagation of the map unit-gauge parameters → surveyed frame."""
    nc = B.n_tx
    rows = [int(np.searchsorted(pts_here, p)) for p in survey_point]
    if bar is not None:
        rows += [int(np.searchsorted(pts_here, p)) for p in bar]
    S = len(survey_point)
    Xset0 = x[nc:].reshape(-1, 3)[rows]

    def fmap(xc, Xset):
        xx = x.copy()
        xx[:nc] = xc
        Qm, Tm, _, _ = B.unpack(xx)
        sc = 1.0 if bar is None else bar_length / np.linalg.norm(Xset[S] - Xset[S + 1])
        ss, Rs, ts = similarity_transform(sc * Xset[:S], survey_xyz, with_scale=bar is None)
        return ss * sc * Tm @ Rs.T + ts, np.einsum("ij,mjk->mik", Rs, Qm)

    T0, Q0 = fmap(x[:nc], Xset0)
    z0 = np.concatenate([x[:nc], Xset0.ravel()])
    h = 1e-7
    GT, GR = [], []
    for j in range(z0.size):
        z = z0.copy()
        z[j] += h
        T1, Q1 = fmap(z[:nc], z[nc:].reshape(-1, 3))
        GT.append(((T1 - T0) / h).ravel())
        GR.append((Rotation.from_matrix(Q1) * Rotation.from_matrix(Q0).inv()).as_rotvec().ravel() / h)
    GT, GR = np.array(GT).T, np.array(GR).T
    n = len(rows)
    Cz = np.zeros((z0.size, z0.size))
    Cz[:nc, :nc] = Ccc
    for a, ka in enumerate(rows):
        Cz[:nc, nc + 3 * a:nc + 3 * a + 3] = -Ccc @ Y[ka].T
        Cz[nc + 3 * a:nc + 3 * a + 3, :nc] = -Y[ka] @ Ccc
        for b, kb in enumerate(rows):
            blk = Z[ka] @ Y[kb].T + (Dinv[ka] if ka == kb else 0.0)
            Cz[nc + 3 * a:nc + 3 * a + 3, nc + 3 * b:nc + 3 * b + 3] = blk
    del n
    M = T0.shape[0]
    pos = (GT @ Cz @ GT.T).reshape(M, 3, M, 3)[np.arange(M), :, np.arange(M), :]
    rot = (GR @ Cz @ GR.T).reshape(M, 3, M, 3)[np.arange(M), :, np.arange(M), :]
    return pos, rot


def calibrate(fans: Room, transmitter: np.ndarray, point: np.ndarray, sweep: np.ndarray, *, sigma: float,
              bar: tuple[int, int] | None = None, bar_length: float | None = None,
              survey_point: np.ndarray | None = None, survey_xyz: np.ndarray | None = None,
              robust: bool = True, progress: Callable[[str, int, float], None] | None = None,
              labels=None) -> CalibrationResult:
    """Transmitter poses and points from sweep angles by bundle adjustment (thesis 1.1.2; eq. 1.1–1.2).

    Parameters
    ----------
    fans : Room
        Supplies the transmitters (order, ids, fan parameters, spin rates); its poses are ignored.
    transmitter, point : (K,) int arrays
        Per observation, the transmitter index (into ``fans``) and the point index (0 … P−1).
    sweep : (K, 2) array
        Measured sweep angles (rad, in [0, 2π)) of the two fans.
    sigma : float
        Standard deviation of one sweep angle (rad); the covariance uses it (or the estimate from the
        residuals when that is significantly larger).
    bar, bar_length : the scale bar's two point indices and its length (m).
    survey_point, survey_xyz : (S,) point indices and (S, 3) their known coordinates (m), S ≥ 3; the
        result is then expressed in their frame (scaled by them unless a scale bar is given).
    robust : bool
        Find and exclude inconsistent observations (Huber loss, then a residual test; rays the final solution explains are taken back).
    progress : callable(stage, evaluations, cost), optional
        Called as the solver proceeds.
    labels : sequence of str, optional
        Point names for error messages (default: the indices).

    Returns
    -------
    CalibrationResult
    """
    if not (isinstance(sigma, (int, float, np.floating)) and sigma > 0 and math.isfinite(sigma)):
        raise ValueError("`sigma` must be a positive number (rad)")
    def lab(k) -> str:
        return str(labels[int(k)]) if labels is not None and 0 <= int(k) < len(labels) else str(int(k))

    tx, pt, sw = _check_inputs(fans, transmitter, point, sweep, lab)
    M = len(fans)
    P = int(pt.max()) + 1 if pt.size else 0
    if bar is None and survey_point is None:
        raise InputError("a calibration needs a scale bar or surveyed points: angles alone cannot give the scale")
    if bar is not None:
        if bar_length is None or not math.isfinite(bar_length) or bar_length <= 0:
            raise InputError(f"scale bar length must be a positive number of metres, got {bar_length}")
        if bar[0] == bar[1]:
            raise InputError("the scale bar's two points are the same point")
    dirs, consistent = _local_directions(fans, tx, sw)
    if not consistent.all():
        k = int(np.flatnonzero(~consistent)[0])
        raise InputError(f"observation {k} (point {lab(pt[k])}, transmitter {fans.ids[tx[k]]}): the two sweep angles "
                         f"({math.degrees(sw[k, 0]):.6g}°, {math.degrees(sw[k, 1]):.6g}°) cannot come from one point "
                         "in the fans' coverage")
    # points seen by one transmitter carry no information
    n_views = np.bincount(pt, minlength=P)
    used_pts = n_views >= 2
    for name, idx in (("scale bar", bar or ()),):
        for p_ in idx:
            if p_ >= P or not used_pts[p_]:
                raise InputError(f"{name} point {lab(p_)} is seen by fewer than two transmitters")
    if survey_point is not None:
        survey_point = np.asarray(survey_point, dtype=np.int64)
        survey_xyz = np.asarray(survey_xyz, dtype=float)
        if survey_point.ndim != 1 or survey_xyz.shape != survey_point.shape + (3,):
            raise ValueError("Expected `survey_point` (S,) and `survey_xyz` (S, 3).")
        if survey_point.size < 3:
            raise InputError(f"surveyed points: need at least 3 to fix a frame, got {survey_point.size}")
        sv = np.linalg.svd(survey_xyz - survey_xyz.mean(0), compute_uv=False)
        if not np.all(np.isfinite(survey_xyz)) or sv[1] < 1e-3 * sv[0]:
            raise InputError("surveyed points: they lie (nearly) on a line and leave the frame's rotation free")
        if np.unique(survey_point).size != survey_point.size:
            raise InputError("surveyed points: a point is given twice")
        for p_ in survey_point:
            if p_ >= P or not used_pts[p_]:
                raise InputError(f"surveyed point {lab(p_)} is seen by fewer than two transmitters")
    keep = used_pts[pt]
    tx0, pt0, sw0 = tx, pt, sw
    tx, pt, sw, dirs = tx[keep], pt[keep], sw[keep], dirs[keep]
    n_used = int(used_pts.sum())
    if n_used < MIN_POINTS:
        raise InputError(f"only {n_used} points are seen by two or more transmitters; a calibration needs at least "
                         f"{MIN_POINTS}")
    per_tx = np.bincount(tx, minlength=M)
    for i in range(M):
        if per_tx[i] < MIN_POINTS_PER_TRANSMITTER:
            raise InputError(f"transmitter {fans.ids[i]} is seen at only {per_tx[i]} points (together with another "
                             f"transmitter); it needs at least {MIN_POINTS_PER_TRANSMITTER}")

    # a line of points is seen by every transmitter along a great circle of directions
    flat = [i for i in range(M)
            if (lambda sv: sv[2] < _FLAT * sv[1])(np.linalg.svd(dirs[tx == i], compute_uv=False))]
    if len(flat) >= 2:
        raise InputError(f"the points lie (nearly) on a line (or in a plane through transmitters "
                         f"{fans.ids[flat[0]]} and {fans.ids[flat[1]]}, which each see them in one plane): the "
                         "transmitters could turn about it; spread the points out")

    # 1. initial guess, then into the gauge with |T2 − T1| = 1: x → s0·G·(x − T1)
    ok_rms = max(50.0 * sigma, 2e-4)
    Q, T, X = _initial_guess(tx, pt, dirs, M, P, ok_rms, fans.ids)
    G = _gauge_frame(T[0], T[1], Q[0][:, 2])
    s0 = 1.0 / np.linalg.norm(T[1] - T[0])
    Q = np.einsum("ij,mjk->mik", G, Q)
    T, X = s0 * (T - T[0]) @ G.T, s0 * (X - T[0]) @ G.T
    X = _refine_points(Q, T, X, tx, pt, _fan_vectors(fans, tx, sw)[0], P)   # rays' intersection → ML points

    # 2. robust pass, then plain passes that drop inconsistent observations
    u_all, _ = _fan_vectors(fans, tx, sw)
    K = tx.shape[0]
    inlier = np.ones(K, dtype=bool)
    counter = {"nfev": 0}
    converged = [True]
    gate = float(_chi2.isf(_OUTLIER_P, 2))

    def run(Q, T, X, mask, loss, stage, tol=1e-9, f_scale=3.0, dense_max=_DENSE_MAX):
        pts_here = np.unique(pt[mask])
        remap = np.full(P, -1)
        remap[pts_here] = np.arange(pts_here.size)
        B = _Bundle(Q, tx[mask], remap[pt[mask]], u_all[mask], pts_here.size, sigma)
        x0 = B.pack(Q[0])
        if M > 2:
            x0[B.pos_col[2:]] = T[2:]
        x0[B.n_tx:] = X[pts_here].ravel()

        def fun(x):
            r = B.residuals(x)
            counter["nfev"] += 1
            if progress is not None:
                progress(stage, counter["nfev"], 0.5 * float(r @ r))
            return r

        # sparse LSMR trust-region steps; where they stall (ill-conditioned bundles) and the bundle is
        # small enough, exact steps on the dense Jacobian finish the job
        opts = dict(method="trf", loss=loss, f_scale=f_scale, x_scale="jac", ftol=tol, xtol=tol / 10, gtol=tol / 10)
        sol = least_squares(fun, x0, jac=B.jacobian, tr_solver="lsmr", max_nfev=80,
                            tr_options={"atol": 1e-10, "btol": 1e-10}, **opts)
        if sol.status == 0 and B.n <= dense_max:
            sol = least_squares(fun, sol.x, jac=lambda x: B.jacobian(x).toarray(), tr_solver="exact",
                                max_nfev=100, **opts)
        converged[0] = sol.status > 0
        Qn, Tn, Rn, _ = B.unpack(sol.x)
        Xn = np.full((P, 3), np.nan)
        Xn[pts_here] = Rn
        return B, sol, Qn, Tn, Xn, pts_here

    def flag(B, sol, mask, worst_per_point):
        e = sol.fun.reshape(-1, 2)
        n_res, dof = e.size, e.size - B.n
        robust_scale = 1.4826 * float(np.median(np.abs(e))) * math.sqrt(n_res / max(dof, 1))
        q = np.zeros(K)
        q[mask] = (e**2).sum(1)
        bad = mask & (q > gate * max(1.0, robust_scale) ** 2)
        if worst_per_point and bad.any():
            worst = np.zeros(P)
            np.maximum.at(worst, pt, q)
            bad &= q >= worst[pt]
        return bad if dof > 2 else np.zeros(K, dtype=bool)

    special = np.zeros(P, dtype=bool)
    special[list(bar or ())] = True
    if survey_point is not None:
        special[survey_point] = True

    def drop(bad):
        trial = inlier & ~bad
        trial[np.bincount(pt[trial], minlength=P)[pt] < 2] = False
        # never below what a transmitter or a scale-bar / surveyed point needs: such rays stay in (and
        # the verdict reports their residuals)
        short = np.bincount(tx[trial], minlength=M) < MIN_POINTS_PER_TRANSMITTER
        need = inlier & ~trial & (short[tx] | special[pt])
        trial |= inlier & np.isin(pt, pt[need])
        if np.unique(pt[trial]).size < MIN_POINTS:
            raise InputError("too few consistent observations remain: check the angles (are they in the order of "
                             "the fans? from the right transmitters?)")
        inlier[:] = trial

    if robust:
        # graduated: the loss's knee comes down from the initial residuals' scale to 3σ
        r0 = np.abs(_initial_residuals(Q, T, X, tx, pt, u_all, sigma))
        f_scale = max(3.0, 3.0 * float(np.percentile(r0, 75)))
        while True:
            B, sol, Q, T, X, _ = run(Q, T, X, inlier, "huber", "robust", tol=1e-6, f_scale=f_scale,
                                     dense_max=_DENSE_MAX // 4)
            if f_scale <= 3.0:
                break
            f_scale = max(3.0, f_scale / 10.0)
        drop(flag(B, sol, inlier, worst_per_point=True))
    for _round in range(8):
        B, sol, Q, T, X, pts_here = run(Q, T, X, inlier, "linear", "final" if _round else "least squares")
        if not robust:
            break
        bad = flag(B, sol, inlier, worst_per_point=True)
        if bad.any():
            drop(bad)
            continue
        # take back what the solution explains (a good ray can look bad beside a bad one)
        out = ~inlier
        if not out.any():
            break
        Xr = X.copy()
        lost = ~np.all(np.isfinite(Xr), 1)
        if lost.any():          # points left out whole: intersect their rays with the solved poses
            sel = lost[pt]
            Xt, _ = _triangulate(T[tx[sel]], np.einsum("kij,kj->ki", Q[tx[sel]], dirs[sel]), pt[sel], P)
            Xr[lost] = Xt[lost]
            Xr[lost] = _refine_points(Q, T, Xr, tx[sel], pt[sel], u_all[sel], P)[lost]
        e_out = _initial_residuals(Q, T, Xr, tx[out], pt[out], u_all[out], sigma)
        back = np.flatnonzero(out)[np.nan_to_num((e_out**2).sum(1), nan=np.inf) < gate]
        before = inlier.copy()
        inlier[back] = True
        inlier[np.bincount(pt[inlier], minlength=P)[pt] < 2] = False
        if np.array_equal(before, inlier):
            break
        X = Xr
    else:
        B, sol, Q, T, X, pts_here = run(Q, T, X, inlier, "linear", "final")

    # 3. covariance of the unit-gauge solution (Schur complement on the points). A point whose rays
    # (nearly) coincide is not determined: it is left out and the bundle solved again.
    for _attempt in range(4):
        J = B.jacobian(sol.x)
        H = (J.T @ J).tocsr()
        nc, Pn = B.n_tx, pts_here.size
        bi = nc + 3 * np.arange(Pn)[:, None, None] + np.arange(3)[None, :, None]
        bj = nc + 3 * np.arange(Pn)[:, None, None] + np.arange(3)[None, None, :]
        D = np.asarray(H[np.broadcast_to(bi, (Pn, 3, 3)).ravel(),
                         np.broadcast_to(bj, (Pn, 3, 3)).ravel()]).reshape(Pn, 3, 3)
        evD = np.linalg.eigvalsh(D)
        weak = pts_here[evD[:, 0] <= 1e-10 * evD[:, 2]]
        if weak.size == 0:
            break
        if special[weak].any():
            k = int(weak[special[weak]][0])
            raise InputError(f"point {lab(k)} (of the scale bar or surveyed) is not determined by its rays (its rays "
                             "nearly coincide): measure it where two transmitters see it from different sides")
        inlier[np.isin(pt, weak)] = False
        used_pts[weak] = False
        if np.unique(pt[inlier]).size < MIN_POINTS:
            raise InputError("too few points are determined by their rays (most lie along the transmitters' lines)")
        B, sol, Q, T, X, pts_here = run(Q, T, X, inlier, "linear", "final")
    else:
        raise InputError("the points are not determined by their rays (they lie along the transmitters' lines)")
    e = sol.fun.reshape(-1, 2)
    chi2 = float((e**2).sum())
    dof = int(e.size - B.n)
    sigma_est = sigma * math.sqrt(chi2 / dof) if dof > 0 else math.nan
    sigma_used = sigma
    if dof > 0 and chi2 > _chi2.isf(0.01, dof):
        sigma_used = sigma_est
    Hcc = H[:nc, :nc].toarray()
    Hcp = H[:nc, nc:].toarray().reshape(nc, Pn, 3).transpose(1, 2, 0)      # (P, 3, nc) = H_pc
    Dinv = np.linalg.inv(D)
    Y = Dinv @ Hcp                                                            # (P, 3, nc)
    S = Hcc - np.einsum("pic,pid->cd", Hcp, Y)
    dsc = 1.0 / np.sqrt(np.maximum(np.diag(S), 1e-300))
    evS = np.linalg.eigvalsh(S * dsc[:, None] * dsc[None, :])
    if not evS[0] > 1e-10 * evS[-1]:
        raise InputError("the observations leave the transmitter poses free (points on a line or a plane, or a "
                         "transmitter seeing too few of them): spread the points in all three directions")
    Ccc = np.linalg.inv(S)
    Ccc = 0.5 * (Ccc + Ccc.T)
    Z = Y @ Ccc                                                               # (P, 3, nc)
    Cpp = Dinv + np.einsum("pic,pjc->pij", Z, Y)
    var = (sigma_used / sigma) ** 2

    # positions: transmitters (M) and points (Pn) as linear functions of the parameters
    pos_cov = np.zeros((M, 3, 3))
    for i in range(2, M):
        c = B.pos_col[i]
        pos_cov[i] = Ccc[np.ix_(c, c)]
    Tn, Xh = T, X[pts_here]

    def cov_T_point(i, k):        # Cov(T_i, X_k) (3, 3)
        if i < 2:
            return np.zeros((3, 3))
        return -(Z[k][:, B.pos_col[i]]).T

    def cov_point_point(k, l):
        out = Z[k] @ Y[l].transpose(1, 0)
        return out + (Dinv[k] if k == l else 0.0)

    # 4. scale: the scale bar (or the surveyed points) fixes it
    scale, var_w, bar_idx = 1.0, 0.0, None
    if bar is not None:
        ka, kb = int(np.searchsorted(pts_here, bar[0])), int(np.searchsorted(pts_here, bar[1]))
        bar_idx = np.array(bar)
        dv = Xh[ka] - Xh[kb]
        d = float(np.linalg.norm(dv))
        if d < 1e-9:
            raise InputError(f"the scale bar's points {bar[0]} and {bar[1]} come out at the same place: they are the "
                             "same point, or their angles are")
        uu = dv / d
        scale = bar_length / d
        Cab = cov_point_point(ka, kb)
        var_w = float(uu @ (Cpp[ka] + Cpp[kb] - Cab - Cab.T) @ uu) / d**2
        # Cov(q, w) for the transmitters and the points
        cTw = np.stack([(cov_T_point(i, ka) - cov_T_point(i, kb)) @ uu / d for i in range(M)])
        cPw = (np.einsum("pic,jc->pij", Z, Y[ka]) - np.einsum("pic,jc->pij", Z, Y[kb])) @ uu / d
        cPw[ka] += Dinv[ka] @ uu / d
        cPw[kb] -= Dinv[kb] @ uu / d

        def scaled(C, q, cw):
            return scale**2 * (C - q[..., :, None] * cw[..., None, :] - cw[..., :, None] * q[..., None, :]
                               + var_w * q[..., :, None] * q[..., None, :])
        pos_cov = scaled(pos_cov, Tn, cTw)
        Cpp = scaled(Cpp, Xh, cPw)
    else:
        pos_cov, Cpp = pos_cov, Cpp
    # rotations (world small-angle), unaffected by the scale
    rot_cov = np.zeros((M, 3, 3))
    x = sol.x
    L1 = np.stack([_EY, Q[0][:, 2]], 1)
    c1 = [0, 1]
    rot_cov[0] = L1 @ Ccc[np.ix_(c1, c1)] @ L1.T
    Jl = _left_jacobian(x[B.rot_col[1:]])
    for i in range(1, M):
        c = B.rot_col[i]
        rot_cov[i] = Jl[i - 1] @ Ccc[np.ix_(c, c)] @ Jl[i - 1].T
    T_out, X_out = scale * Tn, np.full((P, 3), np.nan)
    X_out[pts_here] = scale * Xh
    lost = used_pts & ~np.all(np.isfinite(X), 1)
    if lost.any():      # points whose rays were all left out: fixed from the solved poses, for their residuals
        sel = lost[pt]
        Xt, _ = _triangulate(T[tx[sel]], np.einsum("kij,kj->ki", Q[tx[sel]], dirs[sel]), pt[sel], P)
        X_out[lost] = scale * _refine_points(Q, T, Xt, tx[sel], pt[sel], u_all[sel], P)[lost]
    Q_out = Q
    frame = "gauge"
    survey_rms = math.nan
    if survey_point is not None:
        src = X_out[survey_point]
        ss, Rs, ts = similarity_transform(src, survey_xyz, with_scale=bar is None)
        survey_rms = float(np.sqrt(np.mean(((ss * src @ Rs.T + ts - survey_xyz) ** 2).sum(1))))
        T_out = ss * T_out @ Rs.T + ts
        X_out = ss * X_out @ Rs.T + ts
        Q_out = np.einsum("ij,mjk->mik", Rs, Q_out)
        Cpp = ss**2 * Rs @ Cpp @ Rs.T       # the points' covariance leaves out the frame's own uncertainty
        pos_cov, rot_cov = _survey_frame_cov(B, sol.x, Ccc, Y, Z, Dinv, pts_here, survey_point, survey_xyz, bar,
                                             bar_length)
        frame = "survey"
    pos_cov, Cpp, rot_cov = var * pos_cov, var * Cpp, var * rot_cov
    if frame == "gauge":
        T_out[0] = 0.0
        T_out[1, 1:] = 0.0
    txs = tuple(Transmitter(t.id, tuple(float(v) for v in T_out[i]),
                            tuple(float(v) for v in Rotation.from_matrix(Q_out[i]).as_euler("xyz")), t.spin_hz, t.fans)
                for i, t in enumerate(fans.transmitters))
    room = Room(txs, name=fans.name)

    # 5. what the solution says: the free-ness check, residuals, the scale bar re-measured
    size = float(np.max(np.linalg.norm(T_out[:, None] - T_out[None], axis=-1)))
    pstd = np.sqrt(np.trace(pos_cov, axis1=1, axis2=2))
    if np.max(pstd) > _MAX_REL_STD * size:
        i = int(np.argmax(pstd))
        raise InputError(f"transmitter {fans.ids[i]} is left nearly free by the observations (±{pstd[i]:.3g} m in a "
                         f"{size:.3g} m layout): points on a line or a plane, or too few; spread the points out")
    resid = np.full((tx0.shape[0], 2), np.nan)
    pred = sweep_angles(room, np.where(np.isfinite(X_out[pt0]), X_out[pt0], 0.0))[np.arange(tx0.shape[0]), tx0]
    resid[:] = np.mod(sw0 - pred + math.pi, 2 * math.pi) - math.pi
    resid[~used_pts[pt0]] = np.nan
    outlier = np.zeros(tx0.shape[0], dtype=bool)
    outlier[np.flatnonzero(keep)[~inlier]] = True
    outlier &= used_pts[pt0]
    normalized = np.sqrt((resid**2).sum(1)) / sigma_used
    remeasured = math.nan
    if bar is not None:
        sweeps = np.full((2, M, 2), np.nan)
        for j, p_ in enumerate(bar):
            sel = (pt0 == p_) & ~outlier
            sweeps[j, tx0[sel]] = sw0[sel]
        fx = solve_fixes(room, sweeps, sigma=sigma_used, reject_outliers=False)
        if np.all(fx.ok):
            remeasured = float(np.linalg.norm(fx.position[0] - fx.position[1]))
    point_std = np.full(P, np.nan)
    point_std[pts_here] = np.sqrt(np.maximum(np.trace(Cpp, axis1=1, axis2=2), 0.0))
    return CalibrationResult(room=room, points=X_out, point_std=point_std, position_cov=pos_cov, rotation_cov=rot_cov,
                             residuals=resid, normalized=normalized, outlier=outlier, sigma=float(sigma_used),
                             sigma_estimated=float(sigma_est), chi2=chi2, dof=dof, frame=frame, bar=bar_idx,
                             bar_length=float(bar_length) if bar is not None else math.nan,
                             bar_remeasured=remeasured, scale_std_ppm=math.sqrt(var * var_w) * 1e6,
                             survey_rms=survey_rms, nfev=counter["nfev"], used_points=used_pts,
                             converged=bool(converged[0]))


# ---------------------------------------------------------------------------------------------
# simulation

@dataclass(frozen=True)
class SimulatedCalibration:
    """Simulated calibration observations: transmitter (K,), point (K,), sweep (K, 2) rad (noisy),
    points (P, 3) true positions, bar (2,) the scale bar's point indices (the last two), bad (K,) bool
    observations given a gross error."""

    transmitter: np.ndarray
    point: np.ndarray
    sweep: np.ndarray
    points: np.ndarray
    bar: np.ndarray
    bad: np.ndarray


def working_volume(room: Room) -> np.ndarray:
    """The box calibration points are drawn from, (3, 2) [[x0, x1], [y0, y1], [z0, z1]]: the room's floor
    bounds (else the transmitters' extent ± 2 m) and heights from 1.5 m below the lowest transmitter
    (not below 0.2 m) to 0.7 m above the highest."""
    P = room.positions
    if room.floor is not None:
        xy = np.array(room.floor, dtype=float)
    else:
        xy = np.stack([P[:, :2].min(0) - 2.0, P[:, :2].max(0) + 2.0], 1)
    z = np.array([max(0.2, P[:, 2].min() - 1.5), P[:, 2].max() + 0.7])
    return np.concatenate([xy, z[None]], 0)


def simulate_calibration(room: Room, n_points: int, sigma: float, rng: np.random.Generator, *,
                         bar_length: float = 1.0, bad_rays: int = 0, min_views: int = 2) -> SimulatedCalibration:
    """Noisy calibration observations of ``n_points`` random points (and a scale bar) in ``room``.

    Points are drawn uniformly in :func:`working_volume`, kept where at least ``min_views``
    transmitters cover them (:func:`roverbed.igps.geometry.sweep_angles` not NaN) and at least 0.5 m
    from every transmitter; the scale bar (length ``bar_length``, random centre and direction) adds two
    more points, the last two. Every seen sweep angle gets N(0, σ²) noise; ``bad_rays`` random
    observations get a gross error of 0.05°–0.5° on one angle (a reflection).
    """
    if n_points < 0 or bad_rays < 0:
        raise ValueError("`n_points` and `bad_rays` must be non-negative")
    if not sigma >= 0:
        raise ValueError("`sigma` must be non-negative")
    if not bar_length > 0:
        raise ValueError("`bar_length` must be positive")
    vol = working_volume(room)

    def draw(n):
        return vol[:, 0] + rng.random((n, 3)) * (vol[:, 1] - vol[:, 0])

    def good(p):
        s = sweep_angles(room, p)
        views = np.all(np.isfinite(s), -1)
        far = np.all(np.linalg.norm(p[:, None, :] - room.positions, axis=-1) > 0.5, 1)
        return (views.sum(1) >= min_views) & far

    pts = np.empty((0, 3))
    for _ in range(200):
        if pts.shape[0] >= n_points:
            break
        c = draw(max(4 * (n_points - pts.shape[0]), 16))
        pts = np.concatenate([pts, c[good(c)]])
    if pts.shape[0] < n_points:
        raise InputError("the room covers too little of its working volume to place the points")
    pts = pts[:n_points]
    for _ in range(200):
        c = draw(64)
        u = _unit(rng.normal(size=(64, 3)))
        a, b = c - 0.5 * bar_length * u, c + 0.5 * bar_length * u
        ok = good(a) & good(b)
        if ok.any():
            k = int(np.argmax(ok))
            pts = np.concatenate([pts, a[k:k + 1], b[k:k + 1]])
            break
    else:
        raise InputError(f"cannot place a {bar_length:g} m scale bar where two transmitters see both ends")
    s = sweep_angles(room, pts)
    seen = np.all(np.isfinite(s), -1)
    pi_, ti_ = np.nonzero(seen)
    sw = s[pi_, ti_] + sigma * rng.normal(size=(pi_.size, 2))
    bad = np.zeros(pi_.size, dtype=bool)
    if bad_rays:
        k = rng.choice(pi_.size, size=min(bad_rays, pi_.size), replace=False)
        bad[k] = True
        fan = rng.integers(0, 2, size=k.size)
        sw[k, fan] += np.radians(rng.uniform(0.05, 0.5, size=k.size)) * rng.choice([-1.0, 1.0], size=k.size)
    sw = np.mod(sw, 2 * math.pi)
    n = pts.shape[0]
    return SimulatedCalibration(ti_.astype(np.int64), pi_.astype(np.int64), sw, pts,
                                np.array([n - 2, n - 1]), bad)
