"""The solution's covariance, from the final bundle's Jacobian (Cramér–Rao bound at the solution).

In the unit gauge (|T2 − T1| = 1) the Gauss–Newton normal matrix H = JᵀJ is split into the
transmitter block Hcc, the coupling Hcp and the 3×3 point blocks D; the transmitters' covariance is
the inverse of the Schur complement S = Hcc − Hcp·D⁻¹·Hpc, and the points'
Cpp_k = D_k⁻¹ + Y_k·Ccc·Y_kᵀ with Y_k = D_k⁻¹·H_pc,k (:func:`unit_gauge_covariance`). The scale
bar's length w = |X_a − X_b| sets the scale s = L/w; to first order the scaled positions q·s carry
the variance of w (:func:`scale_by_bar`). Rotations are small rotations of each frame about world
axes (:func:`rotation_covariance`), unaffected by the scale.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..._validate import InputError
from .bundle import Bundle
from .model import EY, left_jacobian

__all__ = ["UnitCovariance", "point_blocks", "unit_gauge_covariance", "scale_by_bar", "rotation_covariance"]


@dataclass(frozen=True)
class UnitCovariance:
    """Covariance (unit angle variance, unit gauge) of a bundle with nc transmitter parameters and P' points.

    Ccc (nc, nc): the transmitter parameters; Dinv (P', 3, 3): inverse point blocks; Y (P', 3, nc) =
    D⁻¹·H_pc; Z (P', 3, nc) = Y·Ccc; Cpp (P', 3, 3): each point's covariance.
    """

    Ccc: np.ndarray
    Dinv: np.ndarray
    Y: np.ndarray
    Z: np.ndarray
    Cpp: np.ndarray

    def transmitter_point(self, B: Bundle, i: int, k: int) -> np.ndarray:
        """Cov(T_i, X_k) (3, 3); zero for the first two transmitters (their positions are the gauge)."""
        if i < 2:
            return np.zeros((3, 3))
        return -(self.Z[k][:, B.pos_col[i]]).T

    def point_point(self, k: int, l: int) -> np.ndarray:
        """Cov(X_k, X_l) (3, 3)."""
        out = self.Z[k] @ self.Y[l].transpose(1, 0)
        return out + (self.Dinv[k] if k == l else 0.0)

    def positions(self, B: Bundle) -> np.ndarray:
        """Covariance of the transmitter positions (M, 3, 3); zero for the first two."""
        pos_cov = np.zeros((B.M, 3, 3))
        for i in range(2, B.M):
            c = B.pos_col[i]
            pos_cov[i] = self.Ccc[np.ix_(c, c)]
        return pos_cov


def point_blocks(B: Bundle, x: np.ndarray) -> tuple[object, np.ndarray]:
    """The normal matrix H = JᵀJ (sparse) at x and its 3×3 point blocks D (P', 3, 3)."""
    J = B.jacobian(x)
    H = (J.T @ J).tocsr()
    nc, Pn = B.n_tx, B.P
    bi = nc + 3 * np.arange(Pn)[:, None, None] + np.arange(3)[None, :, None]
    bj = nc + 3 * np.arange(Pn)[:, None, None] + np.arange(3)[None, None, :]
    D = np.asarray(H[np.broadcast_to(bi, (Pn, 3, 3)).ravel(),
                     np.broadcast_to(bj, (Pn, 3, 3)).ravel()]).reshape(Pn, 3, 3)
    return H, D


def unit_gauge_covariance(B: Bundle, H, D: np.ndarray) -> UnitCovariance:
    """The covariance by the Schur complement on the points; refuses transmitter poses the
    observations leave free (S singular relative to its diagonal)."""
    nc, Pn = B.n_tx, B.P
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
    return UnitCovariance(Ccc, Dinv, Y, Z, Cpp)


def scale_by_bar(B: Bundle, cov: UnitCovariance, T: np.ndarray, Xh: np.ndarray, ka: int, kb: int,
                 bar_length: float) -> tuple[float, float, np.ndarray, np.ndarray]:
    """Scale the unit-gauge solution by the scale bar between points ka and kb (rows of Xh (P', 3)).

    Returns (scale s = L/w, var_w the relative variance of w, transmitter position covariance (M, 3, 3)
    and point covariance (P', 3, 3) of the scaled solution, unit angle variance). The bar's points
    must not coincide (the caller checks).
    """
    dv = Xh[ka] - Xh[kb]
    d = float(np.linalg.norm(dv))
    uu = dv / d
    scale = bar_length / d
    Cpp, Z, Y, Dinv = cov.Cpp, cov.Z, cov.Y, cov.Dinv
    Cab = cov.point_point(ka, kb)
    var_w = float(uu @ (Cpp[ka] + Cpp[kb] - Cab - Cab.T) @ uu) / d**2
    # Cov(q, w) for the transmitters and the points
    cTw = np.stack([(cov.transmitter_point(B, i, ka) - cov.transmitter_point(B, i, kb)) @ uu / d
                    for i in range(B.M)])
    cPw = (np.einsum("pic,jc->pij", Z, Y[ka]) - np.einsum("pic,jc->pij", Z, Y[kb])) @ uu / d
    cPw[ka] += Dinv[ka] @ uu / d
    cPw[kb] -= Dinv[kb] @ uu / d

    def scaled(C, q, cw):
        return scale**2 * (C - q[..., :, None] * cw[..., None, :] - cw[..., :, None] * q[..., None, :]
                           + var_w * q[..., :, None] * q[..., None, :])
    return scale, var_w, scaled(cov.positions(B), T, cTw), scaled(Cpp, Xh, cPw)


def rotation_covariance(B: Bundle, x: np.ndarray, Q1: np.ndarray, Ccc: np.ndarray) -> np.ndarray:
    """Covariance (M, 3, 3) of a small world-axes rotation of each transmitter frame; Q1 is
    transmitter 1's solved orientation (its two free angles turn about y and about its spin axis)."""
    M = B.M
    rot_cov = np.zeros((M, 3, 3))
    L1 = np.stack([EY, Q1[:, 2]], 1)
    c1 = [0, 1]
    rot_cov[0] = L1 @ Ccc[np.ix_(c1, c1)] @ L1.T
    Jl = left_jacobian(x[B.rot_col[1:]])
    for i in range(1, M):
        c = B.rot_col[i]
        rot_cov[i] = Jl[i - 1] @ Ccc[np.ix_(c, c)] @ Jl[i - 1].T
    return rot_cov
