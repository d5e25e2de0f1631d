"""The measurement model the calibration shares across its phases (thesis eq. 1.1–1.2).

A fan crossing says the point R_k lies in the fan plane N_ij · (R_k − T_i) = 0 with
N_ij = Q_i · Rz(θ_ij) · n0_j. In transmitter i's frame, with r = Q_iᵀ(R_k − T_i), u = Rz(θ)·n0 the
measured fan normal and v = ez × u, the angle residual is

    e = atan2(−u·r, −v·r)                                               (:func:`angle_residual`)

which near a fit is u·r / (v·r) — to first order the measured minus the predicted sweep angle, the
form :func:`roverbed.igps.fix.solve_fixes` uses — and reaches ±π on the far half of the fan plane.

Also here: the batched rotation helpers (skew matrices, the SO(3) left Jacobian, Ry, Rz), bearing
vectors from sweep angles, and Gauss–Newton on the points alone with the poses held fixed.
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry import directions_from_sweep
from ..room import Room

__all__ = ["MIN_POINTS", "MIN_POINTS_PER_TRANSMITTER", "angle_residual", "fan_vectors", "local_directions",
           "observation_residuals", "refine_points", "skew", "left_jacobian", "ry", "rz", "unit"]

MIN_POINTS = 6
"""Fewest points a calibration accepts (thesis 1.1.2: "six distinct locations")."""
MIN_POINTS_PER_TRANSMITTER = 6
"""Fewest points (seen by another transmitter too) each transmitter must see."""

EY = np.array([0.0, 1.0, 0.0])


# ---------------------------------------------------------------------------------------------
# small rotation helpers (batched)

def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices [v]× of vectors v (..., 3): (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def left_jacobian(w: np.ndarray) -> np.ndarray:
    """Left Jacobian of SO(3) at rotation vectors w (..., 3): Exp(w + δ) ≈ Exp(J·δ)·Exp(w). (..., 3, 3)."""
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    K = skew(w)
    small = th < 1e-6
    ths = np.where(small, 1.0, th)
    a = np.where(small, 0.5 - th**2 / 24.0, (1.0 - np.cos(ths)) / ths**2)
    b = np.where(small, 1.0 / 6.0 - th**2 / 120.0, (ths - np.sin(ths)) / ths**3)
    return np.eye(3) + a * K + b * (K @ K)


def ry(b: float) -> np.ndarray:
    """Rotation by b (rad) about y, (3, 3)."""
    c, s = math.cos(b), math.sin(b)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rz(g: float) -> np.ndarray:
    """Rotation by g (rad) about z, (3, 3)."""
    c, s = math.cos(g), math.sin(g)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def unit(v: np.ndarray) -> np.ndarray:
    """Vectors (..., 3) scaled to unit length."""
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# ---------------------------------------------------------------------------------------------
# measurement model

def fan_vectors(fans: Room, tx: np.ndarray, sweep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Transmitter-frame fan normals and centre rays at the measured head angles, (K, 2, 3) each."""
    n0 = fans.normals0[tx]
    f0 = fans.rays0[tx]
    c, s = np.cos(sweep)[..., None], np.sin(sweep)[..., None]

    def rot(v):
        return np.concatenate([v[..., :1] * c - v[..., 1:2] * s, v[..., :1] * s + v[..., 1:2] * c, v[..., 2:]], -1)
    return rot(n0), rot(f0)


def local_directions(fans: Room, tx: np.ndarray, sweep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions (K, 3) from each transmitter to its receiver (its own frame), and whether the
    two angles are consistent (the line common to both fan planes lies on both fans' half-planes)."""
    K, M = tx.shape[0], len(fans)
    full = np.full((K, M, 2), np.nan)
    full[np.arange(K), tx] = sweep
    d = directions_from_sweep(fans, full)[np.arange(K), tx]
    _, f = fan_vectors(fans, tx, sweep)
    ok = np.all(np.isfinite(d), axis=1) & (np.einsum("ki,ki->k", d, f[:, 1]) > 0) & \
        (np.einsum("ki,ki->k", d, f[:, 0]) > 0)
    return d, ok


def angle_residual(c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Sweep-angle residual from c = N·(R − T) and s = (a × N)·(R − T) at the measured angle:
    atan2(−c, −s), which is c/s (the fix solver's first-order form) near a fit, stays within ±π, and
    is ±π where the point lies on the far half of the fan plane (s > 0 there; s < 0 on the fan)."""
    return np.arctan2(-c, -s)


def observation_residuals(Q, T, X, tx, pt, u, sigma):
    """Angle residuals (K, 2), in units of σ, of poses Q (M, 3, 3), T (M, 3) and points X (P, 3) in any
    frame, for observations (tx, pt) with measured fan normals u (K, 2, 3)."""
    r = np.einsum("kji,kj->ki", Q[tx], X[pt] - T[tx])
    v = np.stack([-u[..., 1], u[..., 0], np.zeros(u.shape[:2])], -1)
    return angle_residual(np.einsum("kfi,ki->kf", u, r), np.einsum("kfi,ki->kf", v, r)) / sigma


def refine_points(Q, T, X, tx, pt, u, P, iterations: int = 5):
    """Gauss–Newton on the points alone (poses fixed), from X (P, 3): the maximum-likelihood points of
    the observations (tx, pt, u) as in a position fix. Points without two observations keep X."""
    X = X.copy()
    v = np.stack([-u[..., 1], u[..., 0], np.zeros(u.shape[:2])], -1)
    ok = (np.bincount(pt, minlength=P) >= 2) & np.all(np.isfinite(X), 1)

    def parts(X):
        r = np.einsum("kji,kj->ki", Q[tx], X[pt] - T[tx])
        s, c = np.einsum("kfi,ki->kf", v, r), np.einsum("kfi,ki->kf", u, r)
        e = angle_residual(c, s)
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
