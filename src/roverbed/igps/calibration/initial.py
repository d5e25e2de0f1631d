"""The initial guess: transmitter poses and points from bearing vectors alone (nobody types rough poses).

Sweep angles give unit directions in each transmitter frame
(:func:`roverbed.igps.geometry.directions_from_sweep`). For the two transmitters that share most
points, the relative pose comes from the essential matrix on those bearing vectors (as for
omnidirectional cameras), refined and checked for cheirality (every point in front of both
transmitters along its ray); with fewer than 8 shared points or a failed linear estimate, a
multi-start search over rotations (:func:`batched_lm` from the 24 rotations of the octahedral group
and 24 more) finds it. Points are triangulated; every further transmitter is placed by resection
(bearing vectors to known points: a linear estimate, refined, with the same fall-back search) and
more points are triangulated, until all are placed (:func:`initial_guess`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from ..._validate import InputError
from .model import MIN_POINTS, skew, unit

__all__ = ["initial_guess", "triangulate", "spread_check", "batched_lm", "FLAT"]

FLAT = 0.01           # a point cloud thinner than this fraction of its extent counts as planar (or linear)
_REFINE = 4           # multi-start: refine this many of the best distinct local solutions
_INIT_SCALE = 1e-4    # rad: the initial guess's robust loss treats misfits well above this as bad rays


def triangulate(T: np.ndarray, W: np.ndarray, pt: np.ndarray, P: int) -> tuple[np.ndarray, np.ndarray]:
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
        return Rotation.from_rotvec(x[:3]).as_matrix() @ R0, unit(c0 + x[3] * e1 + x[4] * e2)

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


def batched_lm(fun: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, iterations: int = 40,
                scale: float = 1e-2) -> np.ndarray:
    """Levenberg–Marquardt (iteratively reweighted for a Cauchy loss of knee ``scale``) on S independent
    small problems at once: fun maps (S, p) → residuals (S, m). Forward-difference Jacobian; returns
    the parameters (S, p) reached and their robust costs (S,)."""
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
    E1 = unit(np.cross(c0, np.where(np.abs(c0[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])))
    E2 = np.cross(c0, E1)

    def unpack(x):
        R = Rotation.from_rotvec(x[:, :3]).as_matrix() @ R0
        return R, unit(c0 + x[:, 3:4] * E1 + x[:, 4:5] * E2)

    def fun(x):
        R, c = unpack(x)
        nrm = np.cross(c[:, None, :], np.einsum("sij,kj->ski", R, b_))
        return np.einsum("ki,ski->sk", a_, nrm) / np.maximum(np.linalg.norm(nrm, axis=-1), 1e-12)

    x, cost = batched_lm(fun, np.zeros((R0.shape[0], 5)))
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
    v = unit((X - c) @ Q)                                 # Qᵀ(X − c), transmitter frame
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
        A = np.einsum("kij,kl->kijl", skew(d), Xh).reshape(-1, 12)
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
    S_ = skew(W)
    lhs = S_.reshape(Q0.shape[0], -1, 3)
    rhs = np.einsum("skij,kj->ski", S_, X).reshape(Q0.shape[0], -1)
    c0 = np.linalg.solve(np.einsum("sai,saj->sij", lhs, lhs) + 1e-12 * np.eye(3),
                         np.einsum("sai,sa->si", lhs, rhs)[..., None])[..., 0]

    def fun(x):
        Q = Rotation.from_rotvec(x[:, :3]).as_matrix() @ Q0
        v = unit(np.einsum("sji,skj->ski", Q, X[None] - (c0 + x[:, 3:])[:, None, :]))
        return np.cross(v, d[None]).reshape(x.shape[0], -1)

    x, cost = batched_lm(fun, np.zeros((Q0.shape[0], 6)))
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


def spread_check(X: np.ndarray, which: str) -> None:
    s = np.linalg.svd(X - X.mean(0), compute_uv=False) / math.sqrt(X.shape[0])
    if s[1] < FLAT * s[0]:
        raise InputError(f"the points{which} lie (nearly) on a line ({s[0]:.3g} along it, {s[1]:.2g} across, in units of the "
                         "first two transmitters' distance): the transmitters could turn about it; spread the points out")
    if s[2] < FLAT * s[0]:
        raise InputError(f"the points{which} lie (nearly) on a plane (thickness {s[2] / s[0]:.2%} of their extent): angles to a "
                         "plane of points leave the room ambiguous; place the receiver at several heights")


def initial_guess(tx, pt, dirs, M, P, ok_rms, ids):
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

    def placed_points():
        use = placed[tx]
        W = np.einsum("kij,kj->ki", Q[tx[use]], dirs[use])
        X, cnt = triangulate(T[tx[use]], W, pt[use], P)
        X[cnt < 2] = np.nan
        return X

    X = placed_points()
    spread_check(X[np.all(np.isfinite(X), 1)], f" (those seen by transmitters {ids[a]} and {ids[b]})")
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
        X = placed_points()
    spread_check(X[np.all(np.isfinite(X), 1)], "")
    return Q, T, X
